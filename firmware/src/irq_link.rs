//! A UART link driven by interrupts: the portable half of every board's
//! UART glue. A board hands its UART's receive half to an [`IrqRx`] in a
//! static, whose RX interrupt calls [`IrqRx::on_interrupt`] to drain the
//! UART into an [`RxQueue`]; on a board whose link rate is real, its
//! transmit half goes to an [`IrqTx`], whose TX interrupt refills the UART's
//! FIFO from a [`TxQueue`] while the core renders. The main loop hands the
//! node a [`QueuedLink`] made of the two.
//!
//! Transmitting by interrupt is what lets a node route at the paper's high
//! priority: polled from the main loop, a UART's 32-byte FIFO would take one
//! FIFO's worth a pixel, so a 200-byte result would cross each hop in seven
//! pixels instead of at the line rate.

use core::cell::RefCell;
use critical_section::Mutex;
use embedded_io::{ErrorType, Read, ReadReady, Write, WriteReady};
use protocol::ring::ByteRing;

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
    bytes: Mutex<RefCell<Received<N>>>,
    overruns: Mutex<RefCell<u32>>,
}

/// The bytes, and how many of the oldest are known to hold no frame
/// delimiter (COBS's zero byte): a busy node reads only whole frames, as
/// part of one can do nothing yet (see [`crate::node::Link::frame_ready`]),
/// and each byte is looked at once, by the main loop, not the interrupt.
struct Received<const N: usize> {
    ring: ByteRing<N>,
    scanned: usize,
}

impl<const N: usize> Received<N> {
    fn frame_ready(&mut self) -> bool {
        if self.ring.len() >= N / 2 {
            return true;
        }
        // Up to the first delimiter, which is looked at again next time.
        let start = self.scanned;
        let (a, b) = self.ring.as_slices();
        let (a, b) = match a.get(start..) {
            Some(rest) => (rest, b),
            None => (&[][..], b.get(start - a.len()..).unwrap_or(&[])),
        };
        let zero = |s: &[u8]| s.iter().position(|&x| x == 0);
        let found = zero(a).or_else(|| zero(b).map(|i| a.len() + i));
        self.scanned = start + found.unwrap_or(a.len() + b.len());
        found.is_some()
    }

    fn take(&mut self, out: &mut [u8]) -> usize {
        let n = self.ring.take(out);
        self.scanned = self.scanned.saturating_sub(n);
        n
    }
}

impl<const N: usize> Default for RxQueue<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> RxQueue<N> {
    pub const fn new() -> Self {
        RxQueue {
            bytes: Mutex::new(RefCell::new(Received {
                ring: ByteRing::new(),
                scanned: 0,
            })),
            overruns: Mutex::new(RefCell::new(0)),
        }
    }

    /// From the RX interrupt: moves bytes from `read` (which returns how
    /// many it put in the buffer, 0 when the UART is empty) into the queue.
    /// Bytes that find the queue full are counted and dropped; the frame
    /// they belonged to then fails its CRC and is recovered like any other.
    pub fn fill(&self, mut read: impl FnMut(&mut [u8]) -> usize) {
        critical_section::with(|cs| {
            if !self.bytes.borrow_ref_mut(cs).ring.fill_from(&mut read) {
                return;
            }
            // Full: the UART is drained all the same.
            let mut lost = [0u8; 32];
            loop {
                let n = read(&mut lost).min(lost.len());
                if n == 0 {
                    return;
                }
                let overruns = &mut *self.overruns.borrow_ref_mut(cs);
                *overruns = overruns.wrapping_add(n as u32);
            }
        });
    }

    /// From the interrupt of a source that can hold back what does not fit
    /// (USB makes its host wait): moves bytes from `read` while the queue
    /// has room. Returns whether it stopped at a full queue, with perhaps
    /// more to come.
    pub fn fill_while_room(&self, mut read: impl FnMut(&mut [u8]) -> usize) -> bool {
        critical_section::with(|cs| self.bytes.borrow_ref_mut(cs).ring.fill_from(&mut read))
    }

    pub fn is_empty(&self) -> bool {
        critical_section::with(|cs| self.bytes.borrow_ref(cs).ring.len() == 0)
    }

    /// Whether a whole frame is queued, or so many bytes that they should
    /// be taken before more come: half the queue, so that what comes before
    /// the next look (a millisecond: 100 bytes at 1 Mbaud) still fits.
    pub fn frame_ready(&self) -> bool {
        critical_section::with(|cs| self.bytes.borrow_ref_mut(cs).frame_ready())
    }

    /// Bytes lost to a full queue since start.
    pub fn overruns(&self) -> u32 {
        critical_section::with(|cs| *self.overruns.borrow_ref(cs))
    }

