//! The paper's `sendPatches` and `loadBalance` as bookkeeping, with no I/O:
//! which patches are pending, out and done, what came back, and what a
//! failure cost. [`super::render`] drives it over a transport.

use super::credits::{NodeCredits, REQUEST_FRAME_BYTES};
pub use super::faults::FaultFigures;
use super::pending::{link_short, Pending};
use super::queues::{fed_as_needed, NodeQueues};
use super::rejoin::{Rejoin, RejoinStep};
use super::results::{frame_len, place, put, PatchRecord};
use super::{Credits, Priced, Rect};
use crate::link::Incoming;
use anyhow::{anyhow, bail, Result};
use firmware::node::Scene;
use protocol::{ErrorCode, Message, NodeInfo, Patch, Pixels, World};
use std::collections::{BTreeMap, BTreeSet};
use std::time::Duration;

/// Shown the growing picture after each patch: the picture, patches done, patches in all.
type OnPatch<'a> = Box<dyn FnMut(&[u8], usize, usize) + 'a>;

/// The render's bookkeeping, sans-IO: the paper's loadBalance plus
/// regeneration. Times are since the render started, so the same code runs
/// against real links and in virtual time.
pub struct Balance<'a> {
    pub list: Vec<Rect>,
    width: usize,
    pub rgb: Vec<u8>,
    done: Vec<bool>,
    pending: Pending,
    /// Patches out, with when each was (last) sent or confirmed held, and
    /// the node it was addressed to ([`protocol::ANY_NODE`] when shared).
    outstanding: BTreeMap<usize, (Duration, u16)>,
    credits: NodeCredits,
    queues: NodeQueues,
    pub records: Vec<PatchRecord>,
    slowest: Duration,
    pub max_outstanding: usize,
    pub refused: u32,
    /// Nodes that refused a request addressed to them: full, whatever the
    /// host counted, until they return a result. (Else the host would
    /// send at once again to where it was just refused, and a chain's
    /// last node would spend its links on refusals.)
    full: Vec<bool>,
    /// The node on the host's own link: 0, or 1 over the spare port.
    pub neighbour: u16,
    pub faults: FaultFigures,
    audit_seq: u16,
    /// Patches copied to a second node at the end ([`Balance::send_backups`]),
    /// and that node.
    backed_up: BTreeMap<usize, u16>,
    /// Boards that rebooted, on their way back.
    pub rejoin: Rejoin,
    /// What bringing a board back needs sent now.
    pub rejoin_due: Option<RejoinStep>,
    on_patch: OnPatch<'a>,
}

/// One audit under way: the patches out when it was sent, and what the
/// nodes answered.
pub struct Audit {
    pub seq: u16,
    asked: BTreeSet<usize>,
    held: BTreeSet<usize>,
    answered: BTreeSet<u16>,
}

impl Audit {
    /// Node `node` holds `patches`.
    pub fn holding(&mut self, node: u16, patches: &[u32]) {
        self.answered.insert(node);
        self.held.extend(patches.iter().map(|&p| p as usize));
    }
}

impl<'a> Balance<'a> {
    pub fn new(
        list: Vec<Priced>,
        width: u16,
        height: u16,
        chain: &[NodeInfo],
        (credits, link_bound): (Credits, f64),
        baud: u32,
        on_patch: impl FnMut(&[u8], usize, usize) + 'a,
    ) -> Self {
        let n = list.len().max(1) as f64;
        let mean = |f: fn(&Priced) -> f64| list.iter().map(f).sum::<f64>() / n;
        let cpu_hz = crate::bench::RP2040_HZ as f64;
        Balance {
            credits: NodeCredits::new(chain, credits, mean(|p| p.rect.pixels() as f64), link_bound, baud)
                .with_planned_patch(mean(|p| p.cycles) / cpu_hz, mean(|p| p.bytes)),
            width: width as usize,
            rgb: vec![0u8; width as usize * height as usize * 3],
            done: vec![false; list.len()],
            pending: Pending::new(&list, cpu_hz, baud),
            outstanding: BTreeMap::new(),
            queues: NodeQueues::new(chain.len()),
            records: Vec::with_capacity(list.len()),
            slowest: Duration::ZERO,
            max_outstanding: 0,
            refused: 0,
            full: vec![false; chain.len()],
            neighbour: 0,
            faults: FaultFigures::default(),
            audit_seq: 0,
            backed_up: BTreeMap::new(),
            rejoin: Rejoin::default(),
            rejoin_due: None,
            on_patch: Box::new(on_patch),
            list: list.into_iter().map(|p| p.rect).collect(),
        }
    }

