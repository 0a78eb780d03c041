//! One calculator node: the paper's `throughput`, `render` and `feedback`.
//!
//! The paper runs `throughput` and `feedback` at high priority and `render`
//! at low priority (`PRI PAR`). Here [`Node::poll`] does all routing a link
//! has ready before it renders, and while it renders it looks at its links
//! every [`MID_PIXEL_CHECK_US`], between pixels and between the rays of a
//! pixel (the tracer calls back before every ray), and routes if a whole
//! frame has come in. So a request passing a busy node waits a millisecond
//! at most, not a costly pixel or a patch.
//! The node is a `Router` (everything but the scene) beside the loaded
//! [`Scene`], so that routing can run while the scene is being traced.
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
pub use port::{Link, Links, NoLink, ARQ_BYTES};
use port::{Port, Side};
use protocol::{
    Message, NodeId, NumberFormat, Patch, PixelEncoding, SceneCapacity, MAX_LIGHTS, MAX_MATERIALS, MAX_PLANES,
    MAX_SLOTS, MAX_SPHERES, MAX_WORLD_BYTES, PROTOCOL_VERSION,
};
use render::Work;
pub use render::{PixelCore, Scene, PIXELS_IN_FLIGHT};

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
    /// Whether the node routes between the rays of a pixel. A simulated
    /// board computes a pixel in no time and routes while its cost passes.
    fn routes_mid_pixel(&self) -> bool {
        true
    }
    /// The board's second core, where it traces pixels while this one
    /// routes; with none, the node traces between its routing.
    fn pixel_core(&self) -> Option<&dyn PixelCore> {
        None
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
    /// The count went down at `since`; silence until `deadline` makes this
    /// node the last. `bytes`: what the link below had brought in when the
    /// deadline was set.
    Probing {
        since: u64,
        deadline: u64,
        bytes: u32,
    },
    Present,
    Absent,
}

/// The number formats every node renders.
pub const FORMATS: u8 = NumberFormat::F32.bit() | NumberFormat::Fixed16.bit();

/// Heartbeat period and neighbour timeout before the host sets them.
const DEFAULT_HEARTBEAT_MS: u16 = 25;
const DEFAULT_TIMEOUT_MS: u16 = 250;

/// How often a rendering node looks at its links, between pixels and
/// between a pixel's rays, in µs: so that a request waits at most a
/// millisecond at each busy node, not a costly pixel (glass's take
/// 18 ms on an RP2040). Looking every 100 µs did no better on eight
/// emulated Picos (whitted 0.3447 s against 0.3499, sparse 0.3016 against
/// 0.2967) for ten times the looks.
pub const MID_PIXEL_CHECK_US: u64 = 1000;

/// Rays between two looks at the clock mid-pixel.
const RAYS_PER_CLOCK_READ: u8 = 8;

/// Links a node has: up, down and a spare each way.
pub const LINKS: usize = 4;

/// The job whose scene is loaded, and its image size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Loaded {
    job: u16,
    width: u16,
    height: u16,
}

pub struct Node {
    router: Router,
    /// The tracer of [`Router::loaded`]'s job; stale while that is `None`.
    scene: Option<Scene>,
}

