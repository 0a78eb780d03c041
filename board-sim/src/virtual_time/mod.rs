//! The chain in virtual time: the same node core, stepped by a
//! discrete-event scheduler instead of threads, so a chain of 64 boards runs
//! on two cores and the same run always gives the same figures.
//!
//! What costs time, and nothing else:
//! - a pixel costs what [`VirtualConfig::pixel`] says (a calibrated model
//!   of the real firmware);
//! - a byte on a link costs ten bit times at the baud rate, behind a
//!   transmit queue of 544 bytes that the UART's interrupt empties (the
//!   Pico firmware's), and a receiver that cannot keep up holds the sender
//!   off, as the thread mode's [`crate::uart`] does;
//! - a node routes whenever bytes come or go, and mid-pixel at most every
//!   [`firmware::node::MID_PIXEL_CHECK_US`], as the firmware routes between
//!   a pixel's rays (the paper's high priority): the pixel under way is
//!   pushed back by the routing;
//! - a poll costs [`VirtualConfig::poll_cycles`] where it moves bytes, and
//!   a quiet node's once a [`firmware::node::Node::route_period`]. Routing costs
//!   [`VirtualConfig::frame_cycles`] a frame and [`VirtualConfig::byte_cycles`]
//!   a byte moved, and what a poll sends leaves only when its routing is done;
//! - a pixel takes [`VirtualConfig::pixel_cycles`] more than the model's
//!   cost of it, as the firmware's loop does;
//! - with [`VirtualConfig::second_core`], as the Pico image runs, core 1
//!   traces the pixels one after another and routing pushes back none of
//!   them (`core1.rs`); the mid-pixel routing above is the single core's.

mod core1;
mod wire;

use crate::uart::RX_RING;
use core1::ModelledCore;
use firmware::node::{Activity, Clock, Config, Node, PixelCore};
use protocol::{Heard, HostEnd, Message};
use std::cell::{Cell, RefCell};
use std::cmp::Reverse;
use std::collections::{BinaryHeap, VecDeque};
use std::rc::Rc;
use std::sync::Arc;
use wire::{End, Moved, Wire, HOST};

/// What each image pixel costs the board modelled.
#[derive(Clone)]
pub struct PixelModel {
    /// Cycles of pixel (x, y).
    pub cycles: Arc<dyn Fn(u16, u16) -> u64 + Send + Sync>,
    /// The board's clock (RP2040: 133 MHz).
    pub cpu_hz: u32,
}

impl PixelModel {
    pub fn ns(&self, cycles: u64) -> u64 {
        (cycles as u128 * 1_000_000_000 / self.cpu_hz.max(1) as u128).min(u64::MAX as u128) as u64
    }
}

impl std::fmt::Debug for PixelModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "PixelModel at {} Hz", self.cpu_hz)
    }
}

#[derive(Clone)]
pub struct VirtualConfig {
    pub nodes: usize,
    pub baud: u32,
    /// What pixels cost; the nodes measure them in [`TICK_HZ`] ticks.
    pub pixel: PixelModel,
    pub poll_cycles: u64,
    pub frame_cycles: u64,
    pub byte_cycles: u64,
    /// What the firmware spends on a pixel besides the pixel: its loop and
    /// the pixel's bookkeeping, outside what its ticks count.
    pub pixel_cycles: u64,
    /// How long the last node waits for a neighbour at enumeration, in ms.
    pub neighbour_timeout_ms: u64,
    /// Each byte on every link is hit (a bit flipped or the byte lost) with
    /// this probability, as `noise:P` does in the thread mode.
    pub noise: f64,
    /// Core 1 traces while core 0 routes, as the Pico image does.
    pub second_core: bool,
}

/// The rate of the clock the nodes measure with: a Pico's timer, as in the
/// thread mode. It counts microseconds, not cycles, so the times a result
/// carries take the bytes they take from a Pico.
pub const TICK_HZ: u32 = crate::chain::SIM_TICK_HZ;

