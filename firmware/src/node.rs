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

use crate::scalar::Q16;
use crate::trace::Tracer;
use embedded_io::{ErrorType, Read, ReadReady, Write, WriteReady};
use heapless::{Deque, String, Vec};
use protocol::{
    checksum, encode, Decoder, ErrorCode, Event, LinkCounters, Message, NodeId, NodeInfo, NodeStats, NumberFormat,
    Patch, PixelEncoding, Pixels, SceneCapacity, World, MAX_FRAME, MAX_LIGHTS, MAX_MATERIALS, MAX_PATCH_EDGE,
    MAX_PLANES, MAX_SLOTS, MAX_SPHERES, MAX_WORLD_BYTES, PROTOCOL_VERSION,
};

/// Output queue per link: room for a frame being sent plus two waiting.
const TX_QUEUE: usize = 3 * MAX_FRAME;
/// Bytes taken from a UART per read call.
const RX_CHUNK: usize = 32;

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

/// A link as the node needs it. Every embedded-io UART is one.
pub trait Link: Read + ReadReady + Write + WriteReady {}
impl<T: Read + ReadReady + Write + WriteReady> Link for T {}

/// A spare link that is not wired: reads nothing, swallows writes.
pub struct NoLink;

impl ErrorType for NoLink {
    type Error = core::convert::Infallible;
}
impl ReadReady for NoLink {
    fn read_ready(&mut self) -> Result<bool, Self::Error> {
        Ok(false)
    }
}
impl Read for NoLink {
    fn read(&mut self, _: &mut [u8]) -> Result<usize, Self::Error> {
        Ok(0)
    }
}
impl WriteReady for NoLink {
    fn write_ready(&mut self) -> Result<bool, Self::Error> {
        Ok(true)
    }
}
impl Write for NoLink {
    fn write(&mut self, buf: &[u8]) -> Result<usize, Self::Error> {
        Ok(buf.len())
    }
    fn flush(&mut self) -> Result<(), Self::Error> {
        Ok(())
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
}

/// What the node has left to do after a poll; a board may sleep when idle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activity {
    Idle,
    Busy,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Downstream {
    Unknown,
    Probing { deadline: u64 },
    Present,
    Absent,
}

/// The node's links: to the previous and next node, and the spares to the
/// node before the previous and after the next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Side {
    Up = 0,
    Down = 1,
    UpSpare = 2,
    DownSpare = 3,
}

struct Port {
    decoder: Decoder,
    chunk: [u8; RX_CHUNK],
    chunk_len: usize,
    chunk_pos: usize,
    tx: Deque<u8, TX_QUEUE>,
    counters: LinkCounters,
    /// When a frame last arrived, once one has.
    heard: Option<u64>,
    /// When a frame was last queued.
    sent: u64,
    /// Silent past the timeout; nothing more is sent here this job.
    lost: bool,
}

impl Port {
    const fn new() -> Self {
        Port {
            decoder: Decoder::new(),
            chunk: [0; RX_CHUNK],
            chunk_len: 0,
            chunk_pos: 0,
            tx: Deque::new(),
            counters: LinkCounters {
                bytes_rx: 0,
                bytes_tx: 0,
                frames_dropped: 0,
            },
            heard: None,
            sent: 0,
            lost: false,
        }
    }

    fn has_room(&self) -> bool {
        TX_QUEUE - self.tx.len() >= MAX_FRAME
    }

    fn alive(&self) -> bool {
        self.heard.is_some() && !self.lost
    }

    /// Queues `msg` as one frame. Callers check [`Port::has_room`] first, so
    /// a `false` here only means a message that could never be encoded.
    fn send(&mut self, msg: &Message, now: u64) -> bool {
        if self.lost {
            return false;
        }
        let mut frame = [0u8; MAX_FRAME];
        let Ok(n) = encode(msg, &mut frame) else { return false };
        if TX_QUEUE - self.tx.len() < n {
            return false;
        }
        for &b in &frame[..n] {
            let _ = self.tx.push_back(b);
        }
        self.sent = now;
        true
    }

    /// Marks the neighbour lost and forgets what was queued for it.
    fn lose(&mut self) {
        self.lost = true;
        self.tx.clear();
    }

    /// Next received frame, if one completes from bytes the link has ready.
    fn receive<L: Link>(&mut self, link: &mut L, now: u64) -> Option<Message> {
        loop {
            if self.chunk_pos == self.chunk_len {
                if !link.read_ready().unwrap_or(false) {
                    return None;
                }
                match link.read(&mut self.chunk) {
                    Ok(n) if n > 0 => {
                        self.chunk_len = n;
                        self.chunk_pos = 0;
                        self.counters.bytes_rx = self.counters.bytes_rx.wrapping_add(n as u32);
                    }
                    // A UART error (overrun, framing) has lost bytes mid-frame.
                    Err(_) => {
                        self.decoder.reset();
                        self.counters.frames_dropped = self.counters.frames_dropped.wrapping_add(1);
                        return None;
                    }
                    Ok(_) => return None,
                }
            }
            let byte = self.chunk[self.chunk_pos];
            self.chunk_pos += 1;
            match self.decoder.push(byte) {
                Some(Event::Message(m)) => {
                    self.heard = Some(now);
                    return Some(m);
                }
                Some(Event::Dropped { .. }) => {
                    self.counters.frames_dropped = self.counters.frames_dropped.wrapping_add(1);
                }
                None => {}
            }
        }
    }