/// Everything a node does but trace: the links, the paper's `throughput`
/// and `feedback`, the host's requests, and the patches held.
struct Router {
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
    loaded: Option<Loaded>,
    /// When the node last routed.
    last_route: u64,
    /// Ticks spent routing between rays, kept out of pixel costs.
    mid_pixel_ticks: u64,
    /// When the links were last looked at while rendering, and how often they are.
    mid_pixel_check: u64,
    /// Rays traced, counted to read the clock only every few.
    rays: u8,
    check_ticks: u64,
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
        Node {
            router: Router::new(config),
            scene: None,
        }
    }

    pub fn id(&self) -> NodeId {
        self.router.id
    }

    pub fn status(&self) -> Status {
        let r = &self.router;
        let spare = |s: Side| matches!(s, Side::UpSpare | Side::DownSpare);
        if spare(r.active_up) || spare(r.active_down) {
            Status::Bypass
        } else if r.ports.iter().any(|p| p.lost) {
            Status::Fault
        } else if r.rendering.is_some() {
            Status::Rendering
        } else {
            Status::Idle
        }
    }

    /// What each link's ARQ did: up, down, up spare, down spare.
    pub fn link_stats(&self) -> [protocol::ArqStats; LINKS] {
        self.router.ports.each_ref().map(|p| p.arq.stats)
    }

    /// A patch is being rendered (or its result waits to go up).
    pub fn rendering(&self) -> bool {
        self.router.rendering.is_some()
    }

    /// How long a rendering node goes without routing while no frame comes
    /// in and it has nothing to send, in clock ticks (a pixel more at
    /// most): half a heartbeat, so its heartbeats go out at most that late.
    pub fn route_period(&self) -> u64 {
        self.router.route_period()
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
    /// then rendering, a pixel or as many as fit a route period in which no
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
        let mut links = Links {
            up,
            down,
            up_spare,
            down_spare,
        };
        self.poll_links(&mut links, clock)
    }

    /// [`Node::poll_spares`] over the four links together.
    pub fn poll_links<U: Link, D: Link, U2: Link, D2: Link, C: Clock>(
        &mut self,
        links: &mut Links<'_, U, D, U2, D2>,
        clock: &C,
    ) -> Activity {
        let core = clock.pixel_core();
        if let Some(core) = core {
            self.take_pixels(core);
        }
        self.router.route(links, clock);
        if self.load_scene(clock) {
            self.router.transmit_all(links);
        }
        if let Some(core) = core {
            // Routing never waits for a pixel here: the loop goes on at once.
            self.hand_pixels(core, clock);
        } else {
            self.render_on_this_core(links, clock);
        }
        // A rendering node is busy whatever its links hold: asking four of
        // them first cost node 0 0.3% of its cycles (sparse, eight Picos).
        // With a second core tracing, only a finished patch keeps it busy;
        // the board knows when its core still traces.
        let r = &self.router;
        let rendering = match core {
            Some(_) => r.rendering.as_ref().is_some_and(|w| w.done()),
            None => r.rendering.is_some(),
        };
        if rendering || r.ports.iter().any(|p| p.arq.has_output()) {
            Activity::Busy
        } else {
            Activity::Idle
        }
    }

    /// Renders on this core, a pixel and more while no link wants a look.
    fn render_on_this_core<U: Link, D: Link, U2: Link, D2: Link, C: Clock>(
        &mut self,
        links: &mut Links<'_, U, D, U2, D2>,
        clock: &C,
    ) {
        // render, at low priority: a pixel, and more while no link has a
        // frame to take in or anything to send, for up to half a heartbeat,
        // when heartbeats and timeouts want a look at the links. Routing
        // four links costs an RP2040 about 4,400 cycles, a quarter of one of
        // sparse's pixels; done every millisecond, it cost a lone emulated
        // Pico 1-2% of its render time (whitted 64x48 1.9396 s against
        // 1.9194 s, sparse 96x96 1.5268 s against 1.4997 s).
        // The links are looked at between pixels as often as between rays,
        // every MID_PIXEL_CHECK_US: looking after each of sparse's pixels
        // cost a lone emulated Pico 3% (a critical section a link).
        let started = clock.now();
        let budget = self.router.route_period();
        loop {
            self.render_pixel(links, clock);
            let r = &mut self.router;
            if !(r.rendering.as_ref().is_some_and(|w| !w.done()) && clock.render_ready()) {
                break;
            }
            let now = clock.now();
            if now.wrapping_sub(started) >= budget {
                break;
            }
            if now.wrapping_sub(r.mid_pixel_check) >= r.check_ticks {
                r.mid_pixel_check = now;
                if r.ports.iter().any(|p| p.arq.has_output()) || links.frame_ready() {
                    break;
                }
            }
        }
    }
}