fn ticks_ns(ticks: u64) -> u64 {
    (ticks as u128 * 1_000_000_000 / TICK_HZ as u128) as u64
}

/// How often the firmware looks at its links between a pixel's rays (ns).
const MID_PIXEL_CHECK_NS: u64 = firmware::node::MID_PIXEL_CHECK_US * 1000;

/// The board's clock: cycles of virtual time. Rendering is paced by the
/// cost model; the pixel's colour is still really computed.
struct VirtualClock {
    now: Rc<Cell<u64>>,
    pixel: PixelModel,
    /// The pixel under way is done at this virtual time (ns).
    pixel_done: Cell<u64>,
    /// Set by a pixel started in this poll: its cost in ns.
    started: Cell<Option<u64>>,
    /// [`VirtualConfig::pixel_cycles`].
    overhead: u64,
    tick_rest: TickCarry,
    core1: Option<ModelledCore>,
}

/// Cycles times [`TICK_HZ`] measured but not yet a whole tick: a timer
/// read before and after each pixel loses no time over a patch.
#[derive(Default)]
struct TickCarry(Cell<u64>);

impl TickCarry {
    /// A pixel's `cycles` at `cpu_hz` as whole ticks, the rest kept for the next.
    fn ticks(&self, cycles: u64, cpu_hz: u32) -> u64 {
        let hz = cpu_hz.max(1) as u64;
        let scaled = self.0.get().saturating_add(cycles.saturating_mul(TICK_HZ as u64));
        self.0.set(scaled % hz);
        scaled / hz
    }
}

impl Clock for VirtualClock {
    fn now(&self) -> u64 {
        (self.now.get() as u128 * TICK_HZ as u128 / 1_000_000_000) as u64
    }

    fn measure(&self, (px, py): (u16, u16), pixel: impl FnOnce() -> [u8; 3]) -> ([u8; 3], u64) {
        let rgb = pixel();
        let cycles = (self.pixel.cycles)(px, py);
        // The pixel's ticks count its cost alone, as the firmware's do.
        self.started
            .set(Some(self.pixel.ns(cycles.saturating_add(self.overhead))));
        (rgb, self.tick_rest.ticks(cycles, self.pixel.cpu_hz))
    }

    /// One pixel a poll: its cost is charged when the poll is over.
    fn render_ready(&self) -> bool {
        self.started.get().is_none() && self.now.get() >= self.pixel_done.get()
    }

    /// Routing runs while the pixel's cost passes, in [`VirtualChain`]'s polls.
    fn routes_mid_pixel(&self) -> bool {
        false
    }

    fn pixel_core(&self) -> Option<&dyn PixelCore> {
        self.core1.as_ref().map(|c| c as &dyn PixelCore)
    }
}