    fn take(&self, out: &mut [u8]) -> usize {
        critical_section::with(|cs| self.bytes.borrow_ref_mut(cs).take(out))
    }
}

/// Bytes the node has queued for a UART, waiting for its TX interrupt.
pub struct TxQueue<const N: usize> {
    bytes: Mutex<RefCell<ByteRing<N>>>,
}

impl<const N: usize> Default for TxQueue<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> TxQueue<N> {
    pub const fn new() -> Self {
        TxQueue {
            bytes: Mutex::new(RefCell::new(ByteRing::new())),
        }
    }
}

/// One link's transmit side on a board: the UART's transmit half, which main
/// hands over before it unmasks the interrupt, and the queue the TX
/// interrupt empties into it. Main queues through [`TxLink`]; both it and
/// the interrupt move bytes on with [`IrqTx::pump`].
pub struct IrqTx<W, const N: usize> {
    writer: Mutex<RefCell<Option<W>>>,
    queue: &'static TxQueue<N>,
}

impl<W, const N: usize> IrqTx<W, N> {
    pub const fn new(queue: &'static TxQueue<N>) -> Self {
        IrqTx {
            writer: Mutex::new(RefCell::new(None)),
            queue,
        }
    }

    /// From main, before the interrupt is unmasked: the transmit half.
    pub fn install(&self, writer: W) {
        critical_section::with(|cs| {
            self.writer.borrow_ref_mut(cs).replace(writer);
        });
    }

    /// From the TX interrupt, and from main after queuing: moves queued bytes
    /// into the UART with `write` (which takes what its FIFO has room for and
    /// says how many), then `arm`s the TX interrupt (`true`) while bytes are
    /// left, or disarms it (`false`) once none are, so an empty queue costs
    /// no interrupts. Before [`IrqTx::install`], does nothing.
    pub fn pump(&self, mut write: impl FnMut(&mut W, &[u8]) -> usize, arm: impl FnOnce(&mut W, bool)) {
        critical_section::with(|cs| {
            let mut writer = self.writer.borrow_ref_mut(cs);
            let Some(w) = writer.as_mut() else { return };
            let mut q = self.queue.bytes.borrow_ref_mut(cs);
            loop {
                let front = q.front();
                if front.is_empty() {
                    break;
                }
                let n = write(w, front).min(front.len());
                if n == 0 {
                    break;
                }
                q.consume(n);
            }
            arm(w, !q.is_empty());
        });
    }

    /// The transmit half of a [`QueuedLink`]: queues here, then calls `pump`
    /// (the board's function that calls [`IrqTx::pump`] with its UART's write).
    pub fn link(&'static self, pump: fn()) -> TxLink<N> {
        TxLink {
            queue: self.queue,
            pump,
        }
    }
}

/// What the node writes a link through on a board with an [`IrqTx`].
pub struct TxLink<const N: usize> {
    queue: &'static TxQueue<N>,
    pump: fn(),
}

impl<const N: usize> ErrorType for TxLink<N> {
    type Error = core::convert::Infallible;
}

impl<const N: usize> WriteReady for TxLink<N> {
    fn write_ready(&mut self) -> Result<bool, Self::Error> {
        Ok(critical_section::with(|cs| !self.queue.bytes.borrow_ref(cs).is_full()))
    }
}

impl<const N: usize> Write for TxLink<N> {
    /// Never waits: queues what fits and starts the interrupt on it.
    fn write(&mut self, buf: &[u8]) -> Result<usize, Self::Error> {
        let n = critical_section::with(|cs| self.queue.bytes.borrow_ref_mut(cs).extend(buf));
        (self.pump)();
        Ok(n)
    }

