//! One calculator node: the paper's `throughput`, `render` and `feedback`.
//!
//! The paper runs `throughput` and `feedback` at high priority and `render`
//! at low priority (`PRI PAR`). Here [`Node::poll`] does all routing a link
//! has ready before it renders a single pixel, so a request passing a busy
//! node waits at most one pixel, never a patch.
//!
//! The node is sans-IO apart from the embedded-io traits: it never blocks.
//! It reads only when it is sure it can queue what the frame will produce,
//! so a full link pushes back instead of dropping frames.
//!
//! Robustness (the paper's section 5.2, taken further): every link carries
//! heartbeats when it is quiet, and a neighbour silent for the timeout is
//! lost for the rest of the job. Nothing waits on a lost link: what was
//! queued for it is dropped, the node switches to its spare link to the node
//! after next where one is wired, and reports the loss to the host, which
//! audits who holds what and hands out the patches that were lost.
//!
//! One file a part:
//! - `throughput.rs`: requests from above, kept or passed on;
//! - `render.rs`: the loaded scene and the patch being traced, a pixel a poll;
//! - `feedback.rs`: results from below and from `render`, passed up;
//! - `control.rs`: the host's other requests: the count, the scene, Report, Audit;
//! - `port.rs`: the links under all of them: framing queues, heartbeats, loss.

mod control;
mod feedback;
mod port;
mod render;
#[cfg(test)]
mod tests;
mod throughput;

use control::SceneStore;
use heapless::Deque;
pub use port::{Link, NoLink, ARQ_BYTES};
use port::{Port, Side};
use protocol::{
    Message, NodeId, NumberFormat, Patch, PixelEncoding, SceneCapacity, MAX_LIGHTS, MAX_MATERIALS, MAX_PLANES,
    MAX_SLOTS, MAX_SPHERES, MAX_WORLD_BYTES, PROTOCOL_VERSION,
};
pub use render::Scene;
use render::Work;

/// The board's clock, in ticks of [`Config::tick_hz`].
pub trait Clock {
    fn now(&self) -> u64;
    /// Computes image pixel `at` with `pixel` and says what it cost in
    /// ticks. A simulated board charges the cost of the board it stands for
    /// and is not [`Clock::render_ready`] until that has passed.
    fn measure(&self, _at: (u16, u16), pixel: impl FnOnce() -> [u8; 3]) -> ([u8; 3], u64) {
        let before = self.now();
        let rgb = pixel();
        (rgb, self.now().saturating_sub(before))
    }
    /// False while a simulated board is still "computing" its last pixel;
    /// routing goes on meanwhile.
    fn render_ready(&self) -> bool {
        true
    }
}

#[derive(Debug, Clone)]
pub struct Config {
    pub board: &'static str,
    pub tick_hz: u32,
    /// f32 runs on an FPU (reported so the host can pick the cheaper format).
    pub hard_float: bool,
    /// How long the next node may take to answer enumeration before this
    /// node takes itself as the last.
    pub neighbour_timeout: u64,
}

/// What a status LED shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Status {
    Idle,
    Rendering,
    /// A neighbour was lost during this job.
    Fault,
    /// A neighbour was lost and this node reaches past it over a spare link.
    Bypass,
}

/// What the node has left to do after a poll; a board may sleep when idle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activity {
    Idle,
    Busy,
}

/// What the node knows of the node below it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Downstream {
    Unknown,
    /// The count went down; silence until `deadline` makes this node the last.
    Probing {
        deadline: u64,
    },
    Present,
    Absent,
}

/// The number formats every node renders.
pub const FORMATS: u8 = NumberFormat::F32.bit() | NumberFormat::Fixed16.bit();

/// Heartbeat period and neighbour timeout before the host sets them.
const DEFAULT_HEARTBEAT_MS: u16 = 25;
const DEFAULT_TIMEOUT_MS: u16 = 250;

/// Links a node has: up, down and a spare each way.
pub const LINKS: usize = 4;

pub struct Node {
    config: Config,
    id: NodeId,
    host_protocol: u16,
    ports: [Port; LINKS],
    /// Where the host's requests come from, and so where answers go.
    active_up: Side,
    /// Where requests go on to.
    active_down: Side,
    downstream: Downstream,
    heartbeat: u64,
    timeout: u64,
    store: SceneStore,
    scene: Option<(u16, Scene)>,
    /// How the loaded job's pixels go back.
    encoding: PixelEncoding,
    rendering: Option<Work>,
    /// Patches accepted behind the one rendering: the paper's buffer, as
    /// deep as the host asked (`slots - 1`).
    waiting: Deque<Patch, { MAX_SLOTS - 1 }>,
    slots: u8,
    patches: u32,
    busy_ticks: u64,
    /// Clock when the first render request of the scene arrived.
    render_since: Option<u64>,
    /// Clock when the last result was queued, this job.
    last_result: Option<u64>,
    /// The job whose requests this node, lacking its scene, has reported.
    reported_no_scene: Option<u16>,
}