struct VirtualNode {
    node: Node,
    up: End,
    down: End,
    clock: VirtualClock,
    moved: Rc<Cell<Moved>>,
    /// The one timer wake this node has pending.
    timer: u64,
    last_poll: Option<u64>,
    /// When the node last paid for a poll.
    charged_poll: Option<u64>,
    /// The one wake a busy node has pending, at its pixel's end (or when
    /// its routing is done), and the one for room in its transmit queues.
    busy: u64,
    drain: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum Wake {
    /// Bytes, a finished pixel or FIFO room: always honoured.
    Event,
    /// Heartbeats and timeouts: only the newest one counts.
    Timer,
    /// A busy node's next poll, and its transmit queues' room: only the
    /// newest of each counts. A node polls on every arrival, mid-pixel
    /// too; if each poll left a wake of its own behind, each polling again
    /// and leaving another, the wakes would grow without end.
    Busy,
    Drain,
}

/// Figures of one virtual run.
#[derive(Debug, Clone, Copy, Default)]
pub struct VirtualCounters {
    /// Bytes that reached the host (the return link, all framing included).
    pub host_bytes_up: u64,
    pub host_frames_dropped: u64,
}

/// A chain of boards in virtual time, driven from its host end.
pub struct VirtualChain {
    now: Rc<Cell<u64>>,
    nodes: Vec<VirtualNode>,
    queue: BinaryHeap<Reverse<(u64, usize, Wake)>>,
    host_down: Rc<RefCell<Wire>>,
    host_up: Rc<RefCell<Wire>>,
    /// When each frame on its way to the host arrives.
    host_frames: VecDeque<u64>,
    host: HostEnd,
    config: VirtualConfig,
    counters: VirtualCounters,
}

/// Idle nodes look at their timers this often (ns).
const TIMER_NS: u64 = 10_000_000;

impl VirtualChain {
    pub fn new(config: VirtualConfig) -> Self {
        let now = Rc::new(Cell::new(0));
        let n = config.nodes;
        let wire = |from, to| Rc::new(RefCell::new(Wire::new(config.baud, from, to, config.noise)));
        let host_down = wire(HOST, 0);
        let host_up = wire(0, HOST);
        // downs[i]: into node i from above; ups[i]: from node i upwards.
        let mut into: Vec<Option<Rc<RefCell<Wire>>>> = vec![Some(host_down.clone())];
        let mut out_up: Vec<Option<Rc<RefCell<Wire>>>> = vec![Some(host_up.clone())];
        for i in 1..n {
            into.push(Some(wire(i - 1, i)));
            out_up.push(Some(wire(i, i - 1)));
        }
        let nodes = (0..n)
            .map(|i| {
                let moved = Rc::new(Cell::new(Moved::default()));
                let end = |rx: Option<Rc<RefCell<Wire>>>, tx: Option<Rc<RefCell<Wire>>>| End {
                    rx,
                    tx,
                    now: now.clone(),
                    moved: moved.clone(),
                };
                let up = end(into[i].clone(), out_up[i].clone());
                let down = end(out_up.get(i + 1).cloned().flatten(), into.get(i + 1).cloned().flatten());
                let node = Node::new(Config {
                    board: "virtual",
                    tick_hz: TICK_HZ,
                    hard_float: false,
                    neighbour_timeout: config.neighbour_timeout_ms * TICK_HZ as u64 / 1000,
                });
                let clock = VirtualClock {
                    now: now.clone(),
                    pixel: config.pixel.clone(),
                    pixel_done: Cell::new(0),
                    started: Cell::new(None),
                    overhead: config.pixel_cycles,
                    tick_rest: TickCarry::default(),
                    core1: config
                        .second_core
                        .then(|| ModelledCore::new(now.clone(), config.pixel.clone(), config.pixel_cycles)),
                };
                VirtualNode {
                    node,
                    up,
                    down,
                    clock,
                    moved,
                    timer: 0,
                    last_poll: None,
                    charged_poll: None,
                    busy: 0,
                    drain: 0,
                }
            })
            .collect();
        let mut chain = VirtualChain {
            now,
            nodes,
            queue: BinaryHeap::new(),
            host_down,
            host_up,
            host_frames: VecDeque::new(),
            host: HostEnd::default(),
            config,
            counters: VirtualCounters::default(),
        };
        for i in 0..n {
            chain.set_timer(i, 0);
        }
        chain
    }

    /// Virtual time now, in ns.
    pub fn now_ns(&self) -> u64 {
        self.now.get()
    }

    /// Lets virtual time pass to `t_ns` where nothing happens before it
    /// (after [`VirtualChain::recv`] came back empty at `t_ns`).
    pub fn advance_to(&mut self, t_ns: u64) {
        self.now.set(self.now.get().max(t_ns));
    }

    /// The link between nodes `a` and `b` garbles every byte, both ways,
    /// from now until `until_ns`. False if they are not neighbours here.
    pub fn garble(&mut self, a: usize, b: usize, until_ns: u64) -> bool {
        let (a, b) = (a.min(b), a.max(b));
        if b != a + 1 || b >= self.nodes.len() {
            return false;
        }
        // Node b's upward link is the pair of wires to node a.
        let n = &self.nodes[b];
        for w in [&n.up.rx, &n.up.tx].into_iter().flatten() {
            w.borrow_mut().garbled_until = until_ns;
        }
        true
    }