    /// Credits of every node still reachable: what may be out at once.
    pub fn capacity(&self) -> usize {
        self.credits.total()
    }

    pub fn finished(&self) -> bool {
        self.patches_done() == self.list.len()
    }

    /// Share of the patches done, those sent again as quarters among them.
    pub fn progress(&self) -> f64 {
        self.patches_done() as f64 / self.list.len().max(1) as f64
    }

    /// Patches in the picture, or out of the list for their quarters.
    fn patches_done(&self) -> usize {
        self.records.len() + self.faults.too_big as usize
    }

    /// The longest a patch has taken to come back so far.
    pub fn slowest(&self) -> Duration {
        self.slowest
    }

    /// Patches out now.
    pub fn outstanding(&self) -> usize {
        self.outstanding.len()
    }

    /// Whether any patch out has been out for longer than `deadline`.
    pub fn overdue(&self, now: Duration, deadline: Duration) -> bool {
        self.outstanding
            .values()
            .any(|&(t, _)| now.saturating_sub(t) > deadline)
    }

    /// The nodes still reachable, in chain order.
    pub fn reachable(&self) -> Vec<u16> {
        self.credits.reachable_nodes()
    }

    /// `sendPatches`: fill the free credits.
    pub fn send_patches(
        &mut self,
        job: u16,
        now: Duration,
        send: &mut dyn FnMut(&Message) -> Result<()>,
    ) -> Result<()> {
        let working = self.credits.working();
        // The same for every patch this call sends.
        let link_short = link_short(&self.records, now, self.credits.baud());
        if self.credits.policy() == Credits::Shared {
            while self.outstanding.len() < self.capacity() {
                if !self.send_next(job, (protocol::ANY_NODE, working, link_short), now, send)? {
                    break;
                }
            }
            return Ok(());
        }
        // Round and round the nodes, so that the costliest patches, first
        // in the list, spread over the chain.
        let mut held = vec![0usize; self.credits.nodes()];
        let copies = self.backed_up.iter().filter(|(i, _)| self.outstanding.contains_key(i));
        for to in self
            .outstanding
            .values()
            .map(|&(_, to)| to)
            .chain(copies.map(|(_, &to)| to))
        {
            if let Some(h) = held.get_mut(to as usize) {
                *h += 1;
            }
        }
        // Far nodes first: their requests have the furthest to go. At the
        // end of a self-tuned render, when fewer patches wait than the nodes
        // could take, near nodes first: a far node's result is the longest
        // on its way back (whitted at 128 nodes: 43.6 -> 52.6 times one).
        let end = self.credits.policy() == Credits::RoundTrip && self.pending.len() < self.credits.total();
        let n = held.len();
        // Nodes for which nothing left suits (too far for what is left).
        let mut unsuited = vec![false; n];
        let fed = fed_as_needed(&self.credits);
        loop {
            let mut sent = false;
            for j in (0..n).map(|i| if end { i } else { n - 1 - i }) {
                if !unsuited[j]
                    && !self.full[j]
                    && held[j] < self.credits.of(j)
                    && self
                        .queues
                        .wants_work(fed, &self.credits, j, held[j], now.as_secs_f64())
                {
                    if self.send_next(job, (j as u16, working, link_short), now, send)? {
                        held[j] += 1;
                        sent = true;
                    } else if self.pending.is_empty() {
                        return self.send_backups(job, &mut held, send);
                    } else {
                        unsuited[j] = true;
                    }
                }
            }
            if !sent {
                return Ok(());
            }
        }
    }

