//! The paper's control/display transputer, on the PC: count the nodes, send
//! the world model, then `sendPatches` and `loadBalance` under the credit
//! scheme while the picture is assembled, regenerating whatever a failed
//! node or a damaged frame lost.

use crate::link::Incoming;
use crate::transport::Transport;
use anyhow::{anyhow, bail, Context, Result};
use firmware::trace::Tracer;
use protocol::{
    ErrorCode, Message, NodeInfo, NodeStats, Patch, PixelEncoding, Pixels, World, PROTOCOL_VERSION, SEGMENT_BYTES,
};
use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::time::Duration;

/// Link timing for a run: heartbeats on quiet links, and how long a silent
/// neighbour is given before it is taken as failed.
#[derive(Debug, Clone, Copy)]
pub struct LinkTiming {
    pub heartbeat: Duration,
    pub timeout: Duration,
}

/// Counts the chain: the paper's count, incremented by every node and
/// turned around by the last. Tries again if the count comes back garbled.
pub fn enumerate(conn: &mut dyn Transport, timing: LinkTiming, slots: u8, timeout: Duration) -> Result<Vec<NodeInfo>> {
    let mut last = anyhow!("no attempt");
    for _ in 0..4 {
        match enumerate_once(conn, timing, slots, timeout) {
            Ok(nodes) => return Ok(nodes),
            Err(e) if e.downcast_ref::<Refusal>().is_some() => return Err(e),
            Err(e) => last = e,
        }
    }
    Err(last)
}

/// An answer that asking again will not change.
#[derive(Debug)]
struct Refusal(String);
impl std::fmt::Display for Refusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}
impl std::error::Error for Refusal {}

/// The count as sent: node 0 first, asking every node for `slots` slots.
pub fn enumeration(timing: LinkTiming, slots: u8) -> Message {
    let ms = |d: Duration| d.as_millis().clamp(1, u16::MAX as u128) as u16;
    Message::Enumerate {
        next_id: 0,
        protocol: PROTOCOL_VERSION,
        heartbeat_ms: ms(timing.heartbeat),
        timeout_ms: ms(timing.timeout),
        slots,
    }
}

fn enumerate_once(conn: &mut dyn Transport, timing: LinkTiming, slots: u8, timeout: Duration) -> Result<Vec<NodeInfo>> {
    conn.drain();
    conn.send(&enumeration(timing, slots))?;
    let deadline = conn.now() + timeout;
    let mut nodes: Vec<NodeInfo> = Vec::new();
    let mut foreign = Vec::new();
    let total = loop {
        match conn.recv_until(deadline) {
            None => {
                if nodes.is_empty() && foreign.is_empty() {
                    bail!("no node answered enumeration within {timeout:?}: is the chain connected and powered?");
                }
                bail!(
                    "enumeration got {} node(s) but the last node never closed the count within {timeout:?}",
                    nodes.len() + foreign.len()
                );
            }
            Some(Incoming::Message(Message::NodeInfo(info))) if info.protocol != PROTOCOL_VERSION => {
                foreign.push((info.id, info.protocol))
            }
            Some(Incoming::Message(Message::NodeInfo(info))) => nodes.push(info),
            Some(Incoming::Message(Message::EnumerateEnd { nodes: n })) => break n as usize,
            Some(Incoming::ForeignNode { id, protocol }) => foreign.push((id, protocol)),
            Some(Incoming::Closed(why)) => return Err(Refusal(format!("during enumeration: {why}")).into()),
            Some(Incoming::Message(_)) => {}
        }
    };
    if let Some((id, protocol)) = foreign.first() {
        return Err(Refusal(format!("node {id} speaks protocol version {protocol}, this host speaks version {PROTOCOL_VERSION}: reflash it with this firmware")).into());
    }
    nodes.sort_by_key(|n| n.id);
    nodes.dedup_by_key(|n| n.id);
    let ids: Vec<u16> = nodes.iter().map(|n| n.id).collect();
    if ids != (0..total as u16).collect::<Vec<_>>() {
        bail!("the count says {total} node(s) but these answered: {ids:?}");
    }
    Ok(nodes)
}

/// Sends the world model as segments and waits until every node has
/// acknowledged it with the right checksum. A damaged segment makes a node
/// refuse the model, so it is sent again, a few times at most.
pub fn load_scene(
    conn: &mut dyn Transport,
    nodes: usize,
    job: u16,
    world: &[u8],
    encoding: PixelEncoding,
    timeout: Duration,
) -> Result<()> {
    let checksum = protocol::checksum(world);
    let mut last_err = anyhow!("no attempt");
    for _attempt in 0..8 {
        conn.drain();
        for m in scene_messages(job, world, encoding) {
            conn.send(&m)?;
        }
        let deadline = conn.now() + timeout;
        let mut acked = vec![false; nodes];
        last_err = loop {
            if acked.iter().all(|&a| a) {
                return Ok(());
            }
            match conn.recv_until(deadline) {
                None => {
                    let missing: Vec<usize> = (0..nodes).filter(|&i| !acked[i]).collect();
                    break anyhow!("nodes {missing:?} did not acknowledge the scene within {timeout:?}");
                }
                Some(Incoming::Message(Message::SceneAck {
                    node,
                    job: j,
                    checksum: c,
                })) if j == job => {
                    if c != checksum {
                        break anyhow!("node {node} acknowledged checksum {c:08x}, expected {checksum:08x}");
                    }
                    if let Some(a) = acked.get_mut(node as usize) {
                        *a = true;
                    }
                }
                Some(Incoming::Message(Message::Error { node, code })) => match code {
                    ErrorCode::SceneChecksum | ErrorCode::SceneInvalid => {
                        break anyhow!("node {node} rejected the scene: {code:?}")
                    }
                    other => bail!("node {node} refused the scene: {other:?}"),
                },
                Some(Incoming::Closed(why)) => bail!("while sending the scene: {why}"),
                Some(_) => {}
            }
        };
    }
    Err(last_err)
}