impl Node {
    pub fn new(config: Config) -> Self {
        let hz = config.tick_hz as u64;
        Node {
            config,
            id: protocol::UNCOUNTED,
            host_protocol: PROTOCOL_VERSION,
            ports: [Port::new(), Port::new(), Port::new(), Port::new()],
            active_up: Side::Up,
            active_down: Side::Down,
            downstream: Downstream::Unknown,
            heartbeat: hz * DEFAULT_HEARTBEAT_MS as u64 / 1000,
            timeout: hz * DEFAULT_TIMEOUT_MS as u64 / 1000,
            store: SceneStore::new(),
            scene: None,
            encoding: PixelEncoding::Rgb888,
            rendering: None,
            waiting: Deque::new(),
            slots: 2,
            patches: 0,
            busy_ticks: 0,
            render_since: None,
            last_result: None,
            reported_no_scene: None,
        }
    }

    pub fn id(&self) -> NodeId {
        self.id
    }

    pub fn status(&self) -> Status {
        let spare = |s: Side| matches!(s, Side::UpSpare | Side::DownSpare);
        if spare(self.active_up) || spare(self.active_down) {
            Status::Bypass
        } else if self.ports.iter().any(|p| p.lost) {
            Status::Fault
        } else if self.rendering.is_some() {
            Status::Rendering
        } else {
            Status::Idle
        }
    }

    /// What each link's ARQ did: up, down, up spare, down spare.
    pub fn link_stats(&self) -> [protocol::ArqStats; LINKS] {
        self.ports.each_ref().map(|p| p.arq.stats)
    }

    /// A patch is being rendered (or its result waits to go up).
    pub fn rendering(&self) -> bool {
        self.rendering.is_some()
    }

    /// The capacities reported at enumeration.
    pub fn capacity() -> SceneCapacity {
        SceneCapacity {
            bytes: MAX_WORLD_BYTES as u32,
            materials: MAX_MATERIALS as u8,
            spheres: MAX_SPHERES as u8,
            planes: MAX_PLANES as u8,
            lights: MAX_LIGHTS as u8,
        }
    }

    /// [`Node::poll_spares`] for a board with no spare links.
    pub fn poll<U: Link, D: Link, C: Clock>(&mut self, up: &mut U, down: &mut D, clock: &C) -> Activity {
        self.poll_spares(up, down, &mut NoLink, &mut NoLink, clock)
    }

    /// Does everything that can be done now without waiting: routing first,
    /// then rendering, a pixel or as many as fit a millisecond in which no
    /// link wants the node. `up_spare` and `down_spare` are
    /// the bypass links to the node before the previous and after the next.
    pub fn poll_spares<U: Link, D: Link, U2: Link, D2: Link, C: Clock>(
        &mut self,
        up: &mut U,
        down: &mut D,
        up_spare: &mut U2,
        down_spare: &mut D2,
        clock: &C,
    ) -> Activity {
        self.transmit_all(up, down, up_spare, down_spare);
        self.feedback_local(clock);
        // throughput and feedback: everything the links have ready.
        let now = clock.now();
        self.receive_from(Side::Up, up, now);
        self.receive_from(Side::UpSpare, up_spare, now);
        self.receive_from(Side::Down, down, now);
        self.receive_from(Side::DownSpare, down_spare, now);
        let now = clock.now();
        self.end_count_if_last(now);
        self.check_links(now);
        self.transmit_all(up, down, up_spare, down_spare);
        // render, at low priority: a pixel, and more while no link has
        // anything to take in or send, for up to a millisecond (SysTick's tick).
        // A poll of four links costs an RP2040 about 4,400 cycles, a quarter
        // of one of sparse's pixels.
        let started = clock.now();
        let budget = self.config.tick_hz as u64 / 1000;
        loop {
            self.render_pixel(clock);
            let more = self.rendering.as_ref().is_some_and(|w| !w.done())
                && clock.render_ready()
                && clock.now().wrapping_sub(started) < budget
                && !self.ports.iter().any(|p| p.arq.has_output())
                && !(heard(up) || heard(down) || heard(up_spare) || heard(down_spare));
            if !more {
                break;
            }
        }
        let queued = self.ports.iter().any(|p| p.arq.has_output());
        if self.rendering.is_some() || queued {
            Activity::Busy
        } else {
            Activity::Idle
        }
    }

    /// Everything from above, by kind, as in the paper: a request is taken
    /// here, passed on, or both.
    fn on_upstream(&mut self, side: Side, msg: Message, now: u64) {
        if msg == Message::Heartbeat {
            return;
        }
        // Answer the way the host's requests come: after an upstream node
        // fails, they arrive over the spare link.
        if !matches!(msg, Message::Enumerate { .. }) || side == Side::Up {
            self.active_up = side;
        }
        match msg {
            Message::Enumerate {
                next_id,
                protocol,
                heartbeat_ms,
                timeout_ms,
                slots,
            } => self.enumerate(next_id, protocol, heartbeat_ms, timeout_ms, slots, now),
            Message::SceneBegin {
                job,
                len,
                checksum,
                encoding,
            } => {
                self.send_down(&msg, now);
                self.begin_scene(job, len, checksum, encoding, now)
            }
            Message::SceneSegment { job, offset, ref data } => {
                self.send_down(&msg, now);
                self.store_segment(job, offset as usize, data, now);
            }
            Message::Render(patch) => {
                self.render_since.get_or_insert(now);
                self.throughput(patch, now)
            }
            Message::Report => self.report(now),
            Message::Audit { seq } => self.audit(seq, now),
            // Upstream-bound kinds arriving from upstream are nonsense; drop them.
            _ => {}
        }
    }
}

/// Whether `link` has a byte waiting (or cannot say).
fn heard(link: &mut impl Link) -> bool {
    link.read_ready().unwrap_or(true)
}