    /// Once nothing is pending, a node with a free credit is given a copy
    /// of the patch sent last to the node holding the most, which likely
    /// waits in that node's queue: whichever result comes first is taken,
    /// the other dropped by patch id. So the end of a render does not wait
    /// on the longest queue while other nodes stand idle.
    fn send_backups(
        &mut self,
        job: u16,
        held: &mut [usize],
        send: &mut dyn FnMut(&Message) -> Result<()>,
    ) -> Result<()> {
        // Where the link is the bottleneck a copy's bytes cost more than it saves.
        if self.credits.is_link_bound() {
            return Ok(());
        }
        for j in (0..held.len()).rev() {
            if held[j] >= self.credits.of(j) || self.full[j] {
                continue;
            }
            let busiest = (0..held.len()).filter(|&k| k != j).max_by_key(|&k| held[k]);
            let Some(k) = busiest.filter(|&k| held[k] > 1) else {
                return Ok(());
            };
            let copy = self
                .outstanding
                .iter()
                .filter(|&(i, &(_, to))| to as usize == k && !self.backed_up.contains_key(i))
                .max_by_key(|&(i, &(sent, _))| (sent, *i))
                .map(|(&i, _)| i);
            let Some(i) = copy else { continue };
            let Rect { x, y, w, h } = self.list[i];
            send(&Message::Render(Patch {
                job,
                patch: i as u32,
                to: j as u16,
                x,
                y,
                w,
                h,
            }))?;
            // The original stays where it is, and counts there.
            self.backed_up.insert(i, j as u16);
            self.faults.backups_sent += 1;
            held[j] += 1;
        }
        Ok(())
    }

    /// When next a node given only what it needs runs short of work:
    /// the host looks then, as no result may come in meanwhile.
    pub fn next_due(&self, now: Duration) -> Option<Duration> {
        if self.pending.is_empty() {
            return None;
        }
        let due = self
            .queues
            .next_due(&self.credits, |j| !self.full[j], now.as_secs_f64())?;
        Duration::try_from_secs_f64(due).ok()
    }

    /// Sends the next pending patch to `to`, one of `working` nodes given
    /// work, the host link lately `link_short` of work; false when none is
    /// left.
    fn send_next(
        &mut self,
        job: u16,
        (to, working, link_short): (u16, usize, bool),
        now: Duration,
        send: &mut dyn FnMut(&Message) -> Result<()>,
    ) -> Result<bool> {
        let hops = (to != protocol::ANY_NODE).then(|| (to as usize).saturating_sub(self.credits.nearest_reachable()));
        // Where the link is the bottleneck, what decides the end is when
        // results reach the host, and a far one waits at every node.
        let look_s = if self.credits.is_link_bound() {
            self.credits.look_s()
        } else {
            0.0
        };
        if let Some(i) = self.pending.next(&self.done, working, (hops, look_s), link_short) {
            let Rect { x, y, w, h } = self.list[i];
            send(&Message::Render(Patch {
                job,
                patch: i as u32,
                to,
                x,
                y,
                w,
                h,
            }))?;
            if to != protocol::ANY_NODE {
                let j = to as usize;
                let way = self.credits.way_s(j, REQUEST_FRAME_BYTES);
                self.queues.sent(j, i, now.as_secs_f64(), way, self.pending.seconds(i));
            }
            self.outstanding.insert(i, (now, to));
            self.max_outstanding = self.max_outstanding.max(self.outstanding.len());
            return Ok(true);
        }
        Ok(false)
    }

    /// A result in; one for no patch of this render, or whose pixels do not
    /// decode, is counted and dropped: the patch it stood for stays out, and
    /// goes again once overdue.
    fn accept(&mut self, px: &Pixels, now: Duration) {
        let i = px.patch as usize;
        let Some(&rect) = self.list.get(i) else {
            self.faults.bad_results += 1;
            return;
        };
        // Decoded whole before the picture is touched (see `place`).
        if !self.done[i] && place(&mut self.rgb, self.width, px, rect).is_err() {
            self.faults.bad_results += 1;
            return;
        }
        let way = self.credits.way_s(px.node as usize, frame_len(px) as f64);
        self.queues.returned(px.node as usize, i, now.as_secs_f64(), way);
        if let Some((sent, _)) = self.outstanding.remove(&i) {
            self.slowest = self.slowest.max(now.saturating_sub(sent));
        }
        self.set_full(px.node, false);
        self.credits.observe(px, rect.pixels());
        if self.done[i] {
            self.faults.duplicates_dropped += 1;
            return;
        }
        self.complete(
            i,
            PatchRecord {
                patch: px.patch,
                node: Some(px.node),
                pixels: rect.pixels(),
                idle: px.idle,
                elapsed: px.elapsed,
                ticks: px.ticks,
                data_bytes: px.data.len() as u32,
                frame_bytes: frame_len(px),
                received: now,
            },
        );
    }