/// The world model as sent: its announcement, then its segments.
pub fn scene_messages(job: u16, world: &[u8], encoding: PixelEncoding) -> Vec<Message> {
    let begin = Message::SceneBegin {
        job,
        len: world.len() as u32,
        checksum: protocol::checksum(world),
        encoding,
    };
    let segments = world
        .chunks(SEGMENT_BYTES)
        .enumerate()
        .map(|(i, chunk)| Message::SceneSegment {
            job,
            offset: (i * SEGMENT_BYTES) as u32,
            data: heapless::Vec::from_slice(chunk).unwrap_or_default(),
        });
    std::iter::once(begin).chain(segments).collect()
}

/// Asks every reachable node for its counters; those that do not answer
/// within `timeout` are left out.
pub fn report(conn: &mut dyn Transport, reachable: &[u16], timeout: Duration) -> Result<Vec<NodeStats>> {
    conn.send(&Message::Report)?;
    let deadline = conn.now() + timeout;
    let mut stats: BTreeMap<u16, NodeStats> = BTreeMap::new();
    while stats.len() < reachable.len() {
        match conn.recv_until(deadline) {
            None => break,
            Some(Incoming::Message(Message::NodeStats(s))) if reachable.contains(&s.node) => {
                stats.insert(s.node, s);
            }
            Some(Incoming::Closed(_)) => break,
            Some(_) => {}
        }
    }
    Ok(stats.into_values().collect())
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Order {
    /// Pseudo-random, so a partial picture is already useful early.
    Random,
    Raster,
    /// The costliest patches first (by a sparse estimate on the host), so
    /// none is left to hold up the end: longest processing time first.
    Costliest,
}

/// Splits the image into square patches of edge `edge` (smaller at the
/// right and bottom borders) and orders them.
pub fn patches(width: u16, height: u16, edge: u8, order: Order, seed: u64) -> Vec<(u16, u16, u8, u8)> {
    let e = edge as u16;
    let mut out = Vec::new();
    for y in (0..height).step_by(e as usize) {
        for x in (0..width).step_by(e as usize) {
            out.push((x, y, e.min(width - x) as u8, e.min(height - y) as u8));
        }
    }
    if order == Order::Random {
        // Fisher–Yates with a fixed-seed xorshift: the same order every run.
        let mut s = seed | 1;
        for i in (1..out.len()).rev() {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            out.swap(i, (s % (i as u64 + 1)) as usize);
        }
    }
    out
}

/// What came back for one patch.
#[derive(Debug, Clone)]
pub struct PatchRecord {
    pub patch: u32,
    /// `None` when the host rendered it itself, having no node left.
    pub node: Option<u16>,
    pub pixels: u32,
    /// Node ticks it waited for this patch ([`Pixels::idle`]).
    pub idle: u32,
    pub elapsed: u32,
    pub ticks: u32,
    /// Pixel bytes as sent, and the whole frame that carried them.
    pub data_bytes: u32,
    pub frame_bytes: u32,
    /// When the host had it, since the render started.
    pub received: Duration,
}

/// What failures the render met and what they cost.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct FaultFigures {
    /// Nodes found failed (by a neighbour, or by the host for node 0).
    pub detected: u32,
    /// Patches handed out again because no live node held them.
    pub patches_reissued: u32,
    /// Results that came twice; the second is dropped by patch id.
    pub duplicates_dropped: u32,
    /// Frames dropped on every link for a bad CRC or framing.
    pub frames_dropped: u64,
    /// Worst time from a fault striking to its detection, where the fault
    /// time is known (injected faults).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub detect_ms: Option<f64>,
    /// Audits run: asking every node what it holds.
    pub audits: u32,
    /// Patches the host rendered itself because no node was left.
    pub rendered_by_host: u32,
    /// Nodes lost, in the order found.
    pub lost: Vec<u16>,
    #[serde(skip)]
    /// Who was found failed, and when, since the render started.
    pub detections: Vec<(u16, Duration)>,
}

pub struct RenderOutcome {
    pub rgb: Vec<u8>,
    /// When the render started, on the transport's clock.
    pub started: Duration,
    pub records: Vec<PatchRecord>,
    pub wall: Duration,
    /// Most patches out at once: never more than the credits.
    pub max_outstanding: usize,
    /// Requests bounced with `NoRoom` (none while the credits are right).
    pub refused: u32,
    pub faults: FaultFigures,
    /// Nodes still reachable at the end.
    pub reachable: Vec<u16>,
}