    pub fn counters(&self) -> VirtualCounters {
        self.counters
    }

    fn set_timer(&mut self, i: usize, at: u64) {
        let node = &mut self.nodes[i];
        if node.timer <= self.now.get() || at < node.timer {
            node.timer = at;
            self.queue.push(Reverse((at, i, Wake::Timer)));
        }
    }

    fn wake(&mut self, to: usize, at: u64) {
        if to != HOST {
            self.queue.push(Reverse((at, to, Wake::Event)));
        }
    }

    /// The host sends a message now.
    pub fn send(&mut self, msg: &Message) {
        self.send_after(msg, 0);
    }

    /// The host sends a message `delay_ns` from now (its reply latency: a
    /// USB serial adapter's latency timer, say).
    pub fn send_after(&mut self, msg: &Message, delay_ns: u64) {
        self.host.send(msg);
        self.host_transmit(self.now.get() + delay_ns);
    }

    /// Puts what the host's link layer has ready on the wire down, from `at`.
    fn host_transmit(&mut self, at: u64) {
        let mut frames = Vec::new();
        {
            // The PC has a deep buffer: no FIFO limit on the host's side.
            let mut w = self.host_down.borrow_mut();
            self.host.output(&mut w.staged);
            if w.staged.is_empty() {
                return;
            }
            w.commit(at, &mut frames);
        }
        for t in frames {
            self.wake(0, t);
        }
    }

    /// Runs the chain until a message reaches the host, or virtual time
    /// passes `until_ns`.
    pub fn recv(&mut self, until_ns: u64) -> Option<Message> {
        loop {
            let frame = self.host_frames.front().copied();
            let event = self.queue.peek().map(|Reverse((t, ..))| *t);
            match (frame, event) {
                (None, None) => return None,
                (Some(f), e) if e.is_none_or(|e| f <= e) => {
                    if f > until_ns {
                        return None;
                    }
                    self.host_frames.pop_front();
                    self.now.set(self.now.get().max(f));
                    if let Some(m) = self.host_read() {
                        return Some(m);
                    }
                }
                _ => {
                    let e = event?;
                    if e > until_ns {
                        return None;
                    }
                    let Reverse((t, i, kind)) = self.queue.pop()?;
                    self.now.set(self.now.get().max(t));
                    let node = &self.nodes[i];
                    let stale = (kind == Wake::Timer && node.timer != t)
                        || (kind == Wake::Busy && node.busy != t)
                        || (kind == Wake::Drain && node.drain != t)
                        || node.last_poll == Some(self.now.get());
                    if !stale {
                        self.poll(i);
                    }
                }
            }
        }
    }

    fn host_read(&mut self) -> Option<Message> {
        let now = self.now.get();
        let mut w = self.host_up.borrow_mut();
        w.arrive(now);
        let was_held = w.sender_held;
        w.sender_held = false;
        let mut got = None;
        while let Some(b) = w.rx.pop_front() {
            self.counters.host_bytes_up += 1;
            match self.host.push(b) {
                Some(Heard::Message(m)) => {
                    got = Some(m);
                    break;
                }
                // Heartbeats are passed up so the host hears them.
                Some(Heard::Link) => {
                    got = Some(Message::Heartbeat);
                    break;
                }
                Some(Heard::Dropped { .. }) => self.counters.host_frames_dropped += 1,
                None => {}
            }
        }
        let from = w.from;
        drop(w);
        if was_held {
            self.wake(from, now);
        }
        // Acknowledgements and repeats go at once.
        self.host_transmit(now);
        got
    }