impl Router {
    fn new(config: Config) -> Self {
        let hz = config.tick_hz as u64;
        Router {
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
            loaded: None,
            last_route: 0,
            mid_pixel_ticks: 0,
            mid_pixel_check: 0,
            rays: 0,
            check_ticks: hz * MID_PIXEL_CHECK_US / 1_000_000,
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

    /// See [`Node::route_period`].
    fn route_period(&self) -> u64 {
        self.heartbeat / 2
    }

    /// The paper's high-priority processes, `throughput` and `feedback`:
    /// everything the links have ready, and this node's finished patch.
    fn route<U: Link, D: Link, U2: Link, D2: Link, C: Clock>(
        &mut self,
        links: &mut Links<'_, U, D, U2, D2>,
        clock: &C,
    ) {
        self.feedback_local(clock);
        let now = clock.now();
        self.last_route = now;
        self.receive_from(Side::Up, links.up, now);
        self.receive_from(Side::UpSpare, links.up_spare, now);
        self.receive_from(Side::Down, links.down, now);
        self.receive_from(Side::DownSpare, links.down_spare, now);
        let now = clock.now();
        self.end_count_if_last(now);
        self.check_links(now);
        self.transmit_all(links);
    }

    /// Before a ray: every [`RAYS_PER_CLOCK_READ`] rays a clock read, and
    /// every [`MID_PIXEL_CHECK_US`] a look at the links
    /// ([`Router::mid_pixel`]). A clock read before every ray cost whitted
    /// 2.7% of its pixel time on an RP2040 (some 26 rays a pixel).
    #[inline(always)]
    fn between_rays<U: Link, D: Link, U2: Link, D2: Link, C: Clock>(
        &mut self,
        links: &mut Links<'_, U, D, U2, D2>,
        clock: &C,
    ) {
        self.rays = self.rays.wrapping_add(1);
        if self.rays.is_multiple_of(RAYS_PER_CLOCK_READ)
            && clock.now().wrapping_sub(self.mid_pixel_check) >= self.check_ticks
        {
            self.mid_pixel(links, clock);
        }
    }

    /// Routes mid-pixel if a link has a frame for the node, or every half
    /// heartbeat for heartbeats and timeouts, and else only feeds links
    /// that can take what it holds. (Routing every millisecond cost a lone
    /// RP2040 2% of its render time.)
    #[inline(never)]
    fn mid_pixel<U: Link, D: Link, U2: Link, D2: Link, C: Clock>(
        &mut self,
        links: &mut Links<'_, U, D, U2, D2>,
        clock: &C,
    ) {
        let now = clock.now();
        self.mid_pixel_check = now;
        if links.frame_ready() || now.wrapping_sub(self.last_route) >= self.route_period() {
            self.route(links, clock);
            let spent = clock.now().wrapping_sub(now);
            self.mid_pixel_ticks = self.mid_pixel_ticks.wrapping_add(spent);
        } else {
            self.transmit_all(links);
        }
    }

    /// A request from above, whether read as a whole message or, as
    /// `Port::receive` reads requests, its patch alone.
    fn on_render(&mut self, side: Side, patch: Patch, now: u64) {
        self.active_up = side;
        self.render_since.get_or_insert(now);
        self.throughput(patch, now)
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
            Message::Render(patch) => self.on_render(side, patch, now),
            Message::Report => self.report(now),
            Message::Audit { seq } => self.audit(seq, now),
            // Upstream-bound kinds arriving from upstream are nonsense; drop them.
            _ => {}
        }
    }
}

impl<U: Link, D: Link, U2: Link, D2: Link> Links<'_, U, D, U2, D2> {
    /// Whether any link has a frame for the node (see [`Link::frame_ready`]).
    fn frame_ready(&mut self) -> bool {
        self.up.frame_ready() || self.down.frame_ready() || self.up_spare.frame_ready() || self.down_spare.frame_ready()
    }
}