pub struct RenderJob<'a> {
    pub job: u16,
    pub world: &'a World,
    pub patch: u8,
    pub order: Order,
    pub seed: u64,
    /// Fight the tail: hand out the last patches smaller (see [`shrink_tail`]).
    pub shrink_tail: bool,
    /// Cut costly patches down before the render (see [`split_costly`]).
    pub split_costly: bool,
    pub credits: Credits,
    pub timing: LinkTiming,
    /// A patch out longer than this (or 4x the slowest seen) triggers an audit.
    pub patch_deadline: Duration,
    /// Give up when nothing at all comes back for this long.
    pub stall_timeout: Duration,
}

/// Cuts the last patches of `list` into quarters, and the last of those
/// again, down to edge 2: as the picture nears completion every node gets
/// shorter work, so none holds up the end with a big patch while the rest
/// wait. `credits` patches are out at any time, so that many are cut at
/// each level.
pub fn shrink_tail(list: Vec<(u16, u16, u8, u8)>, credits: usize) -> Vec<(u16, u16, u8, u8)> {
    let mut list = list;
    let mut tail_at = list.len().saturating_sub(credits);
    loop {
        let tail = list.split_off(tail_at);
        if tail.iter().all(|p| p.2 <= 2 && p.3 <= 2) {
            list.extend(tail);
            return list;
        }
        let pieces: Vec<_> = tail
            .into_iter()
            .flat_map(|p| {
                if p.2 <= 2 && p.3 <= 2 {
                    vec![p]
                } else {
                    quarters(p).collect()
                }
            })
            .collect();
        // The next level cuts the last of the pieces just made.
        tail_at = list.len() + pieces.len().saturating_sub(credits);
        list.extend(pieces);
    }
}

/// How the host gives out credits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Credits {
    /// The paper's: one credit per slot of every node, and a request goes
    /// to the first node with room. On a long chain the credits in flight
    /// are all missing at the far end, which starves.
    Shared,
    /// Credits per node, sized to its round trip, and requests addressed to
    /// it: a node finishing a patch gets the next one back however far away
    /// it is. Node j (its result up j+1 store-and-forward hops at `baud`,
    /// the reply down) gets 2 + ⌈round trip / patch time⌉, the patch time
    /// measured as results come back.
    RoundTrip { baud: u32 },
    /// The paper's loadBalance: 2n requests out whatever the slots. Here
    /// they are placed where the paper's end up without the buffer: one
    /// for each node but the last, and the surplus, n + 1, at the last,
    /// which keeps it (addressed, so the surplus stays there).
    Paper,
}

impl Credits {
    /// The slots each node is asked for at enumeration, `slots` wanted:
    /// all it has when the host sizes credits per node.
    pub fn asked_slots(self, slots: u8) -> u8 {
        match self {
            Credits::Shared | Credits::Paper => slots,
            Credits::RoundTrip { .. } => protocol::MAX_SLOTS as u8,
        }
    }
}

/// Shown the growing picture after each patch: the picture, patches done, patches in all.
type OnPatch<'a> = Box<dyn FnMut(&[u8], usize, usize) + 'a>;

/// The render's bookkeeping, sans-IO: the paper's loadBalance plus
/// regeneration. Times are since the render started, so the same code runs
/// against real links and in virtual time.
pub struct Balance<'a> {
    pub list: Vec<(u16, u16, u8, u8)>,
    width: usize,
    pub rgb: Vec<u8>,
    done: Vec<bool>,
    pending: VecDeque<usize>,
    /// Patches out, with when each was (last) sent or confirmed held, and
    /// the node it was addressed to ([`protocol::ANY_NODE`] when shared).
    outstanding: BTreeMap<usize, (Duration, u16)>,
    slots: Vec<usize>,
    credits: Credits,
    tick_hz: Vec<f64>,
    /// Running means of a patch's compute time and its result's frame size.
    patch_s: Option<f64>,
    frame_bytes: f64,
    reachable: Vec<bool>,
    pub records: Vec<PatchRecord>,
    slowest: Duration,
    pub max_outstanding: usize,
    pub refused: u32,
    pub faults: FaultFigures,
    audit_seq: u16,
    on_patch: OnPatch<'a>,
}

impl<'a> Balance<'a> {
    pub fn new(
        list: Vec<(u16, u16, u8, u8)>,
        width: u16,
        height: u16,
        chain: &[NodeInfo],
        credits: Credits,
        on_patch: impl FnMut(&[u8], usize, usize) + 'a,
    ) -> Self {
        let first = list.first().map_or(0.0, |p| p.2 as f64 * p.3 as f64 * 3.0);
        Balance {
            credits,
            tick_hz: chain.iter().map(|n| n.tick_hz.max(1) as f64).collect(),
            patch_s: None,
            frame_bytes: first + 32.0,
            width: width as usize,
            rgb: vec![0u8; width as usize * height as usize * 3],
            done: vec![false; list.len()],
            pending: (0..list.len()).collect(),
            outstanding: BTreeMap::new(),
            slots: chain.iter().map(|n| n.slots.max(1) as usize).collect(),
            reachable: vec![true; chain.len()],
            records: Vec::with_capacity(list.len()),
            slowest: Duration::ZERO,
            max_outstanding: 0,
            refused: 0,
            faults: FaultFigures::default(),
            audit_seq: 0,
            on_patch: Box::new(on_patch),
            list,
        }
    }

