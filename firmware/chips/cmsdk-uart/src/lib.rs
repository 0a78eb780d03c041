//! The Arm CMSDK APB UART, the chip side of an MPS2 board: it provides the
//! UART, the board decides what each one is for.
//!
//! [`Uart`] owns one UART until it is set up, then [`Uart::split`] gives
//! it away as two halves that own disjoint parts of it, as rp-hal's
//! `split()` does: [`Rx`], for the board's RX interrupt to drain into a
//! queue, and [`Tx`], an embedded-io writer for the node's link. The halves
//! share only the read-only STATE register and DATA, which the receiver only
//! reads and the transmitter only writes, so each may live in its own context.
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

/// Register access at `base`, for the types below, which own their registers.
struct Regs {
    base: usize,
}

impl Regs {
    fn read(&self, offset: usize) -> u32 {
        // SAFETY: `Uart::new`'s contract: `base + offset` is a register of
        // this UART, and the type holding `self` owns that register.
        unsafe { core::ptr::read_volatile((self.base + offset) as *const u32) }
    }

    fn write(&self, offset: usize, value: u32) {
        // SAFETY: as in `read`.
        unsafe { core::ptr::write_volatile((self.base + offset) as *mut u32, value) }
    }
}

/// One whole UART, before it is split.
pub struct Uart {
    regs: Regs,
}

impl Uart {
    /// # Safety
    /// `base` must be the address of a CMSDK APB UART that nothing else
    /// drives, and only one `Uart` may be made for it.
    pub const unsafe fn new(base: usize) -> Self {
        Uart { regs: Regs { base } }
    }

    /// Turns on transmit and receive, with the receive interrupt.
    /// `bauddiv` must be at least 16.
    pub fn enable(&mut self, bauddiv: u32) {
        self.regs.write(BAUDDIV, bauddiv.max(16));
        self.regs.write(CTRL, CTRL_TX_EN | CTRL_RX_EN | CTRL_RX_INT_EN);
    }

    /// The receive and transmit halves; the setup registers are not reachable after.
    pub fn split(self) -> (Rx, Tx) {
        let base = self.regs.base;
        (Rx { regs: Regs { base } }, Tx { regs: Regs { base } })
    }
}

/// The receive half: reads DATA, clears the receive interrupt.
pub struct Rx {
    regs: Regs,
}

impl Rx {
    pub fn try_read(&mut self) -> Option<u8> {
        (self.regs.read(STATE) & STATE_RX_FULL != 0).then(|| self.regs.read(DATA) as u8)
    }

    /// From the RX interrupt: the bytes waiting, into `buf`. The interrupt
    /// is cleared first, so a byte landing after the last read raises it
    /// again; cleared after, it would be lost, and QEMU, holding that byte
    /// until it is read, would stall the link.
    pub fn read_into(&mut self, buf: &mut [u8]) -> usize {
        self.clear_interrupt();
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

    pub fn clear_interrupt(&mut self) {
        self.regs.write(INTSTATUS, INT_RX);
    }
}

/// The transmit half, for the node's link (its receive half feeds an
/// interrupt-fed queue the board keeps).
pub struct Tx {
    regs: Regs,
}

impl Tx {
    /// Room in the transmitter for a byte.
    pub fn ready(&self) -> bool {
        self.regs.read(STATE) & STATE_TX_FULL == 0
    }

    /// Writes `b` without looking: call after [`Tx::ready`].
    pub fn write_byte(&mut self, b: u8) {
        self.regs.write(DATA, b as u32);
    }
}

impl embedded_io::ErrorType for Tx {
    type Error = Infallible;
}

impl embedded_io::WriteReady for Tx {
    fn write_ready(&mut self) -> Result<bool, Infallible> {
        Ok(self.ready())
    }
}

impl embedded_io::Write for Tx {
    /// Writes what the transmitter takes now, waiting (boundedly) only for the first byte.
    fn write(&mut self, buf: &[u8]) -> Result<usize, Infallible> {
        if buf.is_empty() || !spin_until(|| self.ready()) {
            return Ok(0);
        }
        let mut n = 0;
        for &b in buf {
            if n > 0 && !self.ready() {
                break;
            }
            self.write_byte(b);
            n += 1;
        }
        Ok(n)
    }

    fn flush(&mut self) -> Result<(), Infallible> {
        spin_until(|| self.ready());
        Ok(())
    }
}
