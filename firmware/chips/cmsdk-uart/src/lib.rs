//! The Arm CMSDK APB UART, the chip side of an MPS2 board: it provides the
//! UART, the board decides what each one is for.
//!
//! [`Tx`] is the transmit half as an embedded-io writer; the receive half is
//! read by the board's RX interrupt ([`Registers::read_into`]) into a queue.
#![no_std]

use core::convert::Infallible;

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

    /// From the RX interrupt: the bytes waiting, into `buf`. The interrupt
    /// is cleared first, so a byte landing after the last read raises it
    /// again; cleared after, it would be lost, and QEMU, holding that byte
    /// until it is read, would stall the link.
    pub fn read_into(&self, buf: &mut [u8]) -> usize {
        self.clear_rx_interrupt();
        let mut n = 0;
        while n < buf.len() {
            match self.try_read() {
                Some(b) => {
                    buf[n] = b;
                    n += 1;
                }
                None => break,
            }
        }
        n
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

/// The transmit half, for the node's link (its receive half is an
/// interrupt-fed queue the board keeps).
pub struct Tx(pub Registers);

impl embedded_io::ErrorType for Tx {
    type Error = Infallible;
}

impl embedded_io::WriteReady for Tx {
    fn write_ready(&mut self) -> Result<bool, Infallible> {
        Ok(self.0.tx_ready())
    }
}

impl embedded_io::Write for Tx {
    /// Writes what the transmitter takes now, waiting (boundedly) only for the first byte.
    fn write(&mut self, buf: &[u8]) -> Result<usize, Infallible> {
        if buf.is_empty() || !spin_until(|| self.0.tx_ready()) {
            return Ok(0);
        }
        let mut n = 0;
        for &b in buf {
            if n > 0 && !self.0.tx_ready() {
                break;
            }
            self.0.write_byte(b);
            n += 1;
        }
        Ok(n)
    }

    fn flush(&mut self) -> Result<(), Infallible> {
        spin_until(|| self.0.tx_ready());
        Ok(())
    }
}