    /// Credits: one per slot of every node still reachable.
    pub fn capacity(&self) -> usize {
        (0..self.slots.len()).map(|j| self.credits_of(j)).sum()
    }

    /// Node `j`'s own credits (its slots, when credits are shared).
    fn credits_of(&self, j: usize) -> usize {
        if !self.reachable[j] {
            return 0;
        }
        match (self.credits, self.patch_s) {
            (Credits::Shared, _) => self.slots[j],
            (Credits::Paper, _) => {
                let last = self.reachable.iter().rposition(|&r| r);
                let n = self.reachable.iter().filter(|&&r| r).count();
                if last == Some(j) {
                    (n + 1).min(protocol::MAX_SLOTS)
                } else {
                    1
                }
            }
            (Credits::RoundTrip { .. }, None) => self.slots[j].min(2),
            (Credits::RoundTrip { baud }, Some(patch_s)) => {
                let hop_s = (self.frame_bytes + 24.0) * 10.0 / baud.max(1) as f64;
                let round_trip = (j + 1) as f64 * hop_s;
                (2 + (round_trip / patch_s.max(1e-9)).ceil() as usize).min(self.slots[j])
            }
        }
    }

    pub fn finished(&self) -> bool {
        self.records.len() == self.list.len()
    }

    /// `sendPatches`: fill the free credits.
    pub fn send_patches(
        &mut self,
        job: u16,
        now: Duration,
        send: &mut dyn FnMut(&Message) -> Result<()>,
    ) -> Result<()> {
        if self.credits == Credits::Shared {
            while self.outstanding.len() < self.capacity() {
                if !self.send_next(job, protocol::ANY_NODE, now, send)? {
                    break;
                }
            }
            return Ok(());
        }
        // Round and round the nodes, so that the costliest patches, first
        // in the list, spread over the chain.
        let mut held = vec![0usize; self.slots.len()];
        for &(_, to) in self.outstanding.values() {
            if let Some(h) = held.get_mut(to as usize) {
                *h += 1;
            }
        }
        loop {
            let mut sent = false;
            for (j, h) in held.iter_mut().enumerate() {
                if *h < self.credits_of(j) {
                    if !self.send_next(job, j as u16, now, send)? {
                        return Ok(());
                    }
                    *h += 1;
                    sent = true;
                }
            }
            if !sent {
                return Ok(());
            }
        }
    }

    /// Sends the next pending patch to `to`; false when none is left.
    fn send_next(
        &mut self,
        job: u16,
        to: u16,
        now: Duration,
        send: &mut dyn FnMut(&Message) -> Result<()>,
    ) -> Result<bool> {
        while let Some(i) = self.pending.pop_front() {
            if self.done[i] {
                continue;
            }
            let (x, y, w, h) = self.list[i];
            send(&Message::Render(Patch {
                job,
                patch: i as u32,
                to,
                x,
                y,
                w,
                h,
            }))?;
            self.outstanding.insert(i, (now, to));
            self.max_outstanding = self.max_outstanding.max(self.outstanding.len());
            return Ok(true);
        }
        Ok(false)
    }

    fn accept(&mut self, px: &Pixels, now: Duration) -> Result<()> {
        let i = px.patch as usize;
        let Some(&(x, y, w, h)) = self.list.get(i) else {
            bail!("node {} returned unknown patch {i}", px.node)
        };
        if let Some((sent, _)) = self.outstanding.remove(&i) {
            self.slowest = self.slowest.max(now.saturating_sub(sent));
        }
        if let Some(&hz) = self.tick_hz.get(px.node as usize) {
            const WEIGHT: f64 = 1.0 / 16.0;
            let s = px.ticks as f64 / hz;
            self.patch_s = Some(self.patch_s.map_or(s, |m| m + (s - m) * WEIGHT));
            self.frame_bytes += (px.data.len() as f64 + 32.0 - self.frame_bytes) * WEIGHT;
        }
        if self.done[i] {
            self.faults.duplicates_dropped += 1;
            return Ok(());
        }
        place(&mut self.rgb, self.width, px, (x, y, w, h))
            .with_context(|| format!("patch {i} from node {}", px.node))?;
        self.done[i] = true;
        self.records.push(PatchRecord {
            patch: px.patch,
            node: Some(px.node),
            pixels: w as u32 * h as u32,
            idle: px.idle,
            elapsed: px.elapsed,
            ticks: px.ticks,
            data_bytes: px.data.len() as u32,
            frame_bytes: frame_len(px),
            received: now,
        });
        (self.on_patch)(&self.rgb, self.records.len(), self.list.len());
        Ok(())
    }

    fn lose(&mut self, node: u16, bypassed: bool, now: Duration) {
        let n = node as usize;
        if n >= self.reachable.len() || !self.reachable[n] {
            return;
        }
        self.faults.detected += 1;
        self.faults.lost.push(node);
        self.faults.detections.push((node, now));
        // Without a bypass, everything beyond the failure is cut off too.
        let end = if bypassed { n + 1 } else { self.reachable.len() };
        for r in &mut self.reachable[n..end] {
            *r = false;
        }
    }