    fn poll(&mut self, i: usize) {
        let t = self.now.get();
        let n = &mut self.nodes[i];
        // Mid-pixel the firmware looks at its links every MID_PIXEL_CHECK_NS
        // at most and takes what came meanwhile; here a node looks when its
        // pixel ends too (the firmware, between pixels, as often as
        // mid-pixel: for sparse's 0.15 ms pixels, a little later than here).
        let pixel_done = n.clock.pixel_done.get();
        let check = n.last_poll.map(|p| p + MID_PIXEL_CHECK_NS);
        if let Some(due) = check
            .filter(|&due| pixel_done > t && due > t)
            .map(|due| due.min(pixel_done))
        {
            if n.busy != due {
                n.busy = due;
                self.queue.push(Reverse((due, i, Wake::Busy)));
            }
            return;
        }
        n.last_poll = Some(t);
        n.moved.set(Moved::default());
        n.clock.started.set(None);
        let activity = n.node.poll(&mut n.up, &mut n.down, &n.clock);
        let moved = n.moved.get();
        // A quiet node routes once a route period: the firmware renders on
        // for that long while no link wants it.
        let quiet = ticks_ns(n.node.route_period());
        let polled = moved.bytes > 0 || n.charged_poll.is_none_or(|c| t >= c + quiet);
        if polled {
            n.charged_poll = Some(t);
        }
        let c = &self.config;
        // Saturating: the costs are the caller's, and a wrap would make routing free.
        let cycles = (polled as u64 * c.poll_cycles)
            .saturating_add(moved.frames.saturating_mul(c.frame_cycles))
            .saturating_add(moved.bytes.saturating_mul(c.byte_cycles));
        let routing = n.clock.pixel.ns(cycles);
        let done = t + routing;
        // The pixel this poll started comes after its routing; one under
        // way yields to it, as the firmware routes between a pixel's rays.
        match n.clock.started.take() {
            Some(cost) => n.clock.pixel_done.set(done + cost),
            None if n.clock.pixel_done.get() > t => n.clock.pixel_done.set(n.clock.pixel_done.get() + routing),
            None => {}
        }
        let mut wakes: Vec<(usize, u64)> = Vec::new();
        let mut frames = Vec::new();
        let mut drain = u64::MAX;
        for w in [&n.up.tx, &n.down.tx].into_iter().flatten() {
            let mut w = w.borrow_mut();
            frames.clear();
            w.commit(done, &mut frames);
            if w.to == HOST {
                self.host_frames.extend(frames.iter().copied());
            } else {
                wakes.extend(frames.iter().map(|&f| (w.to, f)));
            }
            drain = drain.min(w.drains_at(done).unwrap_or(u64::MAX));
        }
        // A reader that made room wakes a sender it held off.
        for w in [&n.up.rx, &n.down.rx].into_iter().flatten() {
            let mut w = w.borrow_mut();
            if w.sender_held && w.rx.len() + w.flight.len() < RX_RING {
                w.sender_held = false;
                wakes.push((w.from, done));
            }
        }
        let mut busy = (activity == Activity::Busy).then(|| n.clock.pixel_done.get().max(done));
        if let Some(core1) = &n.clock.core1 {
            core1.settle(done);
            // A busy core 0 polls again straight away, which costs it a
            // poll; and as it polls on while core 1 traces, it sees each of
            // core 1's pixels when it is done.
            busy = busy.map(|b| b.max(t + n.clock.pixel.ns(c.poll_cycles.max(1))));
            if let Some(next) = core1.next_done() {
                busy = Some(busy.map_or(next, |b| b.min(next)).max(done));
            }
        }
        if let Some(at) = busy.filter(|&at| at != n.busy) {
            n.busy = at;
            self.queue.push(Reverse((at, i, Wake::Busy)));
        }
        if drain != u64::MAX && drain != n.drain {
            n.drain = drain;
            self.queue.push(Reverse((drain, i, Wake::Drain)));
        }
        for (to, at) in wakes {
            self.wake(to, at);
        }
        self.set_timer(i, t + TIMER_NS);
    }
}
