//! The render over a transport: [`super::Balance`]'s `sendPatches` and
//! `loadBalance` driven by what comes back, audits when something is lost,
//! and the nodes' counters at the end.

use super::balance::{Balance, FaultFigures};
use super::results::PatchRecord;
use super::{
    enumeration, first_credits, job_patches, scene_messages, world_bytes, LinkTiming, Rect, RejoinStep, Schedule,
};
use crate::link::Incoming;
use crate::transport::Transport;
use anyhow::{bail, Result};
use protocol::{Message, NodeInfo, NodeStats, World};
use std::collections::BTreeMap;
use std::time::Duration;

pub struct RenderJob<'a> {
    pub job: u16,
    pub world: &'a World,
    pub schedule: &'a Schedule,
    /// The links' rate, which round-trip credits are sized to.
    pub baud: u32,
    pub timing: LinkTiming,
    /// A patch out longer than this (or 4x the slowest seen) triggers an audit.
    pub patch_deadline: Duration,
    /// Give up when nothing at all comes back for this long.
    pub stall_timeout: Duration,
}

pub struct RenderOutcome {
    pub rgb: Vec<u8>,
    /// The patches as cut; a record's `patch` indexes this.
    pub patches: Vec<Rect>,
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
    let (list, link_bound) = job_patches(job, chain.len(), first_credits(chain, job.schedule.credits));
    let mut b = Balance::new(
        list,
        job.world.width,
        job.world.height,
        chain,
        (job.schedule.credits, link_bound),
        job.baud,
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
        let mut tick = conn.now() + job.timing.heartbeat;
        if let Some(due) = b.next_due(since(conn)).and_then(|due| started.checked_add(due)) {
            tick = tick.min(due);
        }
        let mut suspect = false;
        if let Some(item) = conn.recv_until(tick) {
            // A closed port says so at once, every time: not the chain heard.
            if !matches!(item, Incoming::Closed(_)) {
                last_heard = conn.now();
            }
            b.neighbour = if conn.on_spare() { 1 } else { 0 };
            suspect = b.handle(item, job.job, since(conn))?;
            conn.progress(b.progress());
        }
        // The host's own neighbour: node 0, or node 1 over the spare link.
        if conn.silence() > job.timing.timeout && b.capacity() > 0 {
            let first = if conn.on_spare() { 1 } else { 0 };
            let bypassed = !conn.on_spare() && conn.switch_to_spare(job.timing.timeout);
            b.lose(first, bypassed, since(conn));
            suspect = true;
        }
        let overdue = b.overdue(since(conn), job.patch_deadline.max(b.slowest() * 4));
        if suspect || (overdue && conn.now().saturating_sub(last_audit) > job.timing.timeout) {
            audit(&mut b, conn, job.job, job.timing, started)?;
            last_audit = conn.now();
        }
        let now = since(conn);
        rejoin(&mut b, conn, job, now)?;
        if conn.now().saturating_sub(last_heard) > job.stall_timeout {
            bail!(
                "no result for {:?} with {} patch(es) outstanding: the chain has stopped answering",
                job.stall_timeout,
                b.outstanding()
            );
        }
    }
    Ok(RenderOutcome {
        reachable: b.reachable(),
        rgb: b.rgb,
        patches: b.list,
        records: b.records,
        started,
        wall: since(conn),
        max_outstanding: b.max_outstanding,
        refused: b.refused,
        faults: b.faults,
    })
}

/// Sends what bringing a rebooted board back needs: the count, then the
/// scene once the board is counted.
fn rejoin(b: &mut Balance, conn: &mut dyn Transport, job: &RenderJob, now: Duration) -> Result<()> {
    let patience = job.timing.timeout * 4 + b.slowest() * 2;
    let Some(step) = b.rejoin_due.take().or_else(|| b.rejoin.next(now, patience)) else {
        return Ok(());
    };
    match step {
        RejoinStep::Count => {
            let slots = job.schedule.credits.asked_slots(job.schedule.slots);
            conn.send(&enumeration(job.timing, slots))
        }
        RejoinStep::SendScene => {
            let bytes = world_bytes(job.world)?;
            for m in scene_messages(job.job, &bytes, job.schedule.encoding) {
                conn.send(&m)?;
            }
            Ok(())
        }
    }
}

/// Asks every reachable node which patches it holds, and hands out again
/// every outstanding patch that nobody holds and that did not come back.
fn audit(b: &mut Balance, conn: &mut dyn Transport, job: u16, timing: LinkTiming, started: Duration) -> Result<()> {
    let mut audit = b.start_audit();
    conn.send(&Message::Audit { seq: audit.seq })?;
    let deadline = conn.now() + timing.timeout * 2 + b.slowest().min(Duration::from_secs(5));
    while !b.audit_answered(&audit) {
        let Some(item) = conn.recv_until(deadline) else { break };
        match item {
            Incoming::Message(Message::Holding { node, seq, patches }) if seq == audit.seq => {
                audit.holding(node, &patches)
            }
            other => {
                b.handle(other, job, conn.now() - started)?;
            }
        }
    }
    b.finish_audit(audit, conn.now() - started);
    Ok(())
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