    fn flush(&mut self) -> Result<(), Self::Error> {
        (self.pump)();
        Ok(())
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

impl<W: Write + WriteReady, const N: usize> crate::node::Link for QueuedLink<W, N> {
    fn frame_ready(&mut self) -> bool {
        self.rx.frame_ready()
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
    fn the_ring_keeps_bytes_in_order_across_its_end() {
        let mut r = ByteRing::<8>::new();
        let mut out = [0u8; 8];
        for round in 0u8..5 {
            // 5 in, 5 out: the bytes wrap round the end of the buffer.
            let bytes: [u8; 5] = core::array::from_fn(|i| round * 10 + i as u8);
            assert_eq!(r.extend(&bytes), 5);
            assert_eq!(r.extend(&[99; 4]), 3, "only 3 more fit");
            assert!(r.is_full());
            assert_eq!(r.take(&mut out[..5]), 5);
            assert_eq!(out[..5], bytes);
            assert_eq!(r.take(&mut out), 3);
            assert_eq!(out[..3], [99; 3]);
            assert_eq!(r.take(&mut out), 0);
        }
    }

    #[test]
    fn a_source_that_can_wait_keeps_what_does_not_fit() {
        static Q: RxQueue<8> = RxQueue::new();
        let mut src = 0u8..12;
        let mut read = |buf: &mut [u8]| {
            let mut n = 0;
            for slot in buf.iter_mut().take(5) {
                let Some(b) = src.next() else { break };
                *slot = b;
                n += 1;
            }
            n
        };
        assert!(Q.fill_while_room(&mut read), "full after 8");
        let mut out = [0u8; 16];
        assert_eq!(Q.take(&mut out[..4]), 4);
        // The last 4 fit, across the ring's end, and fill it: more may wait.
        assert!(Q.fill_while_room(&mut read));
        assert_eq!(Q.take(&mut out[4..]), 8);
        assert!(out[..12].iter().copied().eq(0..12));
        assert!(!Q.fill_while_room(&mut read), "the source is empty");
        assert_eq!(Q.overruns(), 0);
    }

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
    fn a_frame_is_ready_once_its_delimiter_is_queued() {
        static Q: RxQueue<16> = RxQueue::new();
        let put = |bytes: &[u8]| {
            let mut bytes = bytes;
            Q.fill(|buf| {
                let n = bytes.len().min(buf.len());
                buf[..n].copy_from_slice(&bytes[..n]);
                bytes = &bytes[n..];
                n
            })
        };
        put(&[3, 1, 2]);
        assert!(!Q.is_empty() && !Q.frame_ready(), "a part frame waits");
        put(&[0, 5]);
        assert!(Q.frame_ready());
        let mut out = [0u8; 16];
        assert_eq!(Q.take(&mut out[..4]), 4);
        assert!(!Q.frame_ready(), "the delimiter was taken; a part of the next is left");
        // Half the queue is ready whatever it holds: more may not fit.
        put(&[7; 6]);
        assert!(!Q.frame_ready());
        put(&[7]);
        assert!(Q.frame_ready(), "8 of 16 bytes");
        assert_eq!(Q.take(&mut out[..7]), 7);
        // One byte left, at index 11 of 16: the next frame runs across the
        // ring's end, and its delimiter is found where it wrapped.
        put(&[9, 9, 9, 9]);
        assert!(!Q.frame_ready(), "5 bytes up to the ring's end, none a delimiter");
        put(&[0]);
        assert!(Q.frame_ready(), "the delimiter at index 0");
        assert_eq!(Q.take(&mut out), 6);
        assert_eq!(out[..6], [7, 9, 9, 9, 9, 0]);
        assert!(Q.is_empty() && !Q.frame_ready());
    }

    /// A UART whose FIFO takes `room` bytes, and whether its interrupt is armed.
    struct Fifo {
        sent: heapless::Vec<u8, 64>,
        room: usize,
        armed: bool,
    }

    fn pump(tx: &IrqTx<Fifo, 16>) {
        tx.pump(
            |f, bytes| {
                let n = bytes.len().min(f.room);
                f.room -= n;
                f.sent.extend_from_slice(&bytes[..n]).unwrap();
                n
            },
            |f, armed| f.armed = armed,
        );
    }

    #[test]
    fn queued_bytes_go_out_in_order_as_the_fifo_makes_room() {
        static QUEUE: TxQueue<16> = TxQueue::new();
        static TX: IrqTx<Fifo, 16> = IrqTx::new(&QUEUE);
        fn pump_tx() {
            pump(&TX);
        }
        TX.install(Fifo {
            sent: heapless::Vec::new(),
            room: 4,
            armed: false,
        });
        let mut link = TX.link(pump_tx);
        // 20 bytes: 16 fit the queue, the FIFO takes 4 of them at once.
        assert_eq!(link.write(&(0u8..20).collect::<heapless::Vec<u8, 20>>()).unwrap(), 16);
        let state =
            |f: fn(&Fifo) -> (usize, bool)| critical_section::with(|cs| f(TX.writer.borrow_ref(cs).as_ref().unwrap()));
        assert_eq!(state(|f| (f.sent.len(), f.armed)), (4, true));
        assert!(link.write_ready().unwrap());
        // The interrupt, each time the FIFO drains: the rest, then disarmed.
        for _ in 0..4 {
            critical_section::with(|cs| TX.writer.borrow_ref_mut(cs).as_mut().unwrap().room = 4);
            pump(&TX);
        }
        assert_eq!(state(|f| (f.sent.len(), f.armed)), (16, false));
        let sent = critical_section::with(|cs| TX.writer.borrow_ref(cs).as_ref().unwrap().sent.clone());
        assert_eq!(&sent[..], &(0u8..16).collect::<heapless::Vec<u8, 16>>()[..]);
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
