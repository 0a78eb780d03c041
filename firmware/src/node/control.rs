//! The host's requests other than patches: the count (enumeration), the
//! scene, and the Report and Audit every node answers before passing them on.

use super::{Clock, Downstream, Loaded, Node, Router, Scene, Side, FORMATS};
use heapless::{String, Vec};
use protocol::{
    checksum, ErrorCode, Message, NodeId, NodeInfo, NodeStats, PixelEncoding, World, MAX_SLOTS, MAX_WORLD_BYTES,
    PROTOCOL_VERSION,
};

/// The world model as it arrives in segments.
pub(super) struct SceneStore {
    job: u16,
    len: usize,
    checksum: u32,
    received: usize,
    failed: bool,
    /// Whole and checked, to be decoded between pixels (the tracer may be
    /// in use while the last segment arrives).
    ready: bool,
    bytes: [u8; MAX_WORLD_BYTES],
}

impl SceneStore {
    /// Holds no scene: segments are ignored until a scene begins.
    pub(super) const fn new() -> Self {
        SceneStore {
            job: 0,
            len: 0,
            checksum: 0,
            received: 0,
            failed: true,
            ready: false,
            bytes: [0; MAX_WORLD_BYTES],
        }
    }
}

impl Router {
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
            capacity: Node::capacity(),
            formats: FORMATS,
            slots: self.slots,
            hard_float: self.config.hard_float,
            tick_hz: self.config.tick_hz,
        }
    }

    /// Tells the host what went wrong here.
    pub(super) fn error(&mut self, code: ErrorCode, now: u64) {
        warn!("node error");
        let node = self.id;
        self.up().send(&Message::Error { node, code }, now);
    }

    /// The paper's count: take `next_id`, say who this node is, pass
    /// `next_id + 1` on and wait to hear whether anyone is below.
    pub(super) fn enumerate(
        &mut self,
        next_id: NodeId,
        protocol: u16,
        heartbeat_ms: u16,
        timeout_ms: u16,
        slots: u8,
        now: u64,
    ) {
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
        // A count again mid-job (a board rejoining) leaves a neighbour that
        // is known to be there alone: it answers, and the last node ends it.
        if self.downstream != Downstream::Present {
            self.downstream = Downstream::Probing {
                since: now,
                deadline: now.saturating_add(self.config.neighbour_timeout),
                bytes: self.ports[Side::Down as usize].counters.bytes_rx,
            };
        }
    }

    /// Enumeration's end of chain: nobody answered below, so this node is
    /// the last and turns the count around, as the paper's last transputer.
    pub(super) fn end_count_if_last(&mut self, now: u64) {
        let Downstream::Probing { since, deadline, bytes } = self.downstream else {
            return;
        };
        // Heard from below while probing, if only its link layer: there.
        let down = &self.ports[Side::Down as usize];
        if down.heard.is_some_and(|t| t >= since) {
            self.downstream = Downstream::Present;
            return;
        }
        if now < deadline {
            return;
        }
        // Bytes but no sound frame: a neighbour whose answer the line
        // damaged. It sends it again at its next heartbeat, so wait that
        // long more, while bytes keep coming, up to the link's timeout. (On
        // a line hitting one byte in fifty, the count ended at the first
        // board when its neighbour's answer was hit: that comes again a
        // heartbeat later, past the neighbour timeout.)
        let rx = down.counters.bytes_rx;
        if rx != bytes && now.saturating_sub(since) < self.timeout {
            let deadline = now
                .saturating_add(self.heartbeat)
                .saturating_add(self.config.neighbour_timeout);
            self.downstream = Downstream::Probing {
                since,
                deadline,
                bytes: rx,
            };
            return;
        }
        self.downstream = Downstream::Absent;
        let nodes = self.id.wrapping_add(1);
        info!("last node; chain of {}", nodes);
        self.up().send(&Message::EnumerateEnd { nodes }, now);
    }

    /// Whether this node holds job `job`'s scene, whole.
    fn holds_scene(&self, job: u16) -> bool {
        self.loaded.is_some_and(|l| l.job == job)
    }

    /// A new world model follows: forget the last job and its work. The
    /// job's own scene sent again (for a board that rejoins) is passed on
    /// by a node that holds it and acknowledged again, and changes nothing.
    pub(super) fn begin_scene(&mut self, job: u16, len: u32, checksum: u32, encoding: PixelEncoding, now: u64) {
        if self.host_protocol != PROTOCOL_VERSION {
            return self.error(ErrorCode::ProtocolMismatch, now);
        }
        if self.holds_scene(job) && self.store.checksum == checksum {
            // Said again, so that a board whose link came back is known to
            // hold it still.
            let node = self.id;
            self.up().send(&Message::SceneAck { node, job, checksum }, now);
            return;
        }
        let fits = (len as usize) <= MAX_WORLD_BYTES;
        let s = &mut self.store;
        (s.job, s.len, s.checksum, s.received, s.failed, s.ready) = (job, len as usize, checksum, 0, !fits, false);
        self.loaded = None;
        self.encoding = encoding;
        self.rendering = None;
        self.waiting.clear();
        (self.patches, self.busy_ticks, self.render_since, self.last_result) = (0, 0, None, None);
        if !fits {
            self.error(ErrorCode::SceneInvalid, now);
        }
    }

    /// Stores one segment; the last one checked, for [`Node::load_scene`].
    pub(super) fn store_segment(&mut self, job: u16, offset: usize, data: &[u8], now: u64) {
        if self.holds_scene(job) {
            return;
        }
        let s = &mut self.store;
        if s.failed || s.ready || job != s.job {
            return;
        }
        // Links are FIFO, so a gap means a segment was lost: wait for a resend.
        // Checked: an offset near the top of a 32-bit usize would wrap.
        let end = offset.saturating_add(data.len());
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
        s.ready = true;
    }
    /// This node's figures up, the request on down.
    pub(super) fn report(&mut self, now: u64) {
        let stats = NodeStats {
            node: self.id,
            up: self.ports[self.active_up as usize].counters,
            down: self.ports[self.active_down as usize].counters,
            patches: self.patches,
            busy_ticks: self.busy_ticks,
            elapsed_ticks: self.render_since.map_or(0, |t| now.wrapping_sub(t)),
        };
        self.up().send(&Message::NodeStats(stats), now);
        self.send_down(&Message::Report, now);
    }

    /// The patches held here (rendering and waiting) up, the audit on down,
    /// so the host can hand out again what a lost node took with it.
    pub(super) fn audit(&mut self, seq: u16, now: u64) {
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
        self.send_down(&Message::Audit { seq }, now);
    }
}

impl Node {
    /// Decodes and acknowledges a scene whose segments have all come and
    /// passed their checksum. Between pixels only: until then the tracer
    /// may still be tracing the last scene. Says whether it had one.
    pub(super) fn load_scene<C: Clock>(&mut self, clock: &C) -> bool {
        let r = &mut self.router;
        // A second core still tracing the old scene has it until it is done.
        if !r.store.ready || clock.pixel_core().is_some_and(|c| !c.idle()) {
            return false;
        }
        let now = clock.now();
        let s = &mut r.store;
        s.ready = false;
        let (job, checksum) = (s.job, s.checksum);
        let scene = World::from_bytes(&s.bytes[..s.len])
            .ok()
            .and_then(|w| Scene::new(&w).ok());
        let Some(scene) = scene else {
            r.store.failed = true;
            r.error(ErrorCode::SceneInvalid, now);
            return true;
        };
        let (width, height) = scene.size();
        r.loaded = Some(Loaded { job, width, height });
        self.scene = Some(scene);
        let node = r.id;
        r.up().send(&Message::SceneAck { node, job, checksum }, now);
        true
    }
}