    fn transmit<L: Link>(&mut self, link: &mut L) {
        while !self.tx.is_empty() && link.write_ready().unwrap_or(false) {
            let (front, _) = self.tx.as_slices();
            match link.write(front) {
                Ok(n) if n > 0 => {
                    for _ in 0..n {
                        self.tx.pop_front();
                    }
                    self.counters.bytes_tx = self.counters.bytes_tx.wrapping_add(n as u32);
                }
                _ => return,
            }
        }
    }
}

/// The world model as it arrives in segments.
struct SceneStore {
    job: u16,
    len: usize,
    checksum: u32,
    received: usize,
    failed: bool,
    bytes: [u8; MAX_WORLD_BYTES],
}

/// The patch render is working on.
struct Work {
    patch: Patch,
    /// Clock at the first pixel.
    start: u64,
    /// Ticks waited for this patch before its first pixel.
    idle: u64,
    /// Ticks spent computing its pixels.
    ticks: u64,
    pixels: Vec<u8, { protocol::MAX_PIXEL_BYTES }>,
}

impl Work {
    fn done(&self) -> bool {
        self.pixels.len() == self.patch.pixels() * 3
    }
}

/// The loaded world, ready to trace in the number format the host chose.
pub enum Scene {
    F32(Tracer<f32>),
    Fixed16(Tracer<Q16>),
}

impl Scene {
    pub fn new(world: &World) -> Result<Scene, crate::trace::WorldError> {
        Ok(match world.number {
            NumberFormat::F32 => Scene::F32(Tracer::new(world)?),
            NumberFormat::Fixed16 => Scene::Fixed16(Tracer::new(world)?),
        })
    }

    pub fn pixel(&self, px: u16, py: u16) -> [u8; 3] {
        match self {
            Scene::F32(t) => t.pixel(px, py),
            Scene::Fixed16(t) => t.pixel(px, py),
        }
    }

    pub fn first_hit(&self, px: u16, py: u16) -> u8 {
        match self {
            Scene::F32(t) => t.first_hit(px, py),
            Scene::Fixed16(t) => t.first_hit(px, py),
        }
    }

    fn size(&self) -> (u16, u16) {
        match self {
            Scene::F32(t) => (t.width(), t.height()),
            Scene::Fixed16(t) => (t.width(), t.height()),
        }
    }
}

/// The number formats every node renders.
pub const FORMATS: u8 = NumberFormat::F32.bit() | NumberFormat::Fixed16.bit();

/// Heartbeat period and neighbour timeout before the host sets them.
const DEFAULT_HEARTBEAT_MS: u16 = 25;
const DEFAULT_TIMEOUT_MS: u16 = 250;