    /// Node `node` rendered patch `i` but found no pixel code that fits its
    /// detail in one frame: its quarters go out instead, first.
    fn cut_up(&mut self, i: usize, node: u16, now: Duration) {
        // It answered, so it has room, whether or not a copy answered first.
        self.set_full(node, false);
        let Some(&rect) = self.list.get(i).filter(|_| !self.done[i]) else {
            return;
        };
        self.outstanding.remove(&i);
        self.backed_up.remove(&i);
        // Rendered, as a result would have been: the node's queue moved on.
        let way = self.credits.way_s(node as usize, REQUEST_FRAME_BYTES);
        self.queues.returned(node as usize, i, now.as_secs_f64(), way);
        self.done[i] = true;
        self.faults.too_big += 1;
        let quarters: Vec<usize> = (rect.quarters())
            .map(|q| {
                self.list.push(q);
                self.done.push(false);
                self.pending.add_part(i, q.pixels())
            })
            .collect();
        self.pending.complete(i, None);
        for &q in quarters.iter().rev() {
            self.pending.push_front(q);
        }
    }

    /// Patch `i` is in the picture.
    fn complete(&mut self, i: usize, record: PatchRecord) {
        self.done[i] = true;
        let measured = record
            .node
            .and_then(|node| self.credits.seconds(node, record.ticks))
            .map(|s| (s, record.frame_bytes as f64));
        self.pending.complete(i, measured);
        self.records.push(record);
        let done = self.patches_done();
        (self.on_patch)(&self.rgb, done, self.list.len());
    }

    /// Node `node` is found failed (and, without a bypass, all beyond it).
    pub fn lose(&mut self, node: u16, bypassed: bool, now: Duration) {
        if !self.take_out(node, bypassed, now) {
            return;
        }
        // Its link may come back: it is counted again after the audit. A
        // count puts every node back on its own links, so not once a
        // bypass carries the chain.
        if bypassed {
            self.rejoin.forbid();
        } else {
            self.rejoin.want(node);
        }
    }

    /// Node `node` refused a request (`true`), or may have room again.
    fn set_full(&mut self, node: u16, full: bool) {
        if let Some(f) = self.full.get_mut(node as usize) {
            *f = full;
        }
    }

    /// Takes `node` out (and those beyond, unless `alone`) and counts the
    /// loss; false if it was out already.
    fn take_out(&mut self, node: u16, alone: bool, now: Duration) -> bool {
        if !self.credits.cut_off(node as usize, alone) {
            return false;
        }
        self.faults.detected += 1;
        self.faults.lost.push(node);
        self.faults.detections.push((node, now));
        true
    }