    /// Handles one incoming item; says whether something was lost.
    pub fn handle(&mut self, item: Incoming, job: u16, now: Duration) -> Result<bool> {
        match item {
            Incoming::Message(Message::Pixels(px)) if px.job == job => self.accept(&px, now)?,
            Incoming::Message(Message::Error {
                code: ErrorCode::NoRoom { patch },
                ..
            }) => {
                self.refused += 1;
                let i = patch as usize;
                if self.outstanding.remove(&i).is_some() && !self.done[i] {
                    self.pending.push_front(i);
                }
            }
            Incoming::Message(Message::NodeLost { node, bypassed, .. }) => {
                self.lose(node, bypassed, now);
                return Ok(true);
            }
            // A node rebooted mid-render has no scene: it is out of this
            // render. Uncounted, it can only be the host's own neighbour.
            Incoming::Message(Message::Error {
                node,
                code: ErrorCode::NoScene,
            }) => {
                let node = if node == protocol::UNCOUNTED {
                    self.reachable.iter().position(|&r| r).unwrap_or(0) as u16
                } else {
                    node
                };
                self.lose(node, true, now);
                return Ok(true);
            }
            Incoming::Message(Message::Error { node, code }) => {
                bail!("node {node} reported {code:?} during the render")
            }
            Incoming::Closed(_) => {
                // The port itself is gone: as if node 0 failed.
                if self.reachable.first() == Some(&true) {
                    self.lose(0, false, now);
                }
                return Ok(true);
            }
            _ => {}
        }
        Ok(false)
    }

    /// Asks every reachable node which patches it holds, and hands out again
    /// every outstanding patch that nobody holds and that did not come back.
    /// Requests travel ahead of the audit on the same links, so each answer
    /// accounts for every patch sent before it.
    fn audit(&mut self, conn: &mut dyn Transport, job: u16, timing: LinkTiming, started: Duration) -> Result<()> {
        self.faults.audits += 1;
        self.audit_seq = self.audit_seq.wrapping_add(1);
        let seq = self.audit_seq;
        let asked: BTreeSet<usize> = self.outstanding.keys().copied().collect();
        conn.send(&Message::Audit { seq })?;
        let mut held = BTreeSet::new();
        let mut answered = BTreeSet::new();
        let deadline = conn.now() + timing.timeout * 2 + self.slowest.min(Duration::from_secs(5));
        loop {
            let expected: BTreeSet<u16> = (0..self.reachable.len() as u16)
                .filter(|&n| self.reachable[n as usize])
                .collect();
            if expected.is_subset(&answered) {
                break;
            }
            let Some(item) = conn.recv_until(deadline) else { break };
            match item {
                Incoming::Message(Message::Holding { node, seq: s, patches }) if s == seq => {
                    answered.insert(node);
                    held.extend(patches.iter().map(|&p| p as usize));
                }
                other => {
                    self.handle(other, job, conn.now() - started)?;
                }
            }
        }
        let now = conn.now() - started;
        for i in asked {
            if held.contains(&i) {
                // Alive and well: restart its deadline.
                if let Some((t, _)) = self.outstanding.get_mut(&i) {
                    *t = now;
                }
            } else if self.outstanding.remove(&i).is_some() && !self.done[i] {
                self.pending.push_front(i);
                self.faults.patches_reissued += 1;
            }
        }
        Ok(())
    }

    /// The paper's control transputer calculates too: with no node left,
    /// the host renders the rest itself, with the nodes' own code.
    fn render_locally(&mut self, world: &World, now: Duration) -> Result<()> {
        let tracer = Tracer::<f32>::new(world).map_err(|e| anyhow!("the world model is unusable: {e:?}"))?;
        for i in 0..self.list.len() {
            if self.done[i] {
                continue;
            }
            let (x, y, w, h) = self.list[i];
            let mut data = heapless::Vec::new();
            for py in y..y + h as u16 {
                for px in x..x + w as u16 {
                    let _ = data.extend_from_slice(&tracer.pixel(px, py));
                }
            }
            let pixels = Pixels {
                job: 0,
                patch: i as u32,
                node: u16::MAX,
                encoding: PixelEncoding::Rgb888,
                idle: 0,
                elapsed: 0,
                ticks: 0,
                data,
            };
            place(&mut self.rgb, self.width, &pixels, (x, y, w, h))?;
            self.done[i] = true;
            self.outstanding.remove(&i);
            self.faults.rendered_by_host += 1;
            self.records.push(PatchRecord {
                patch: i as u32,
                node: None,
                pixels: w as u32 * h as u32,
                idle: 0,
                elapsed: 0,
                ticks: 0,
                data_bytes: 0,
                frame_bytes: 0,
                received: now,
            });
            (self.on_patch)(&self.rgb, self.records.len(), self.list.len());
        }
        Ok(())
    }
}

