//! What the host's protocol runs over: a transport with its own clock.
//!
//! [`crate::control`] is written once against [`Transport`]. A wall-clock
//! [`crate::link::Connection`] (serial port, board-sim threads, QEMU) is one;
//! [`Stepped`] is the other, for chains that run only when the host lets
//! them (the virtual-time chain, the emulated RP2040 chain): there the
//! host's clock is the chain's, so its waits and replies cost emulated
//! time, not wall time, and a run is deterministic.

use crate::link::Incoming;
use anyhow::Result;
use protocol::Message;
use std::time::Duration;

/// The heartbeat period before [`Transport::keep_alive`] sets one: the link
/// layer needs one from the start, as a fresh link's first frame is sent
/// again in place of each heartbeat until it is answered (a board still
/// booting misses it).
pub const FIRST_HEARTBEAT: Duration = Duration::from_millis(100);

/// Byte and frame counts of the host's link to node 0.
#[derive(Debug, Clone, Copy, Default)]
pub struct LinkCounts {
    pub bytes_tx: u64,
    pub bytes_rx: u64,
    pub frames_dropped: u64,
    /// Valid frames received, heartbeats included.
    pub frames_rx: u64,
    /// Received bytes other than 0x00: a line held low reads as zeros.
    pub nonzero_rx: u64,
}

/// A fault injected by the chain itself, and when it struck.
#[derive(Debug, Clone)]
pub struct Fired {
    pub fault: board_sim::Fault,
    /// On the transport's clock.
    pub at: Duration,
}

/// The host's end of a chain. Times are on the transport's own clock, from
/// when it was opened.
pub trait Transport {
    fn send(&mut self, msg: &Message) -> Result<()>;
    /// The next incoming item, or `None` if nothing came before `deadline`.
    fn recv_until(&mut self, deadline: Duration) -> Option<Incoming>;
    /// Time on this transport's clock.
    fn now(&self) -> Duration;
    /// Drops anything already received (stale replies from an earlier phase).
    fn drain(&mut self);
    /// Sends a heartbeat whenever the link to node 0 has been quiet for
    /// `period`, so node 0 never takes the host for dead.
    fn keep_alive(&mut self, period: Duration);
    /// How long the port in use has been silent.
    fn silence(&self) -> Duration;
    /// Moves to a spare port to node 1 if there is one heard within
    /// `timeout`; says whether it did.
    fn switch_to_spare(&mut self, _timeout: Duration) -> bool {
        false
    }
    /// Whether the spare port is in use (node 0 is bypassed).
    fn on_spare(&self) -> bool {
        false
    }
    fn counts(&self) -> LinkCounts;
    /// Frames dropped on every host port.
    fn frames_dropped(&self) -> u64 {
        self.counts().frames_dropped
    }
    /// The render is under way, `share` of its patches back: a chain that
    /// injects its own faults fires those that are due.
    fn progress(&mut self, _share: f64) {}
    /// The render starts: fault times count from here.
    fn arm(&mut self) {}
    /// Faults this transport injected so far.
    fn fired(&self) -> Vec<Fired> {
        Vec::new()
    }
}

/// A chain that runs only when told to, on its own clock.
pub trait Steppable {
    /// Queues a frame from the host, sent from now on.
    fn send(&mut self, msg: &Message) -> Result<()>;
    /// Runs the chain until an item reaches the host or the clock reaches
    /// `until_ns`. Heartbeats are passed up too, so the host hears them.
    fn recv(&mut self, until_ns: u64) -> Option<Incoming>;
    /// Lets time pass to `t_ns` when nothing happens before it.
    fn advance_to(&mut self, t_ns: u64);
    fn now_ns(&self) -> u64;
    fn counts(&self) -> LinkCounts;
    /// Power to board `node` is cut. Says whether the chain can do that.
    fn kill(&mut self, _node: usize) -> bool {
        false
    }
    /// The link between nodes `a` and `b` garbles every byte until
    /// `until_ns`. Says whether the chain can do that.
    fn garble(&mut self, _a: usize, _b: usize, _until_ns: u64) -> bool {
        false
    }
    /// Moves the host to its spare port to node 1, if it has one that was
    /// heard within `timeout_ns`; says whether it did.
    fn switch_to_spare(&mut self, _timeout_ns: u64) -> bool {
        false
    }
    /// Whether the spare port is in use (node 0 is bypassed).
    fn on_spare(&self) -> bool {
        false
    }
}