    /// Handles one incoming item; says whether something was lost.
    pub fn handle(&mut self, item: Incoming, job: u16, now: Duration) -> Result<bool> {
        if let Incoming::Message(msg) = &item {
            let (back, step) = self.rejoin.hear(msg, job, now);
            if let Some(&node) = back.first() {
                self.faults.rejoined.push((node, now.as_secs_f64()));
            }
            for n in back {
                self.credits.restore(n as usize);
                self.queues.clear(n as usize);
                self.set_full(n, false);
            }
            self.rejoin_due = self.rejoin_due.or(step);
        }
        match item {
            Incoming::Message(Message::Pixels(px)) if px.job == job => self.accept(&px, now),
            Incoming::Message(Message::Error {
                node,
                code: ErrorCode::NoRoom { patch },
            }) => {
                self.refused += 1;
                let i = patch as usize;
                if self.backed_up.get(&i) == Some(&node) {
                    // The copy was refused; the original is still where it went.
                    self.backed_up.remove(&i);
                    self.set_full(node, true);
                } else if let Some((_, to)) = self.outstanding.remove(&i) {
                    self.queues.withdrawn(i);
                    self.set_full(to, true);
                    if !self.done[i] {
                        self.pending.push_front(i);
                    }
                }
            }
            Incoming::Message(Message::Error {
                node,
                code: ErrorCode::TooBig { job: j, patch },
            }) if j == job => self.cut_up(patch as usize, node, now),
            // A copy's answer after its job ended.
            Incoming::Message(Message::Error {
                code: ErrorCode::TooBig { .. },
                ..
            }) => {}
            Incoming::Message(Message::NodeLost { node, bypassed, .. }) => {
                self.lose(node, bypassed, now);
                return Ok(true);
            }
            // A node rebooted mid-render has no scene: it is out until it is
            // counted and loaded again. Uncounted, it can only be the host's
            // own neighbour.
            Incoming::Message(Message::Error {
                node,
                code: ErrorCode::NoScene,
            }) => {
                let node = if node == protocol::UNCOUNTED {
                    self.neighbour
                } else {
                    node
                };
                // Only this node is out: the nodes beyond still hold the
                // scene and it passes requests on.
                self.take_out(node, true, now);
                self.rejoin.want(node);
                return Ok(true);
            }
            // Every node acknowledged the scene before the render: a scene
            // error now is a stale answer to an earlier, damaged load.
            Incoming::Message(Message::Error {
                code: ErrorCode::SceneChecksum | ErrorCode::SceneInvalid,
                ..
            }) => {}
            Incoming::Message(Message::Error { node, code }) => {
                bail!("node {node} reported {code:?} during the render")
            }
            Incoming::Closed(_) => {
                // The port itself is gone: as if node 0 failed, whatever
                // was out already.
                self.lose(0, false, now);
                return Ok(true);
            }
            _ => {}
        }
        Ok(false)
    }

    /// Starts an audit: asking every reachable node which patches it holds,
    /// about every patch out now. Requests travel ahead of the audit on the
    /// same links, so each answer accounts for every patch sent before it.
    pub fn start_audit(&mut self) -> Audit {
        self.faults.audits += 1;
        self.audit_seq = self.audit_seq.wrapping_add(1);
        Audit {
            seq: self.audit_seq,
            asked: self.outstanding.keys().copied().collect(),
            held: BTreeSet::new(),
            answered: BTreeSet::new(),
        }
    }

    /// Whether every node still reachable has answered `audit`.
    pub fn audit_answered(&self, audit: &Audit) -> bool {
        self.reachable().iter().all(|n| audit.answered.contains(n))
    }

    /// Hands out again every patch asked about that nobody holds and that
    /// did not come back meanwhile.
    pub fn finish_audit(&mut self, audit: Audit, now: Duration) {
        // What each holds is known now: a node that refused may have room.
        for &n in &audit.answered {
            self.set_full(n, false);
        }
        for i in audit.asked {
            if audit.held.contains(&i) {
                // Alive and well: restart its deadline.
                if let Some((t, _)) = self.outstanding.get_mut(&i) {
                    *t = now;
                }
            } else if self.outstanding.remove(&i).is_some() && !self.done[i] {
                self.queues.withdrawn(i);
                self.pending.push_front(i);
                self.faults.patches_reissued += 1;
            }
        }
    }

    /// The paper's control transputer calculates too: with no node left,
    /// the host renders the rest itself, with the nodes' own code in the
    /// nodes' number format, so the picture is the one they would have made.
    pub fn render_locally(&mut self, world: &World, now: Duration) -> Result<()> {
        let scene = Scene::new(world).map_err(|e| anyhow!("the world model is unusable: {e:?}"))?;
        for i in 0..self.list.len() {
            if self.done[i] {
                continue;
            }
            let rect = self.list[i];
            let mut patch = Vec::with_capacity(rect.pixels() as usize * 3);
            for py in rect.y..rect.y + rect.h as u16 {
                for px in rect.x..rect.x + rect.w as u16 {
                    patch.extend_from_slice(&scene.pixel(px, py));
                }
            }
            put(&mut self.rgb, self.width, rect, &patch);
            self.outstanding.remove(&i);
            self.faults.rendered_by_host += 1;
            self.complete(
                i,
                PatchRecord {
                    patch: i as u32,
                    node: None,
                    pixels: rect.pixels(),
                    idle: 0,
                    elapsed: 0,
                    ticks: 0,
                    data_bytes: 0,
                    frame_bytes: 0,
                    received: now,
                },
            );
        }
        Ok(())
    }
}
