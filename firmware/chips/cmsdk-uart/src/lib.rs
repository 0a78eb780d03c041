//! The Arm CMSDK APB UART, the chip side of an MPS2 board: it provides the
//! UART, the board decides what each one is for.
//!
//! [`BufferedUart`] receives by interrupt into a fixed queue, so a board can
//! sleep with WFI and still lose no byte, and implements the embedded-io
//! traits the node core is written against.
#![no_std]

use core::cell::RefCell;
use core::convert::Infallible;
use critical_section::Mutex;
use heapless::Deque;

const DATA: usize = 0x0;
const STATE: usize = 0x4;
const CTRL: usize = 0x8;
const INTSTATUS: usize = 0xC;
const BAUDDIV: usize = 0x10;

const STATE_TX_FULL: u32 = 1 << 0;
const STATE_RX_FULL: u32 = 1 << 1;
const CTRL_TX_EN: u32 = 1 << 0;
const CTRL_RX_EN: u32 = 1 << 1;
const CTRL_RX_INT_EN: u32 = 1 << 3;
const INT_RX: u32 = 1 << 1;

/// Every wait is bounded: a blocking call gives up after this many polls
/// of the register and returns `Ok(0)`. The node only reads or writes after
/// asking `*_ready`, so it never gets there.
const SPIN_LIMIT: u32 = 1_000_000;

fn spin_until(mut ready: impl FnMut() -> bool) -> bool {
    (0..SPIN_LIMIT).any(|_| ready())
}

/// One UART's registers.
pub struct Registers {
    base: usize,
}

impl Registers {
    /// # Safety
    /// `base` must be the address of a CMSDK APB UART that nothing else drives.
    pub const unsafe fn new(base: usize) -> Self {
        Registers { base }
    }

    fn read(&self, offset: usize) -> u32 {
        // SAFETY: `new`'s contract: `base + offset` is a register of this UART.
        unsafe { core::ptr::read_volatile((self.base + offset) as *const u32) }
    }

    fn write(&self, offset: usize, value: u32) {
        // SAFETY: as in `read`.
        unsafe { core::ptr::write_volatile((self.base + offset) as *mut u32, value) }
    }

    /// Turns on transmit and receive, with the receive interrupt.
    /// `bauddiv` must be at least 16.
    pub fn enable(&self, bauddiv: u32) {
        self.write(BAUDDIV, bauddiv.max(16));
        self.write(CTRL, CTRL_TX_EN | CTRL_RX_EN | CTRL_RX_INT_EN);
    }

    pub fn try_read(&self) -> Option<u8> {
        (self.read(STATE) & STATE_RX_FULL != 0).then(|| self.read(DATA) as u8)
    }

    pub fn tx_ready(&self) -> bool {
        self.read(STATE) & STATE_TX_FULL == 0
    }

    pub fn write_byte(&self, b: u8) {
        self.write(DATA, b as u32);
    }

    pub fn clear_rx_interrupt(&self) {
        self.write(INTSTATUS, INT_RX);
    }
}

/// Bytes received and not yet read, shared between the RX interrupt and
/// the main loop.
pub type RxQueue<const N: usize> = Mutex<RefCell<Deque<u8, N>>>;

/// Makes an empty [`RxQueue`], for a `static`.
pub const fn rx_queue<const N: usize>() -> RxQueue<N> {
    Mutex::new(RefCell::new(Deque::new()))
}

/// A UART whose receive side is drained by interrupt into `rx`.
pub struct BufferedUart<const N: usize> {
    regs: Registers,
    rx: &'static RxQueue<N>,
}

impl<const N: usize> BufferedUart<N> {
    pub fn new(regs: Registers, rx: &'static RxQueue<N>, bauddiv: u32) -> Self {
        regs.enable(bauddiv);
        BufferedUart { regs, rx }
    }

    /// The RX interrupt: moves every waiting byte into the queue. On a real
    /// UART a full queue would overrun; QEMU holds the byte until read, so
    /// leaving it in the register loses nothing.
    pub fn on_rx_interrupt(regs: &Registers, rx: &'static RxQueue<N>) {
        critical_section::with(|cs| {
            let mut q = rx.borrow_ref_mut(cs);
            while !q.is_full() {
                match regs.try_read() {
                    Some(b) => {
                        let _ = q.push_back(b);
                    }
                    None => break,
                }
            }
        });
        regs.clear_rx_interrupt();
    }

    pub fn rx_pending(&self) -> bool {
        critical_section::with(|cs| !self.rx.borrow_ref(cs).is_empty())
    }

    /// Refills the queue from the register, for bytes held back while it was full.
    fn refill(&self) {
        Self::on_rx_interrupt(&self.regs, self.rx);
    }
}

impl<const N: usize> embedded_io::ErrorType for BufferedUart<N> {
    type Error = Infallible;
}

impl<const N: usize> embedded_io::ReadReady for BufferedUart<N> {
    fn read_ready(&mut self) -> Result<bool, Infallible> {
        if !self.rx_pending() {
            self.refill();
        }
        Ok(self.rx_pending())
    }
}

impl<const N: usize> embedded_io::Read for BufferedUart<N> {
    /// Waits (boundedly) for at least one byte, as embedded-io asks.
    fn read(&mut self, buf: &mut [u8]) -> Result<usize, Infallible> {
        if buf.is_empty() || !spin_until(|| { if !self.rx_pending() { self.refill(); } self.rx_pending() }) {
            return Ok(0);
        }
        {
            let n = critical_section::with(|cs| {
                let mut q = self.rx.borrow_ref_mut(cs);
                let mut n = 0;
                while n < buf.len() {
                    match q.pop_front() {
                        Some(b) => {
                            buf[n] = b;
                            n += 1;
                        }
                        None => break,
                    }
                }
                n
            });
            Ok(n)
        }
    }
}

impl<const N: usize> embedded_io::WriteReady for BufferedUart<N> {
    fn write_ready(&mut self) -> Result<bool, Infallible> {
        Ok(self.regs.tx_ready())
    }
}

impl<const N: usize> embedded_io::Write for BufferedUart<N> {
    /// Writes what the transmitter takes now, waiting (boundedly) only for the first byte.
    fn write(&mut self, buf: &[u8]) -> Result<usize, Infallible> {
        if buf.is_empty() || !spin_until(|| self.regs.tx_ready()) {
            return Ok(0);
        }
        let mut n = 0;
        for &b in buf {
            if n > 0 && !self.regs.tx_ready() {
                break;
            }
            self.regs.write_byte(b);
            n += 1;
        }
        Ok(n)
    }

    fn flush(&mut self) -> Result<(), Infallible> {
        spin_until(|| self.regs.tx_ready());
        Ok(())
    }
}