/// A [`Steppable`] chain as a [`Transport`]: heartbeats on the host's side
/// and its own faults, in the chain's time.
pub struct Stepped<C> {
    pub chain: C,
    heartbeat_ns: u64,
    last_sent: u64,
    /// Items the chain passed up, heartbeats included.
    frames_rx: u64,
    last_heard: u64,
    started: Option<u64>,
    share: f64,
    faults: Vec<board_sim::Fault>,
    fired: Vec<Fired>,
}

impl<C: Steppable> Stepped<C> {
    /// `faults` are the kills and bursts this chain can carry out (see
    /// [`Steppable::kill`] and [`Steppable::garble`]).
    pub fn new(chain: C, faults: Vec<board_sim::Fault>) -> Self {
        let now = chain.now_ns();
        Stepped {
            chain,
            heartbeat_ns: FIRST_HEARTBEAT.as_nanos() as u64,
            last_sent: now,
            frames_rx: 0,
            last_heard: now,
            started: None,
            share: 0.0,
            faults,
            fired: Vec::new(),
        }
    }

    fn fire_due(&mut self) {
        use board_sim::{Fault, When};
        let Some(start) = self.started else { return };
        let now = self.chain.now_ns();
        let since = Duration::from_nanos(now.saturating_sub(start));
        let share = self.share;
        let due = |at: &When| match *at {
            When::Seconds(s) => since.as_secs_f64() >= s,
            When::Share(s) => share >= s,
        };
        let (now_due, later): (Vec<_>, Vec<_>) = self
            .faults
            .drain(..)
            .partition(|f| matches!(f, Fault::Kill { at, .. } | Fault::Burst { at, .. } if due(at)));
        self.faults = later;
        for f in now_due {
            let struck = match f {
                Fault::Kill { node, .. } => self.chain.kill(node),
                Fault::Burst { a, b, secs, .. } => self.chain.garble(a, b, now + (secs * 1e9) as u64),
                _ => false,
            };
            if struck {
                self.fired.push(Fired {
                    fault: f,
                    at: Duration::from_nanos(now),
                });
            }
        }
    }
}

impl<C: Steppable> Transport for Stepped<C> {
    fn send(&mut self, msg: &Message) -> Result<()> {
        self.last_sent = self.chain.now_ns();
        self.chain.send(msg)
    }

    fn recv_until(&mut self, deadline: Duration) -> Option<Incoming> {
        let deadline = deadline.as_nanos() as u64;
        loop {
            self.fire_due();
            let beat = self.last_sent + self.heartbeat_ns;
            let until = beat.min(deadline);
            let item = self.chain.recv(until);
            self.frames_rx += item.is_some() as u64;
            match item {
                Some(Incoming::Message(Message::Heartbeat)) => {
                    self.last_heard = self.chain.now_ns();
                    continue;
                }
                Some(item) => {
                    if matches!(item, Incoming::Message(_) | Incoming::ForeignNode { .. }) {
                        self.last_heard = self.chain.now_ns();
                    }
                    return Some(item);
                }
                None => {}
            }
            // Time stands still between events: move it on to the stop.
            self.chain.advance_to(until);
            if until >= deadline {
                return None;
            }
            let _ = self.send(&Message::Heartbeat);
        }
    }

    fn now(&self) -> Duration {
        Duration::from_nanos(self.chain.now_ns())
    }

    fn drain(&mut self) {
        let now = self.chain.now_ns();
        while self.chain.recv(now).is_some() {}
    }

    fn keep_alive(&mut self, period: Duration) {
        self.heartbeat_ns = period.as_nanos().max(1) as u64;
    }

    fn silence(&self) -> Duration {
        Duration::from_nanos(self.chain.now_ns().saturating_sub(self.last_heard))
    }

    fn switch_to_spare(&mut self, timeout: Duration) -> bool {
        let moved = self.chain.switch_to_spare(timeout.as_nanos() as u64);
        if moved {
            // Silence counts on the port now in use.
            self.last_heard = self.chain.now_ns();
        }
        moved
    }

    fn on_spare(&self) -> bool {
        self.chain.on_spare()
    }

    fn counts(&self) -> LinkCounts {
        // What a stepped chain sends up is frames, every byte of them counted.
        let c = self.chain.counts();
        LinkCounts {
            frames_rx: self.frames_rx,
            nonzero_rx: c.bytes_rx,
            ..c
        }
    }

    fn progress(&mut self, share: f64) {
        self.share = share;
        self.fire_due();
    }

    fn arm(&mut self) {
        self.started = Some(self.chain.now_ns());
    }

    fn fired(&self) -> Vec<Fired> {
        self.fired.clone()
    }
}
