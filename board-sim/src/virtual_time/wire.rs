//! The links of the virtual chain: one [`Wire`] a direction, with its
//! line time, FIFO and noise, and the node's [`End`] of a link over two.

use crate::uart::{RX_RING, TX_QUEUE};
use std::cell::{Cell, RefCell};
use std::collections::VecDeque;
use std::rc::Rc;

/// The UART's own transmit FIFO (RP2040: 32 bytes), which wakes the node
/// half empty.
pub(super) const TX_FIFO: usize = 32;

/// Who is at the end of a wire.
pub(super) const HOST: usize = usize::MAX;

/// One direction of one link.
pub(super) struct Wire {
    pub(super) byte_ns: u64,
    pub(super) to: usize,
    pub(super) from: usize,
    /// Bytes on the line or waiting in the FIFO, with when each arrives.
    pub(super) flight: VecDeque<(u64, u8)>,
    /// Written during the poll under way: sent once its routing is done.
    pub(super) staged: Vec<u8>,
    /// When the line finishes its last queued byte.
    pub(super) line_free: u64,
    /// Arrived, not yet read.
    pub(super) rx: VecDeque<u8>,
    /// The sender was held off by a full receiver and wants a wake.
    pub(super) sender_held: bool,
    pub(super) carried: u64,
    /// Each byte's chance of being hit ([`super::VirtualConfig::noise`]), and the
    /// line's own random state.
    pub(super) noise: f64,
    pub(super) rng: u64,
    /// Every byte sent before this time is garbled (`burst:A-B@T+D`).
    pub(super) garbled_until: u64,
}

impl Wire {
    pub(super) fn new(baud: u32, from: usize, to: usize, noise: f64) -> Self {
        let byte_ns = 10_000_000_000 / baud.max(1) as u64;
        Wire {
            byte_ns,
            to,
            from,
            flight: VecDeque::new(),
            staged: Vec::new(),
            line_free: 0,
            rx: VecDeque::new(),
            sender_held: false,
            carried: 0,
            noise,
            // Fixed per line, so that runs repeat.
            rng: 0x9e37_79b9_7f4a_7c15 ^ ((from as u64) << 32 | to as u64).wrapping_mul(0x2545_f491_4f6c_dd1d) | 1,
            garbled_until: 0,
        }
    }

    pub(super) fn arrive(&mut self, now: u64) {
        while self.flight.front().is_some_and(|(t, _)| *t <= now) {
            if let Some((_, b)) = self.flight.pop_front() {
                self.rx.push_back(b);
            }
        }
    }

    /// Bytes the sender has queued ahead of the line.
    pub(super) fn queued(&self, now: u64) -> usize {
        self.flight.len() - self.flight.partition_point(|(t, _)| *t <= now) + self.staged.len()
    }

    pub(super) fn room(&mut self, now: u64) -> usize {
        self.arrive(now);
        let fifo = TX_QUEUE.saturating_sub(self.queued(now));
        let ring = RX_RING.saturating_sub(self.rx.len() + self.flight.len() + self.staged.len());
        if ring == 0 {
            self.sender_held = true;
        }
        fifo.min(ring)
    }

    /// Puts the staged bytes on the line from `at`; returns when each frame
    /// (its closing zero) arrives.
    pub(super) fn commit(&mut self, at: u64, frames: &mut Vec<u64>) {
        for b in self.staged.drain(..) {
            let end = self.line_free.max(at) + self.byte_ns;
            self.line_free = end;
            self.carried += 1;
            // The frame's end is woken for whatever the noise did to it.
            if b == 0 {
                frames.push(end);
            }
            let noise = if end <= self.garbled_until {
                crate::BURST_NOISE
            } else {
                self.noise
            };
            if let Some(b) = crate::uart::through_noise(&mut self.rng, noise, b) {
                self.flight.push_back((end, b));
            }
        }
    }

    /// When the FIFO will be half empty again, if it holds anything.
    pub(super) fn drains_at(&self, now: u64) -> Option<u64> {
        let pending = self.flight.len() - self.flight.partition_point(|(t, _)| *t <= now);
        let keep = TX_FIFO / 2;
        (pending > 0).then(|| {
            if pending > keep {
                self.flight[self.flight.len() - 1 - keep].0
            } else {
                self.line_free
            }
        })
    }
}

/// What one poll moved: charged as routing time.
#[derive(Default, Clone, Copy)]
pub(super) struct Moved {
    pub(super) bytes: u64,
    pub(super) frames: u64,
}

/// A node's end of a link in virtual time; `None` sides are unwired.
pub(super) struct End {
    pub(super) rx: Option<Rc<RefCell<Wire>>>,
    pub(super) tx: Option<Rc<RefCell<Wire>>>,
    pub(super) now: Rc<Cell<u64>>,
    pub(super) moved: Rc<Cell<Moved>>,
}

impl embedded_io::ErrorType for End {
    type Error = core::convert::Infallible;
}

impl embedded_io::ReadReady for End {
    fn read_ready(&mut self) -> Result<bool, Self::Error> {
        Ok(self.rx.as_ref().is_some_and(|w| {
            let mut w = w.borrow_mut();
            w.arrive(self.now.get());
            !w.rx.is_empty()
        }))
    }
}

/// A virtual board renders one pixel a poll and routes only between polls,
/// which come when a frame arrives ([`super::VirtualChain`]), so it never
/// asks whether a frame waits: a byte waiting will do.
impl firmware::node::Link for End {}

impl embedded_io::Read for End {
    fn read(&mut self, buf: &mut [u8]) -> Result<usize, Self::Error> {
        let Some(w) = &self.rx else { return Ok(0) };
        let mut w = w.borrow_mut();
        w.arrive(self.now.get());
        let mut m = self.moved.get();
        let mut n = 0;
        while n < buf.len() {
            let Some(b) = w.rx.pop_front() else { break };
            buf[n] = b;
            n += 1;
            m.frames += (b == 0) as u64;
        }
        m.bytes += n as u64;
        self.moved.set(m);
        Ok(n)
    }
}

impl embedded_io::WriteReady for End {
    fn write_ready(&mut self) -> Result<bool, Self::Error> {
        Ok(self.tx.as_ref().is_none_or(|w| w.borrow_mut().room(self.now.get()) > 0))
    }
}

impl embedded_io::Write for End {
    fn write(&mut self, buf: &[u8]) -> Result<usize, Self::Error> {
        let Some(w) = &self.tx else { return Ok(buf.len()) };
        let mut w = w.borrow_mut();
        let n = w.room(self.now.get()).min(buf.len());
        w.staged.extend_from_slice(&buf[..n]);
        let mut m = self.moved.get();
        m.bytes += n as u64;
        self.moved.set(m);
        Ok(n)
    }

    fn flush(&mut self) -> Result<(), Self::Error> {
        Ok(())
    }
}