pub struct Node {
    config: Config,
    id: NodeId,
    host_protocol: u16,
    ports: [Port; 4],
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
            store: SceneStore {
                job: 0,
                len: 0,
                checksum: 0,
                received: 0,
                failed: true,
                bytes: [0; MAX_WORLD_BYTES],
            },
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
        if self.ports.iter().any(|p| p.lost) {
            Status::Fault
        } else if self.rendering.is_some() {
            Status::Rendering
        } else {
            Status::Idle
        }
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
    /// then at most one pixel of rendering. `up_spare` and `down_spare` are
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
        self.check_links(clock.now());
        self.transmit_all(up, down, up_spare, down_spare);
        // render, at low priority: one pixel.
        self.render_pixel(clock);
        let queued = self.ports.iter().any(|p| !p.tx.is_empty());
        if self.rendering.is_some() || queued {
            Activity::Busy
        } else {
            Activity::Idle
        }
    }

    fn transmit_all<U: Link, D: Link, U2: Link, D2: Link>(
        &mut self,
        up: &mut U,
        down: &mut D,
        up2: &mut U2,
        down2: &mut D2,
    ) {
        self.ports[Side::Up as usize].transmit(up);
        self.ports[Side::Down as usize].transmit(down);
        self.ports[Side::UpSpare as usize].transmit(up2);
        self.ports[Side::DownSpare as usize].transmit(down2);
    }

    fn port(&mut self, side: Side) -> &mut Port {
        &mut self.ports[side as usize]
    }

    fn up(&mut self) -> &mut Port {
        let s = self.active_up;
        self.port(s)
    }

    fn down(&mut self) -> &mut Port {
        let s = self.active_down;
        self.port(s)
    }

    /// Room for whatever one incoming frame can make the node send.
    fn room_for(&self, from: Side) -> bool {
        let up = self.ports[self.active_up as usize].has_room();
        match from {
            Side::Up | Side::UpSpare => up && self.ports[self.active_down as usize].has_room(),
            Side::Down | Side::DownSpare => up,
        }
    }

    fn receive_from<L: Link>(&mut self, side: Side, link: &mut L, now: u64) {
        while self.room_for(side) {
            let Some(msg) = self.ports[side as usize].receive(link, now) else {
                break;
            };
            match side {
                Side::Up | Side::UpSpare => self.on_upstream(side, msg, now),
                Side::Down | Side::DownSpare => self.on_downstream(side, msg, now),
            }
        }
    }

    fn info(&self) -> NodeInfo {
        let mut board = String::new();
        for c in self.config.board.chars() {
            if board.push(c).is_err() {
                break;
            }
        }
        NodeInfo {
            protocol: PROTOCOL_VERSION,
            id: self.id,
            firmware: crate::FIRMWARE_VERSION,
            board,
            capacity: Self::capacity(),
            formats: FORMATS,
            slots: self.slots,
            hard_float: self.config.hard_float,
            tick_hz: self.config.tick_hz,
        }
    }

    fn error(&mut self, code: ErrorCode, now: u64) {
        warn!("node error");
        let node = self.id;
        self.up().send(&Message::Error { node, code }, now);
    }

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
            } => {
                self.id = next_id;
                self.slots = slots.clamp(1, MAX_SLOTS as u8);
                self.host_protocol = protocol;
                let hz = self.config.tick_hz as u64;
                self.heartbeat = hz * heartbeat_ms.max(1) as u64 / 1000;
                self.timeout = hz * timeout_ms.max(1) as u64 / 1000;
                for p in &mut self.ports {
                    p.lost = false;
                }
                (self.active_up, self.active_down) = (Side::Up, Side::Down);
                info!("enumerated as node {}", next_id);
                let me = Message::NodeInfo(self.info());
                self.up().send(&me, now);
                let next = Message::Enumerate {
                    next_id: next_id.wrapping_add(1),
                    protocol,
                    heartbeat_ms,
                    timeout_ms,
                    slots,
                };
                self.down().send(&next, now);
                self.downstream = Downstream::Probing {
                    deadline: now.saturating_add(self.config.neighbour_timeout),
                };
            }
            Message::SceneBegin {
                job,
                len,
                checksum,
                encoding,
            } => {
                self.down().send(&msg, now);
                if self.host_protocol != PROTOCOL_VERSION {
                    return self.error(ErrorCode::ProtocolMismatch, now);
                }
                let fits = (len as usize) <= MAX_WORLD_BYTES;
                let s = &mut self.store;
                (s.job, s.len, s.checksum, s.received, s.failed) = (job, len as usize, checksum, 0, !fits);
                self.scene = None;
                self.encoding = encoding;
                self.rendering = None;
                self.waiting.clear();
                (self.patches, self.busy_ticks, self.render_since, self.last_result) = (0, 0, None, None);
                if !fits {
                    self.error(ErrorCode::SceneInvalid, now);
                }
            }
            Message::SceneSegment { job, offset, ref data } => {
                self.down().send(&msg, now);
                self.store_segment(job, offset as usize, data, now);
            }
            Message::Render(patch) => {
                self.render_since.get_or_insert(now);
                self.throughput(patch, now)
            }
            Message::Report => {
                let stats = NodeStats {
                    node: self.id,
                    up: self.ports[self.active_up as usize].counters,
                    down: self.ports[self.active_down as usize].counters,
                    patches: self.patches,
                    busy_ticks: self.busy_ticks,
                    elapsed_ticks: self.render_since.map_or(0, |t| now.wrapping_sub(t)),
                };
                self.up().send(&Message::NodeStats(stats), now);
                self.down().send(&Message::Report, now);
            }
            Message::Audit { seq } => {
                let mut patches = Vec::new();
                for p in self
                    .rendering
                    .as_ref()
                    .map(|w| w.patch.patch)
                    .into_iter()
                    .chain(self.waiting.iter().map(|p| p.patch))
                {
                    let _ = patches.push(p);
                }
                let node = self.id;
                self.up().send(&Message::Holding { node, seq, patches }, now);
                self.down().send(&msg, now);
            }
            // Upstream-bound kinds arriving from upstream are nonsense; drop them.
            _ => {}
        }
    }

    fn store_segment(&mut self, job: u16, offset: usize, data: &[u8], now: u64) {
        let s = &mut self.store;
        if s.failed || job != s.job {
            return;
        }
        // Links are FIFO, so a gap means a segment was lost: wait for a resend.
        let end = offset + data.len();
        if offset != s.received || end > s.len {
            s.failed = true;
            return self.error(ErrorCode::SceneInvalid, now);
        }
        s.bytes[offset..end].copy_from_slice(data);
        s.received = end;
        if s.received < s.len {
            return;
        }
        let got = checksum(&s.bytes[..s.len]);
        if got != s.checksum {
            s.failed = true;
            return self.error(ErrorCode::SceneChecksum, now);
        }
        let world = match World::from_bytes(&s.bytes[..s.len]) {
            Ok(w) => w,
            Err(_) => return self.error(ErrorCode::SceneInvalid, now),
        };
        match Scene::new(&world) {
            Ok(t) => {
                self.scene = Some((job, t));
                let node = self.id;
                self.up().send(
                    &Message::SceneAck {
                        node,
                        job,
                        checksum: got,
                    },
                    now,
                );
            }
            Err(_) => self.error(ErrorCode::SceneInvalid, now),
        }
    }

    /// The paper's throughput: keep one patch rendering and `slots - 1`
    /// waiting, pass the rest on. A patch addressed to another node always
    /// passes on.
    fn throughput(&mut self, patch: Patch, now: u64) {
        let held = self.rendering.is_some() as usize + self.waiting.len();
        let mine = patch.to == protocol::ANY_NODE || patch.to == self.id;
        // The last node keeps what nobody before it had room for, as the
        // paper's last transputer does (its channel blocks until render is
        // free), rather than bouncing it.
        let room = if self.downstream == Downstream::Absent {
            MAX_SLOTS
        } else {
            self.slots as usize
        };
        if mine && held < room {
            if self.host_protocol != PROTOCOL_VERSION {
                return self.error(ErrorCode::ProtocolMismatch, now);
            }
            let Some((_, scene)) = self.scene.as_ref().filter(|(job, _)| *job == patch.job) else {
                return self.pass_on_without_scene(patch, now);
            };
            let (width, height) = scene.size();
            let fits = patch.w > 0
                && patch.h > 0
                && patch.w <= MAX_PATCH_EDGE
                && patch.h <= MAX_PATCH_EDGE
                && patch.x as u32 + patch.w as u32 <= width as u32
                && patch.y as u32 + patch.h as u32 <= height as u32;
            if !fits {
                return self.error(ErrorCode::BadPatch, now);
            }
            if self.rendering.is_none() {
                self.rendering = Some(Work {
                    patch,
                    start: 0,
                    idle: 0,
                    ticks: 0,
                    pixels: Vec::new(),
                });
            } else {
                let _ = self.waiting.push_back(patch);
            }
        } else if self.downstream == Downstream::Absent {
            self.error(ErrorCode::NoRoom { patch: patch.patch }, now);
        } else {
            self.down().send(&Message::Render(patch), now);
        }
    }

    /// A node without the job's scene (say, rebooted mid-render) routes on:
    /// it says so once, so the host stops counting its slots, and passes
    /// the request to the nodes beyond, which still hold the scene.
    fn pass_on_without_scene(&mut self, patch: Patch, now: u64) {
        if self.reported_no_scene != Some(patch.job) {
            self.reported_no_scene = Some(patch.job);
            self.error(ErrorCode::NoScene, now);
        }
        if self.downstream == Downstream::Absent {
            self.error(ErrorCode::NoRoom { patch: patch.patch }, now);
        } else {
            self.down().send(&Message::Render(patch), now);
        }
    }

    /// The paper's feedback for results from further down: pass them up.
    fn on_downstream(&mut self, side: Side, mut msg: Message, now: u64) {
        if side == Side::Down && self.downstream != Downstream::Absent {
            self.downstream = Downstream::Present;
        }
        // A neighbour that has forgotten its id is still the one below.
        if let Message::Error { node, .. } = &mut msg {
            if *node == protocol::UNCOUNTED {
                *node = self.id.wrapping_add(if side == Side::Down { 1 } else { 2 });
            }
        }
        match msg {
            Message::NodeInfo(_)
            | Message::EnumerateEnd { .. }
            | Message::SceneAck { .. }
            | Message::Pixels(_)
            | Message::Error { .. }
            | Message::NodeStats(_)
            | Message::NodeLost { .. }
            | Message::Holding { .. } => {
                self.up().send(&msg, now);
            }
            _ => {}
        }
    }

    /// The paper's feedback for the local result, then the next patch.
    fn feedback_local<C: Clock>(&mut self, clock: &C) {
        let Some(work) = &self.rendering else { return };
        if !work.done() || !self.ports[self.active_up as usize].has_room() || !clock.render_ready() {
            return;
        }
        let Some(work) = self.rendering.take() else { return };
        let now = clock.now();
        let elapsed = now.wrapping_sub(work.start);
        let data = protocol::pixels::encode(work.pixels, self.encoding);
        let msg = Message::Pixels(Pixels {
            job: work.patch.job,
            patch: work.patch.patch,
            node: self.id,
            encoding: self.encoding,
            idle: work.idle.min(u32::MAX as u64) as u32,
            elapsed: elapsed.min(u32::MAX as u64) as u32,
            ticks: work.ticks.min(u32::MAX as u64) as u32,
            data,
        });
        self.up().send(&msg, now);
        self.last_result = Some(now);
        self.patches = self.patches.wrapping_add(1);
        self.busy_ticks = self.busy_ticks.wrapping_add(work.ticks);
        if let Some(next) = self.waiting.pop_front() {
            self.rendering = Some(Work {
                patch: next,
                start: 0,
                idle: 0,
                ticks: 0,
                pixels: Vec::new(),
            });
        }
    }

    /// Enumeration's end of chain, heartbeats, and neighbours gone silent.
    fn check_links(&mut self, now: u64) {
        if let Downstream::Probing { deadline } = self.downstream {
            if now >= deadline {
                // Nobody answered below: this node is the end of the chain
                // and turns the count around, as the paper's last transputer.
                self.downstream = Downstream::Absent;
                let nodes = self.id.wrapping_add(1);
                info!("last node; chain of {}", nodes);
                self.up().send(&Message::EnumerateEnd { nodes }, now);
            }
        }
        let silent = |p: &Port, timeout: u64| p.heard.is_some_and(|t| now.saturating_sub(t) > timeout) && !p.lost;
        // The upstream neighbour: switch to the spare if that one lives.
        if silent(&self.ports[self.active_up as usize], self.timeout) {
            let s = self.active_up;
            self.port(s).lose();
            let other = if s == Side::Up { Side::UpSpare } else { Side::Up };
            if self.ports[other as usize].alive() {
                self.active_up = other;
            }
        }
        // The downstream neighbour: report it, bypass it if the spare lives.
        if self.downstream == Downstream::Present && silent(&self.ports[self.active_down as usize], self.timeout) {
            let s = self.active_down;
            self.port(s).lose();
            let lost = self.id.wrapping_add(if s == Side::Down { 1 } else { 2 });
            let bypassed = s == Side::Down && self.ports[Side::DownSpare as usize].alive();
            if bypassed {
                self.active_down = Side::DownSpare;
            } else {
                self.downstream = Downstream::Absent;
            }
            warn!("lost downstream node {}", lost);
            let reporter = self.id;
            self.up().send(
                &Message::NodeLost {
                    reporter,
                    node: lost,
                    bypassed,
                },
                now,
            );
        }
        // Keep quiet links alive.
        for p in &mut self.ports {
            if p.tx.is_empty() && now.saturating_sub(p.sent) >= self.heartbeat {
                p.send(&Message::Heartbeat, now);
            }
        }
    }

    fn render_pixel<C: Clock>(&mut self, clock: &C) {
        let (Some(work), Some((_, scene))) = (&mut self.rendering, &self.scene) else {
            return;
        };
        if work.done() || !clock.render_ready() {
            return;
        }
        let i = work.pixels.len() / 3;
        let p = work.patch;
        let (px, py) = (p.x + (i % p.w as usize) as u16, p.y + (i / p.w as usize) as u16);
        if i == 0 {
            work.start = clock.now();
            let since = self.last_result.or(self.render_since).unwrap_or(work.start);
            work.idle = work.start.saturating_sub(since);
        }
        // Only the pixel is counted, so the cost does not depend on traffic.
        let (rgb, ticks) = clock.measure((px, py), || scene.pixel(px, py));
        work.ticks = work.ticks.wrapping_add(ticks);
        let _ = work.pixels.extend_from_slice(&rgb);
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use core::cell::Cell;
    use protocol::{Camera, Material, Sphere, MAX_FRAME};
    use std::collections::VecDeque;
    use std::vec::Vec as StdVec;

    /// An in-memory UART: bytes pushed into `rx` are read by the node,
    /// bytes the node writes land in `tx`.
    #[derive(Default)]
    struct Pipe {
        rx: VecDeque<u8>,
        tx: StdVec<u8>,
    }
    impl embedded_io::ErrorType for Pipe {
        type Error = core::convert::Infallible;
    }
    impl ReadReady for Pipe {
        fn read_ready(&mut self) -> Result<bool, Self::Error> {
            Ok(!self.rx.is_empty())
        }
    }
    impl Read for Pipe {
        fn read(&mut self, buf: &mut [u8]) -> Result<usize, Self::Error> {
            let n = buf.len().min(self.rx.len());
            for b in buf.iter_mut().take(n) {
                *b = self.rx.pop_front().unwrap();
            }
            Ok(n)
        }
    }
    impl WriteReady for Pipe {
        fn write_ready(&mut self) -> Result<bool, Self::Error> {
            Ok(true)
        }
    }
    impl Write for Pipe {
        fn write(&mut self, buf: &[u8]) -> Result<usize, Self::Error> {
            self.tx.extend_from_slice(buf);
            Ok(buf.len())
        }
        fn flush(&mut self) -> Result<(), Self::Error> {
            Ok(())
        }
    }
    impl Pipe {
        fn push(&mut self, m: &Message) {
            let mut f = [0u8; MAX_FRAME];
            let n = encode(m, &mut f).unwrap();
            self.rx.extend(&f[..n]);
        }
        fn take(&mut self) -> StdVec<Message> {
            let mut d = Decoder::new();
            let mut out = StdVec::new();
            for b in self.tx.drain(..) {
                if let Some(Event::Message(m)) = d.push(b) {
                    out.push(m);
                }
            }
            out
        }
    }

    struct TestClock(Cell<u64>);
    impl Clock for TestClock {
        fn now(&self) -> u64 {
            self.0.get()
        }
    }

    fn world() -> World {
        let mut w = World {
            number: NumberFormat::F32,
            width: 32,
            height: 32,
            camera: Camera {
                eye: [0.0, 0.0, -5.0],
                forward: [0.0, 0.0, 1.0],
                right: [0.5, 0.0, 0.0],
                up: [0.0, 0.5, 0.0],
            },
            samples: 1,
            adaptive: 0.0,
            max_depth: 6,
            epsilon: 1e-4,
            epsilon_rel: 0.0,
            background: [0.0, 0.0, 0.5],
            ambient: [0.1; 3],
            materials: Vec::new(),
            spheres: Vec::new(),
            planes: Vec::new(),
            lights: Vec::new(),
        };
        w.materials
            .push(Material {
                color: [1.0, 0.0, 0.0],
                diffuse: 0.8,
                specular: 0.0,
                shininess: 1,
                reflect: 0.0,
                transmit: 0.0,
                ior: 1.0,
                checker: None,
            })
            .unwrap();
        w.spheres
            .push(Sphere {
                center: [0.0; 3],
                radius: 1.0,
                material: 0,
            })
            .unwrap();
        w
    }

    struct Rig {
        node: Node,
        up: Pipe,
        down: Pipe,
        clock: TestClock,
    }

    impl Rig {
        fn new() -> Rig {
            let config = Config {
                board: "test",
                tick_hz: 1_000_000,
                hard_float: true,
                neighbour_timeout: 1000,
            };
            Rig {
                node: Node::new(config),
                up: Pipe::default(),
                down: Pipe::default(),
                clock: TestClock(Cell::new(0)),
            }
        }
        /// Counted as node 0 with `slots` slots; the count goes on below.
        fn with_slots(slots: u8) -> Rig {
            let mut r = Rig::new();
            r.up.push(&Message::Enumerate {
                next_id: 0,
                protocol: PROTOCOL_VERSION,
                heartbeat_ms: 25,
                timeout_ms: 250,
                slots,
            });
            r.poll();
            r.up.take();
            r.down.take();
            r
        }
        fn poll(&mut self) {
            for _ in 0..4 {
                self.node.poll(&mut self.up, &mut self.down, &self.clock);
            }
        }
        fn load(&mut self, job: u16) {
            let mut buf = [0u8; MAX_WORLD_BYTES];
            let bytes = world().to_bytes(&mut buf).unwrap().to_vec();
            self.up.push(&Message::SceneBegin {
                job,
                len: bytes.len() as u32,
                checksum: checksum(&bytes),
                encoding: PixelEncoding::Rgb888,
            });
            for (i, c) in bytes.chunks(protocol::SEGMENT_BYTES).enumerate() {
                self.up.push(&Message::SceneSegment {
                    job,
                    offset: (i * protocol::SEGMENT_BYTES) as u32,
                    data: Vec::from_slice(c).unwrap(),
                });
            }
            self.poll();
        }
    }

    fn render(job: u16, patch: u32) -> Message {
        Message::Render(Patch {
            job,
            patch,
            to: protocol::ANY_NODE,
            x: 0,
            y: 0,
            w: 4,
            h: 4,
        })
    }

    #[test]
    fn last_node_turns_the_count_around() {
        let mut r = Rig::new();
        r.up.push(&Message::Enumerate {
            next_id: 3,
            protocol: PROTOCOL_VERSION,
            heartbeat_ms: 25,
            timeout_ms: 250,
            slots: 2,
        });
        r.poll();
        assert_eq!(
            r.down.take(),
            [Message::Enumerate {
                next_id: 4,
                protocol: PROTOCOL_VERSION,
                heartbeat_ms: 25,
                timeout_ms: 250,
                slots: 2
            }]
        );
        let up = r.up.take();
        assert!(
            matches!(&up[..], [Message::NodeInfo(i)] if i.id == 3 && i.slots == 2 && i.protocol == PROTOCOL_VERSION)
        );
        // Silence from below until the timeout: this node is the last.
        r.clock.0.set(999);
        r.poll();
        assert!(r.up.take().is_empty());
        r.clock.0.set(1000);
        r.poll();
        assert_eq!(r.up.take(), [Message::EnumerateEnd { nodes: 4 }]);
    }

    #[test]
    fn a_node_that_hears_from_below_is_not_last() {
        let mut r = Rig::new();
        r.up.push(&Message::Enumerate {
            next_id: 0,
            protocol: PROTOCOL_VERSION,
            heartbeat_ms: 25,
            timeout_ms: 250,
            slots: 2,
        });
        r.poll();
        r.up.take();
        r.down.push(&Message::EnumerateEnd { nodes: 2 });
        r.clock.0.set(5000);
        r.poll();
        assert_eq!(
            r.up.take(),
            [Message::EnumerateEnd { nodes: 2 }],
            "passed up, and no second end of its own"
        );
    }

    #[test]
    fn scene_is_stored_forwarded_and_acknowledged() {
        let mut r = Rig::new();
        r.load(9);
        let up = r.up.take();
        assert!(matches!(&up[..], [Message::SceneAck { job: 9, .. }]), "{up:?}");
        let down = r.down.take();
        assert!(matches!(down[0], Message::SceneBegin { job: 9, .. }) && down.len() >= 2);
    }

    #[test]
    fn throughput_keeps_its_slots_and_forwards_the_rest() {
        for kept in [1, 2, 5] {
            let mut r = Rig::with_slots(kept as u8);
            r.load(1);
            r.up.take();
            r.down.take();
            for p in 0..6 {
                r.up.push(&render(1, p));
            }
            r.node.poll(&mut r.up, &mut r.down, &r.clock);
            let forwarded: StdVec<u32> = r
                .down
                .take()
                .iter()
                .filter_map(|m| {
                    if let Message::Render(p) = m {
                        Some(p.patch)
                    } else {
                        None
                    }
                })
                .collect();
            assert_eq!(forwarded, (kept..6).collect::<StdVec<_>>(), "slots={kept}");
            // The kept patches come back, in order, from this node.
            for _ in 0..600 {
                r.node.poll(&mut r.up, &mut r.down, &r.clock);
            }
            let done: StdVec<u32> =
                r.up.take()
                    .iter()
                    .filter_map(|m| {
                        if let Message::Pixels(p) = m {
                            Some(p.patch)
                        } else {
                            None
                        }
                    })
                    .collect();
            assert_eq!(done, (0..kept).collect::<StdVec<_>>());
        }
    }

    #[test]
    fn a_patch_for_another_node_passes_on_even_with_room() {
        let mut r = Rig::with_slots(2);
        r.load(1);
        r.up.take();
        r.down.take();
        let to = |patch, to| {
            Message::Render(Patch {
                job: 1,
                patch,
                to,
                x: 0,
                y: 0,
                w: 4,
                h: 4,
            })
        };
        r.up.push(&to(0, 1));
        r.up.push(&to(1, 0));
        r.node.poll(&mut r.up, &mut r.down, &r.clock);
        let forwarded: StdVec<u32> = r
            .down
            .take()
            .iter()
            .filter_map(|m| {
                if let Message::Render(p) = m {
                    Some(p.patch)
                } else {
                    None
                }
            })
            .collect();
        assert_eq!(forwarded, [0], "node 0 keeps only its own");
    }

    #[test]
    fn routing_does_not_wait_for_a_patch_in_progress() {
        let mut r = Rig::new();
        r.load(1);
        r.up.take();
        r.down.take();
        r.up.push(&render(1, 0));
        r.up.push(&render(1, 1));
        r.node.poll(&mut r.up, &mut r.down, &r.clock);
        // Rendering has begun; a third request and a result from below pass at once.
        r.up.push(&render(1, 2));
        let mut px = Vec::new();
        px.extend_from_slice(&[1, 2, 3]).unwrap();
        let from_below = Message::Pixels(Pixels {
            job: 1,
            patch: 7,
            node: 1,
            encoding: PixelEncoding::Rgb888,
            idle: 0,
            elapsed: 0,
            ticks: 0,
            data: px,
        });
        r.down.push(&from_below);
        r.node.poll(&mut r.up, &mut r.down, &r.clock);
        assert_eq!(r.down.take(), [render(1, 2)]);
        assert_eq!(r.up.take(), [from_below]);
    }

    #[test]
    fn last_node_keeps_the_surplus_and_refuses_only_past_its_limit() {
        let mut r = Rig::new();
        r.up.push(&Message::Enumerate {
            next_id: 0,
            protocol: PROTOCOL_VERSION,
            heartbeat_ms: 25,
            timeout_ms: 250,
            slots: 1,
        });
        r.poll();
        r.clock.0.set(2000);
        r.poll();
        r.load(1);
        r.up.take();
        for p in 0..=MAX_SLOTS as u32 {
            r.up.push(&render(1, p));
        }
        r.node.poll(&mut r.up, &mut r.down, &r.clock);
        let errors: StdVec<Message> =
            r.up.take()
                .into_iter()
                .filter(|m| matches!(m, Message::Error { .. }))
                .collect();
        assert_eq!(
            errors,
            [Message::Error {
                node: 0,
                code: ErrorCode::NoRoom {
                    patch: MAX_SLOTS as u32
                }
            }]
        );
    }

    #[test]
    fn bad_requests_get_errors_not_panics() {
        let mut r = Rig::new();
        r.up.push(&render(1, 0));
        r.up.push(&render(1, 1));
        r.poll();
        // Said once, and the requests go on to nodes that may hold the scene.
        assert_eq!(
            r.up.take(),
            [Message::Error {
                node: protocol::UNCOUNTED,
                code: ErrorCode::NoScene
            }]
        );
        assert_eq!(r.down.take(), [render(1, 0), render(1, 1)]);
        r.load(1);
        r.up.take();
        for bad in [
            Patch {
                job: 1,
                patch: 0,
                to: protocol::ANY_NODE,
                x: 30,
                y: 0,
                w: 4,
                h: 4,
            },
            Patch {
                job: 1,
                patch: 0,
                to: protocol::ANY_NODE,
                x: 0,
                y: 0,
                w: 0,
                h: 4,
            },
            Patch {
                job: 1,
                patch: 0,
                to: protocol::ANY_NODE,
                x: 0,
                y: 0,
                w: 17,
                h: 1,
            },
        ] {
            r.up.push(&Message::Render(bad));
            r.poll();
            assert_eq!(
                r.up.take(),
                [Message::Error {
                    node: protocol::UNCOUNTED,
                    code: ErrorCode::BadPatch
                }],
                "{bad:?}"
            );
        }
    }

    #[test]
    fn wrong_checksum_is_reported() {
        let mut r = Rig::new();
        let mut buf = [0u8; MAX_WORLD_BYTES];
        let bytes = world().to_bytes(&mut buf).unwrap().to_vec();
        r.up.push(&Message::SceneBegin {
            job: 1,
            len: bytes.len() as u32,
            checksum: checksum(&bytes) ^ 1,
            encoding: PixelEncoding::Rgb888,
        });
        for (i, c) in bytes.chunks(protocol::SEGMENT_BYTES).enumerate() {
            r.up.push(&Message::SceneSegment {
                job: 1,
                offset: (i * protocol::SEGMENT_BYTES) as u32,
                data: Vec::from_slice(c).unwrap(),
            });
        }
        r.poll();
        assert_eq!(
            r.up.take(),
            [Message::Error {
                node: protocol::UNCOUNTED,
                code: ErrorCode::SceneChecksum
            }]
        );
    }

    /// Random messages that decode: random bytes postcard happens to accept,
    /// so every variant and field value gets tried, not only garbage.
    fn random_frames(seeds: &[StdVec<u8>]) -> StdVec<u8> {
        let mut out = StdVec::new();
        for bytes in seeds {
            if let Ok(m) = postcard::from_bytes::<Message>(bytes) {
                let mut f = [0u8; MAX_FRAME];
                if let Ok(n) = encode(&m, &mut f) {
                    out.extend_from_slice(&f[..n]);
                }
            }
        }
        out
    }

    #[test]
    fn random_frames_cover_most_message_kinds() {
        let mut s = 12345u64;
        let seeds: StdVec<StdVec<u8>> = (0..2000)
            .map(|_| {
                (0..24)
                    .map(|_| {
                        s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                        ((s >> 33) % 16) as u8
                    })
                    .collect()
            })
            .collect();
        let mut d = Decoder::new();
        let mut kinds = std::collections::HashSet::new();
        for b in random_frames(&seeds) {
            if let Some(Event::Message(m)) = d.push(b) {
                kinds.insert(core::mem::discriminant(&m));
            }
        }
        assert!(kinds.len() >= 10, "only {} kinds of message generated", kinds.len());
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(64))]
        #[test]
        fn any_valid_message_sequence_never_wedges(
            up in proptest::collection::vec(proptest::collection::vec(0u8..16, 1..40), 0..200),
            down in proptest::collection::vec(proptest::collection::vec(0u8..20, 1..40), 0..200),
            ticks in proptest::collection::vec(0u64..400_000, 1..20),
        ) {
            let mut r = Rig::new();
            r.load(1);
            r.up.rx.extend(random_frames(&up));
            r.down.rx.extend(random_frames(&down));
            for t in ticks {
                r.clock.0.set(r.clock.0.get() + t);
                r.poll();
                r.up.take();
                r.down.take();
            }
            r.up.push(&Message::Enumerate { next_id: 7, protocol: PROTOCOL_VERSION, heartbeat_ms: 25, timeout_ms: 250, slots: 2 });
            r.poll();
            let answered = r.up.take().iter().any(|m| matches!(m, Message::NodeInfo(i) if i.id == 7));
            proptest::prop_assert!(answered);
        }

        #[test]
        fn garbage_on_either_link_never_wedges(up in proptest::collection::vec(proptest::num::u8::ANY, 0..4000),
                                                down in proptest::collection::vec(proptest::num::u8::ANY, 0..4000)) {
            let mut r = Rig::new();
            r.load(1);
            r.up.rx.extend(&up);
            r.down.rx.extend(&down);
            r.poll();
            r.up.take();
            // A delimiter ends whatever partial frame the garbage left.
            r.up.rx.push_back(0);
            r.up.push(&Message::Enumerate { next_id: 0, protocol: PROTOCOL_VERSION, heartbeat_ms: 25, timeout_ms: 250, slots: 2 });
            r.poll();
            let answered = r.up.take().iter().any(|m| matches!(m, Message::NodeInfo(_)));
            proptest::prop_assert!(answered);
        }
    }
}