/// Cuts every patch whose estimated cost exceeds `1/share` of a credit's
/// fair share into quarters (and those again), in place, so that no patch
/// is long next to the render: the end of a render can then not wait long
/// on one node. Returns each patch with its estimate.
pub fn split_costly(
    world: &World,
    list: Vec<(u16, u16, u8, u8)>,
    credits: usize,
    share: usize,
) -> Vec<(f64, (u16, u16, u8, u8))> {
    let cost = crate::cost::estimate_patches(world, &list);
    let budget = cost.iter().sum::<f64>() / (credits.max(1) * share) as f64;
    let mut out = Vec::with_capacity(list.len());
    for (c, p) in cost.into_iter().zip(list) {
        if c > budget && (p.2 > 1 || p.3 > 1) {
            let parts: Vec<_> = quarters(p).collect();
            let costs = crate::cost::estimate_patches(world, &parts);
            let mut stack: Vec<(f64, (u16, u16, u8, u8))> = costs.into_iter().zip(parts).rev().collect();
            while let Some((c, p)) = stack.pop() {
                if c > budget && (p.2 > 1 || p.3 > 1) {
                    let parts: Vec<_> = quarters(p).collect();
                    stack.extend(
                        crate::cost::estimate_patches(world, &parts)
                            .into_iter()
                            .zip(parts)
                            .rev(),
                    );
                } else {
                    out.push((c, p));
                }
            }
        } else {
            out.push((c, p));
        }
    }
    out
}

/// A patch cut in four (in two, or left whole, where an edge is 1).
fn quarters((x, y, w, h): (u16, u16, u8, u8)) -> impl Iterator<Item = (u16, u16, u8, u8)> {
    let (hw, hh) = (w.div_ceil(2), h.div_ceil(2));
    [(0, hh), (hh, h - hh)]
        .into_iter()
        .flat_map(move |(dy, ph)| {
            [(0, hw), (hw, w - hw)]
                .into_iter()
                .map(move |(dx, pw)| (x + dx as u16, y + dy as u16, pw, ph))
        })
        .filter(|p| p.2 > 0 && p.3 > 0)
}

/// Credits at the start of a render, before any patch time is known.
pub fn first_credits(chain: &[NodeInfo], credits: Credits) -> usize {
    let slots = chain.iter().map(|n| n.slots.max(1) as usize);
    match credits {
        Credits::Shared => slots.sum(),
        Credits::Paper => 2 * chain.len(),
        Credits::RoundTrip { .. } => slots.map(|s| s.min(2)).sum(),
    }
}

/// [`split_costly`] keeps every patch under a sixteenth of a credit's share.
pub const SPLIT_SHARE: usize = 16;

/// The patches of a job in the order they go out.
pub fn job_patches(job: &RenderJob, credits: usize) -> Vec<(u16, u16, u8, u8)> {
    let list = patches(job.world.width, job.world.height, job.patch, job.order, job.seed);
    let mut list = match (job.order, job.split_costly) {
        (Order::Costliest, split) => {
            let mut ranked = if split {
                split_costly(job.world, list, credits, SPLIT_SHARE)
            } else {
                crate::cost::estimate_patches(job.world, &list)
                    .into_iter()
                    .zip(list)
                    .collect()
            };
            ranked.sort_by(|a, b| b.0.total_cmp(&a.0));
            ranked.into_iter().map(|(_, p)| p).collect()
        }
        (_, true) => split_costly(job.world, list, credits, SPLIT_SHARE)
            .into_iter()
            .map(|(_, p)| p)
            .collect(),
        (_, false) => list,
    };
    if job.shrink_tail {
        list = shrink_tail(list, credits);
    }
    list
}

/// `sendPatches` + `loadBalance`: every node's slots are filled at first
/// (2 per node with the throughput buffer), then one patch goes out for
/// each one that comes back. When a node is lost, or a patch is overdue (a
/// frame was damaged), an audit finds what was lost and it is sent again;
/// results are deduplicated by patch id, so the picture is the same.
pub fn render<'a>(
    conn: &mut dyn Transport,
    chain: &[NodeInfo],
    job: &RenderJob,
    on_patch: impl FnMut(&[u8], usize, usize) + 'a,
) -> Result<RenderOutcome> {
    let mut b = Balance::new(
        job_patches(job, first_credits(chain, job.credits)),
        job.world.width,
        job.world.height,
        chain,
        job.credits,
        on_patch,
    );
    let started = conn.now();
    let since = |conn: &dyn Transport| conn.now().saturating_sub(started);
    let (mut last_heard, mut last_audit) = (started, started);
    while !b.finished() {
        if b.capacity() == 0 {
            b.render_locally(job.world, since(conn))?;
            break;
        }
        b.send_patches(job.job, since(conn), &mut |m| conn.send(m))?;
        let tick = conn.now() + job.timing.heartbeat;
        let mut suspect = false;
        if let Some(item) = conn.recv_until(tick) {
            last_heard = conn.now();
            suspect = b.handle(item, job.job, since(conn))?;
            conn.progress(b.records.len() as f64 / b.list.len().max(1) as f64);
        }
        // The host's own neighbour: node 0, or node 1 over the spare link.
        if conn.silence() > job.timing.timeout && b.capacity() > 0 {
            let first = if conn.on_spare() { 1 } else { 0 };
            let bypassed = !conn.on_spare() && conn.switch_to_spare(job.timing.timeout);
            b.lose(first, bypassed, since(conn));
            suspect = true;
        }
        let deadline = job.patch_deadline.max(b.slowest * 4);
        let now = since(conn);
        let overdue = b.outstanding.values().any(|&(t, _)| now.saturating_sub(t) > deadline);
        if suspect || (overdue && conn.now().saturating_sub(last_audit) > job.timing.timeout) {
            b.audit(conn, job.job, job.timing, started)?;
            last_audit = conn.now();
        }
        if conn.now().saturating_sub(last_heard) > job.stall_timeout {
            bail!(
                "no result for {:?} with {} patch(es) outstanding: the chain has stopped answering",
                job.stall_timeout,
                b.outstanding.len()
            );
        }
    }
    let reachable = (0..chain.len() as u16).filter(|&n| b.reachable[n as usize]).collect();
    Ok(RenderOutcome {
        rgb: b.rgb,
        records: b.records,
        started,
        wall: since(conn),
        max_outstanding: b.max_outstanding,
        refused: b.refused,
        faults: b.faults,
        reachable,
    })
}

