//! A UART link whose receive side is filled by an interrupt handler: the
//! portable half of every board's UART glue. A board hands its UART's
//! receive half to an [`IrqRx`] in a static, whose RX interrupt calls
//! [`IrqRx::on_interrupt`] to drain the UART into an [`RxQueue`]; the main
//! loop hands the node a [`QueuedLink`] made of that queue and the UART's
//! transmit half.

use core::cell::RefCell;
use critical_section::Mutex;
use embedded_io::{ErrorType, Read, ReadReady, Write, WriteReady};
use heapless::Deque;

/// One link's receive side on a board: the UART's receive half, which main
/// hands over before it unmasks the interrupt and only the interrupt then
/// touches, and the queue that interrupt fills.
///
/// The queue is a static of its own: a receive half whose `None` is not all
/// zero bytes (rp-hal's is not) would otherwise take the queue's kilobytes
/// from `.bss` into `.data`, and a copy of them into flash.
pub struct IrqRx<R, const N: usize> {
    reader: Mutex<RefCell<Option<R>>>,
    queue: &'static RxQueue<N>,
}

impl<R, const N: usize> IrqRx<R, N> {
    pub const fn new(queue: &'static RxQueue<N>) -> Self {
        IrqRx {
            reader: Mutex::new(RefCell::new(None)),
            queue,
        }
    }

    /// From main, before the interrupt is unmasked: the receive half the
    /// handler will read.
    pub fn install(&self, reader: R) {
        critical_section::with(|cs| {
            self.reader.borrow_ref_mut(cs).replace(reader);
        });
    }

    /// From the RX interrupt: drains the UART into the queue with `read`,
    /// which puts what the UART holds into the buffer and says how many
    /// bytes (0 when it is empty). Before [`IrqRx::install`], does nothing.
    pub fn on_interrupt(&self, mut read: impl FnMut(&mut R, &mut [u8]) -> usize) {
        critical_section::with(|cs| {
            if let Some(r) = self.reader.borrow_ref_mut(cs).as_mut() {
                self.queue.fill(|buf| read(r, buf));
            }
        });
    }

    /// The link the node reads this queue through and writes `tx` through.
    pub fn link<W>(&self, tx: W) -> QueuedLink<W, N> {
        QueuedLink { tx, rx: self.queue }
    }
}

/// Received bytes, shared between an interrupt handler and the main loop.
pub struct RxQueue<const N: usize> {
    bytes: Mutex<RefCell<Deque<u8, N>>>,
    overruns: Mutex<RefCell<u32>>,
}

impl<const N: usize> Default for RxQueue<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> RxQueue<N> {
    pub const fn new() -> Self {
        RxQueue {
            bytes: Mutex::new(RefCell::new(Deque::new())),
            overruns: Mutex::new(RefCell::new(0)),
        }
    }

    /// From the RX interrupt: moves bytes from `read` (which returns how
    /// many it put in the buffer, 0 when the UART is empty) into the queue.
    /// Bytes that find the queue full are counted and dropped; the frame
    /// they belonged to then fails its CRC and is recovered like any other.
    pub fn fill(&self, mut read: impl FnMut(&mut [u8]) -> usize) {
        let mut buf = [0u8; 32];
        loop {
            let n = read(&mut buf);
            if n == 0 {
                return;
            }
            critical_section::with(|cs| {
                let mut q = self.bytes.borrow_ref_mut(cs);
                for &b in &buf[..n.min(buf.len())] {
                    if q.push_back(b).is_err() {
                        *self.overruns.borrow_ref_mut(cs) += 1;
                    }
                }
            });
        }
    }

    pub fn is_empty(&self) -> bool {
        critical_section::with(|cs| self.bytes.borrow_ref(cs).is_empty())
    }

    /// Bytes lost to a full queue since start.
    pub fn overruns(&self) -> u32 {
        critical_section::with(|cs| *self.overruns.borrow_ref(cs))
    }

    fn take(&self, out: &mut [u8]) -> usize {
        critical_section::with(|cs| {
            let mut q = self.bytes.borrow_ref_mut(cs);
            let mut n = 0;
            while n < out.len() {
                let Some(b) = q.pop_front() else { break };
                out[n] = b;
                n += 1;
            }
            n
        })
    }
}

/// A link made of an interrupt-fed [`RxQueue`] and a UART's transmit side.
pub struct QueuedLink<W, const N: usize> {
    pub tx: W,
    pub rx: &'static RxQueue<N>,
}

impl<W: ErrorType, const N: usize> ErrorType for QueuedLink<W, N> {
    type Error = W::Error;
}

impl<W: ErrorType, const N: usize> ReadReady for QueuedLink<W, N> {
    fn read_ready(&mut self) -> Result<bool, Self::Error> {
        Ok(!self.rx.is_empty())
    }
}

impl<W: ErrorType, const N: usize> Read for QueuedLink<W, N> {
    /// Never waits: the node reads only after `read_ready`.
    fn read(&mut self, buf: &mut [u8]) -> Result<usize, Self::Error> {
        Ok(self.rx.take(buf))
    }
}

impl<W: WriteReady, const N: usize> WriteReady for QueuedLink<W, N> {
    fn write_ready(&mut self) -> Result<bool, Self::Error> {
        self.tx.write_ready()
    }
}

impl<W: Write, const N: usize> Write for QueuedLink<W, N> {
    fn write(&mut self, buf: &[u8]) -> Result<usize, Self::Error> {
        self.tx.write(buf)
    }
    fn flush(&mut self) -> Result<(), Self::Error> {
        self.tx.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fills_in_order_and_counts_overruns() {
        static Q: RxQueue<8> = RxQueue::new();
        let mut src = (0u8..12).collect::<heapless::Vec<u8, 16>>().into_iter();
        Q.fill(|buf| {
            let mut n = 0;
            for slot in buf.iter_mut().take(5) {
                match src.next() {
                    Some(b) => {
                        *slot = b;
                        n += 1;
                    }
                    None => break,
                }
            }
            n
        });
        let mut out = [0u8; 16];
        assert_eq!(Q.take(&mut out), 8);
        assert_eq!(&out[..8], &[0, 1, 2, 3, 4, 5, 6, 7]);
        assert_eq!(Q.overruns(), 4);
        assert!(Q.is_empty());
    }

    #[test]
    fn the_interrupt_reads_only_once_a_reader_is_installed() {
        static QUEUE: RxQueue<8> = RxQueue::new();
        static RX: IrqRx<heapless::Vec<u8, 4>, 8> = IrqRx::new(&QUEUE);
        let drain = |r: &mut heapless::Vec<u8, 4>, buf: &mut [u8]| {
            let n = r.len().min(buf.len());
            buf[..n].copy_from_slice(&r[..n]);
            r.clear();
            n
        };
        RX.on_interrupt(drain);
        assert!(QUEUE.is_empty());
        RX.install(heapless::Vec::from_slice(&[7, 8, 9]).unwrap());
        RX.on_interrupt(drain);
        let mut link = RX.link(NoWrite);
        let mut out = [0u8; 8];
        assert_eq!(link.read(&mut out), Ok(3));
        assert_eq!(&out[..3], &[7, 8, 9]);
    }

    struct NoWrite;
    impl ErrorType for NoWrite {
        type Error = core::convert::Infallible;
    }
}