/// The bytes a result takes on the wire, framing included.
fn frame_len(px: &Pixels) -> u32 {
    let mut frame = [0u8; protocol::MAX_FRAME];
    protocol::encode(&Message::Pixels(px.clone()), &mut frame).map_or(0, |n| n as u32)
}

/// Decodes a patch's pixels whole before touching the picture, so a bad
/// result leaves no half-written patch behind.
fn place(rgb: &mut [u8], width: usize, px: &Pixels, (x, y, w, h): (u16, u16, u8, u8)) -> Result<()> {
    let (w, h) = (w as usize, h as usize);
    let mut patch = vec![0u8; w * h * 3];
    protocol::pixels::decode(&px.data, px.encoding, w * h, |i, p| {
        patch[i * 3..i * 3 + 3].copy_from_slice(&p)
    })
    .map_err(|e| anyhow!("{e} ({w}x{h}, {:?})", px.encoding))?;
    for (r, src) in patch.chunks_exact(w * 3).enumerate() {
        let at = ((y as usize + r) * width + x as usize) * 3;
        rgb[at..at + w * 3].copy_from_slice(src);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{encode, NodeInfo, SceneCapacity, MAX_FRAME};

    /// A connection whose far end replays `frames` and then closes.
    const TIMING: LinkTiming = LinkTiming {
        heartbeat: Duration::from_millis(25),
        timeout: Duration::from_millis(250),
    };

    /// A peer that answers with recorded `frames` once the host has spoken, then hangs up.
    fn replay(frames: &[Vec<u8>]) -> crate::link::Connection {
        use std::sync::atomic::{AtomicBool, Ordering};
        use std::sync::Arc;
        struct Answer(std::io::Cursor<Vec<u8>>, Arc<AtomicBool>);
        impl std::io::Read for Answer {
            fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
                if !self.1.load(Ordering::Relaxed) {
                    std::thread::sleep(Duration::from_millis(1));
                    return Err(std::io::ErrorKind::TimedOut.into());
                }
                self.0.read(buf)
            }
        }
        struct Ear(Arc<AtomicBool>);
        impl std::io::Write for Ear {
            fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
                self.0.store(true, Ordering::Relaxed);
                Ok(buf.len())
            }
            fn flush(&mut self) -> std::io::Result<()> {
                Ok(())
            }
        }
        let spoken = Arc::new(AtomicBool::new(false));
        let answer = Answer(std::io::Cursor::new(frames.concat()), spoken.clone());
        crate::link::Connection::new((Box::new(answer), Box::new(Ear(spoken))), None, Box::new(()))
    }

    fn frame(m: &Message) -> Vec<u8> {
        let mut f = [0u8; MAX_FRAME];
        let n = encode(m, &mut f).unwrap();
        f[..n].to_vec()
    }

    fn info(id: u16, protocol: u16) -> Message {
        let capacity = SceneCapacity {
            bytes: 1,
            materials: 1,
            spheres: 1,
            planes: 1,
            lights: 1,
        };
        Message::NodeInfo(NodeInfo {
            protocol,
            id,
            firmware: [0; 3],
            board: "x".try_into().unwrap(),
            capacity,
            formats: 1,
            slots: 2,
            tick_hz: 1,
            hard_float: false,
        })
    }

    #[test]
    fn enumeration_collects_the_count() {
        let mut c = replay(&[
            frame(&info(1, PROTOCOL_VERSION)),
            frame(&info(0, PROTOCOL_VERSION)),
            frame(&Message::EnumerateEnd { nodes: 2 }),
        ]);
        let nodes = enumerate(&mut c, TIMING, 2, Duration::from_secs(2)).unwrap();
        assert_eq!(nodes.iter().map(|n| n.id).collect::<Vec<_>>(), [0, 1]);
    }

    #[test]
    fn enumeration_names_a_node_of_another_protocol_version() {
        let mut c = replay(&[
            frame(&info(0, PROTOCOL_VERSION)),
            frame(&info(1, PROTOCOL_VERSION + 1)),
            frame(&Message::EnumerateEnd { nodes: 2 }),
        ]);
        let e = enumerate(&mut c, TIMING, 2, Duration::from_secs(2))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(&format!("node 1 speaks protocol version {}", PROTOCOL_VERSION + 1)),
            "{e}"
        );
    }

    #[test]
    fn enumeration_names_a_node_it_cannot_decode() {
        // A future NodeInfo: same stable prefix (variant 1, version, id), new layout after it.
        let payload = [1u8, 9, 4, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff];
        let mut raw = payload.to_vec();
        raw.extend_from_slice(&protocol::checksum(&payload).to_le_bytes());
        // No zero inside, so COBS is one block: length code, bytes, delimiter.
        assert!(!raw.contains(&0));
        let mut cobs = vec![0u8; raw.len() + 2];
        cobs[0] = raw.len() as u8 + 1;
        cobs[1..=raw.len()].copy_from_slice(&raw);
        cobs[raw.len() + 1] = 0;
        let mut c = replay(&[
            frame(&info(0, PROTOCOL_VERSION)),
            cobs,
            frame(&Message::EnumerateEnd { nodes: 2 }),
        ]);
        let e = enumerate(&mut c, TIMING, 2, Duration::from_secs(2))
            .unwrap_err()
            .to_string();
        assert!(e.contains("node 4 speaks protocol version 9"), "{e}");
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(32))]
        /// Garbage from the port, even garbage with real frames inside, gives
        /// an answer or an error, never a crash.
        #[test]
        fn garbage_from_the_port_is_survived(junk in proptest::collection::vec(proptest::num::u8::ANY, 0..5000), split in 0usize..5000) {
            let at = split.min(junk.len());
            let frames = [junk[..at].to_vec(), frame(&info(0, PROTOCOL_VERSION)), junk[at..].to_vec(), vec![0], frame(&Message::EnumerateEnd { nodes: 1 })];
            let mut c = replay(&frames);
            if let Ok(nodes) = enumerate(&mut c, TIMING, 2, Duration::from_millis(300)) {
                proptest::prop_assert_eq!(nodes.len(), 1);
            }
        }
    }

    #[test]
    fn enumeration_of_a_silent_port_times_out_clearly() {
        let (_chain, links) = board_sim::Chain::start(
            &board_sim::ChainConfig {
                nodes: 0,
                ..Default::default()
            },
            crate::link::READ_POLL,
        );
        let (r, w) = links.primary;
        let mut c = crate::link::Connection::new((Box::new(r), Box::new(w)), None, Box::new(()));
        let e = enumerate(&mut c, TIMING, 2, Duration::from_millis(200))
            .unwrap_err()
            .to_string();
        assert!(e.contains("no node answered"), "{e}");
    }

    #[test]
    fn both_orders_cover_every_pixel_once() {
        for (w, h, e) in [(320, 240, 8), (64, 64, 16), (37, 23, 5), (1, 1, 16), (100, 3, 16)] {
            for order in [Order::Raster, Order::Random] {
                let mut seen = vec![0u8; w as usize * h as usize];
                for (x, y, pw, ph) in patches(w, h, e, order, 42) {
                    assert!(pw >= 1 && ph >= 1 && pw <= e && ph <= e);
                    for yy in y..y + ph as u16 {
                        for xx in x..x + pw as u16 {
                            seen[yy as usize * w as usize + xx as usize] += 1;
                        }
                    }
                }
                assert!(seen.iter().all(|&c| c == 1), "{w}x{h} edge {e} {order:?}");
            }
        }
    }

    #[test]
    fn a_shrunk_tail_still_covers_every_pixel_once_and_ends_small() {
        for (w, h, e, credits) in [(320, 240, 16, 16), (64, 48, 8, 6), (37, 23, 5, 4), (3, 3, 16, 100)] {
            let list = shrink_tail(patches(w, h, e, Order::Random, 1), credits);
            let mut seen = vec![0u8; w as usize * h as usize];
            for &(x, y, pw, ph) in &list {
                for yy in y..y + ph as u16 {
                    for xx in x..x + pw as u16 {
                        seen[yy as usize * w as usize + xx as usize] += 1;
                    }
                }
            }
            assert!(seen.iter().all(|&c| c == 1), "{w}x{h} edge {e}");
            assert!(
                list.iter()
                    .rev()
                    .take(credits.min(list.len()))
                    .all(|p| p.2 <= 2 && p.3 <= 2),
                "{w}x{h}: the last patches are the smallest"
            );
        }
        // The front of the order is left as it was.
        assert_eq!(
            shrink_tail(patches(320, 240, 16, Order::Raster, 1), 16)[..200],
            patches(320, 240, 16, Order::Raster, 1)[..200]
        );
    }

    #[test]
    fn random_order_is_a_fixed_shuffle() {
        let a = patches(320, 240, 8, Order::Random, 7);
        assert_eq!(a, patches(320, 240, 8, Order::Random, 7));
        assert_ne!(a, patches(320, 240, 8, Order::Raster, 7));
        // Early patches come from all over the image, not just the top rows.
        let first: Vec<u16> = a.iter().take(40).map(|p| p.1).collect();
        assert!(first.iter().any(|&y| y > 120) && first.iter().any(|&y| y < 120));
    }
}
