//! The paper's control/display transputer, on the PC: count the nodes, send
//! the world model, then `sendPatches` and `loadBalance` under the credit
//! scheme while the picture is assembled.

use crate::link::{Connection, Incoming};
use anyhow::{anyhow, bail, Context, Result};
use protocol::{ErrorCode, Message, NodeInfo, NodeStats, Patch, PixelEncoding, Pixels, PROTOCOL_VERSION, SEGMENT_BYTES};
use std::collections::VecDeque;
use std::time::{Duration, Instant};

/// Counts the chain: the paper's count, incremented by every node and
/// turned around by the last.
pub fn enumerate(conn: &mut Connection, timeout: Duration) -> Result<Vec<NodeInfo>> {
    conn.drain();
    conn.send(&Message::Enumerate { next_id: 0, protocol: PROTOCOL_VERSION })?;
    let deadline = Instant::now() + timeout;
    let mut nodes: Vec<NodeInfo> = Vec::new();
    let mut foreign = Vec::new();
    let total = loop {
        match conn.recv_until(deadline) {
            None => {
                if nodes.is_empty() && foreign.is_empty() {
                    bail!("no node answered enumeration within {timeout:?}: is the chain connected and powered?");
                }
                bail!("enumeration got {} node(s) but the last node never closed the count within {timeout:?}", nodes.len() + foreign.len());
            }
            Some(Incoming::Message(Message::NodeInfo(info))) if info.protocol != PROTOCOL_VERSION => foreign.push((info.id, info.protocol)),
            Some(Incoming::Message(Message::NodeInfo(info))) => nodes.push(info),
            Some(Incoming::Message(Message::EnumerateEnd { nodes: n })) => break n as usize,
            Some(Incoming::ForeignNode { id, protocol }) => foreign.push((id, protocol)),
            Some(Incoming::Closed(why)) => bail!("during enumeration: {why}"),
            Some(Incoming::Message(_)) => {}
        }
    };
    if let Some((id, protocol)) = foreign.first() {
        bail!("node {id} speaks protocol version {protocol}, this host speaks version {PROTOCOL_VERSION}: reflash it with this firmware");
    }
    nodes.sort_by_key(|n| n.id);
    let ids: Vec<u16> = nodes.iter().map(|n| n.id).collect();
    if ids != (0..total as u16).collect::<Vec<_>>() {
        bail!("the count says {total} node(s) but these answered: {ids:?}");
    }
    Ok(nodes)
}

/// Sends the world model as segments and waits until every node has
/// acknowledged it with the right checksum. Retries a few times.
pub fn load_scene(conn: &mut Connection, nodes: usize, job: u16, world: &[u8], timeout: Duration) -> Result<()> {
    let checksum = protocol::checksum(world);
    let mut last_err = anyhow!("no attempt");
    for _attempt in 0..3 {
        conn.drain();
        conn.send(&Message::SceneBegin { job, len: world.len() as u32, checksum })?;
        for (i, chunk) in world.chunks(SEGMENT_BYTES).enumerate() {
            let data = heapless::Vec::from_slice(chunk).map_err(|_| anyhow!("segment too large"))?;
            conn.send(&Message::SceneSegment { job, offset: (i * SEGMENT_BYTES) as u32, data })?;
        }
        let deadline = Instant::now() + timeout;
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
                Some(Incoming::Message(Message::SceneAck { node, job: j, checksum: c })) if j == job => {
                    if c != checksum {
                        break anyhow!("node {node} acknowledged checksum {c:08x}, expected {checksum:08x}");
                    }
                    if let Some(a) = acked.get_mut(node as usize) {
                        *a = true;
                    }
                }
                Some(Incoming::Message(Message::Error { node, code })) => match code {
                    // A damaged segment: send the whole model again.
                    ErrorCode::SceneChecksum | ErrorCode::SceneInvalid => break anyhow!("node {node} rejected the scene: {code:?}"),
                    other => bail!("node {node} refused the scene: {other:?}"),
                },
                Some(Incoming::Closed(why)) => bail!("while sending the scene: {why}"),
                Some(_) => {}
            }
        };
    }
    Err(last_err)
}

/// Asks every node for its counters.
pub fn report(conn: &mut Connection, nodes: usize, timeout: Duration) -> Result<Vec<NodeStats>> {
    conn.send(&Message::Report)?;
    let deadline = Instant::now() + timeout;
    let mut stats: Vec<Option<NodeStats>> = vec![None; nodes];
    while stats.iter().any(Option::is_none) {
        match conn.recv_until(deadline) {
            None => bail!("not every node reported its counters within {timeout:?}"),
            Some(Incoming::Message(Message::NodeStats(s))) => {
                if let Some(slot) = stats.get_mut(s.node as usize) {
                    *slot = Some(s);
                }
            }
            Some(Incoming::Closed(why)) => bail!("while collecting counters: {why}"),
            Some(_) => {}
        }
    }
    Ok(stats.into_iter().flatten().collect())
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Order {
    /// Pseudo-random, so a partial picture is already useful early.
    Random,
    Raster,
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
    pub node: u16,
    pub pixels: u32,
    pub start: u64,
    pub elapsed: u32,
    pub ticks: u32,
}

pub struct RenderOutcome {
    pub rgb: Vec<u8>,
    pub records: Vec<PatchRecord>,
    pub wall: Duration,
    pub duplicates: u32,
    /// Most patches out at once: never more than the credits.
    pub max_outstanding: usize,
    /// Requests bounced with `NoRoom` (none while the credits are right).
    pub refused: u32,
}

pub struct RenderJob {
    pub job: u16,
    pub width: u16,
    pub height: u16,
    pub patch: u8,
    pub order: Order,
    pub seed: u64,
    /// Give up when nothing comes back for this long.
    pub stall_timeout: Duration,
}

/// `sendPatches` + `loadBalance`: every node's slots are filled at first
/// (2 per node with the throughput buffer), then one patch goes out for
/// each one that comes back. `on_patch` sees the picture as it grows.
pub fn render(conn: &mut Connection, chain: &[NodeInfo], job: &RenderJob, mut on_patch: impl FnMut(&[u8], usize, usize)) -> Result<RenderOutcome> {
    let list = patches(job.width, job.height, job.patch, job.order, job.seed);
    let (w, h) = (job.width as usize, job.height as usize);
    let mut rgb = vec![0u8; w * h * 3];
    let mut done = vec![false; list.len()];
    let mut pending: VecDeque<usize> = (0..list.len()).collect();
    let mut credits: usize = chain.iter().map(|n| n.slots.max(1) as usize).sum();
    let mut records = Vec::with_capacity(list.len());
    let mut duplicates = 0;
    let (mut outstanding, mut max_outstanding, mut refused) = (0usize, 0usize, 0u32);
    let started = Instant::now();
    while records.len() < list.len() {
        while credits > 0 {
            let Some(i) = pending.pop_front() else { break };
            let (x, y, pw, ph) = list[i];
            conn.send(&Message::Render(Patch { job: job.job, patch: i as u32, x, y, w: pw, h: ph }))?;
            credits -= 1;
            outstanding += 1;
            max_outstanding = max_outstanding.max(outstanding);
        }
        let item = conn.recv_until(Instant::now() + job.stall_timeout).ok_or_else(|| {
            anyhow!("no result for {:?} with {} patch(es) outstanding: the chain has stopped answering", job.stall_timeout, list.len() - records.len() - pending.len())
        })?;
        match item {
            Incoming::Message(Message::Pixels(px)) if px.job == job.job => {
                let i = px.patch as usize;
                let Some(&(x, y, pw, ph)) = list.get(i) else { bail!("node {} returned unknown patch {i}", px.node) };
                credits += 1;
                outstanding = outstanding.saturating_sub(1);
                if done[i] {
                    duplicates += 1;
                    continue;
                }
                place(&mut rgb, w, &px, (x, y, pw, ph)).with_context(|| format!("patch {i} from node {}", px.node))?;
                done[i] = true;
                records.push(PatchRecord { patch: px.patch, node: px.node, pixels: pw as u32 * ph as u32, start: px.start, elapsed: px.elapsed, ticks: px.ticks });
                on_patch(&rgb, records.len(), list.len());
            }
            Incoming::Message(Message::Error { code: ErrorCode::NoRoom { patch }, .. }) => {
                credits += 1;
                outstanding = outstanding.saturating_sub(1);
                refused += 1;
                if !done.get(patch as usize).copied().unwrap_or(true) {
                    pending.push_front(patch as usize);
                }
            }
            Incoming::Message(Message::Error { node, code }) => bail!("node {node} reported {code:?} during the render"),
            Incoming::Closed(why) => bail!("during the render: {why}"),
            _ => {}
        }
    }
    Ok(RenderOutcome { rgb, records, wall: started.elapsed(), duplicates, max_outstanding, refused })
}

fn place(rgb: &mut [u8], width: usize, px: &Pixels, (x, y, w, h): (u16, u16, u8, u8)) -> Result<()> {
    let PixelEncoding::Rgb888 = px.encoding;
    let row = w as usize * 3;
    if px.data.len() != row * h as usize {
        bail!("{} bytes of pixels for a {w}x{h} patch", px.data.len());
    }
    for (r, src) in px.data.chunks_exact(row).enumerate() {
        let at = ((y as usize + r) * width + x as usize) * 3;
        rgb[at..at + row].copy_from_slice(src);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{encode, NodeInfo, SceneCapacity, MAX_FRAME};

    /// A connection whose far end replays `frames` and then closes.
    fn replay(frames: &[Vec<u8>]) -> Connection {
        let bytes: Vec<u8> = frames.concat();
        Connection::new(Box::new(std::io::Cursor::new(bytes)), Box::new(std::io::sink()), Box::new(()))
    }

    fn frame(m: &Message) -> Vec<u8> {
        let mut f = [0u8; MAX_FRAME];
        let n = encode(m, &mut f).unwrap();
        f[..n].to_vec()
    }

    fn info(id: u16, protocol: u16) -> Message {
        let capacity = SceneCapacity { bytes: 1, materials: 1, spheres: 1, planes: 1, lights: 1 };
        Message::NodeInfo(NodeInfo { protocol, id, firmware: [0; 3], board: "x".try_into().unwrap(), capacity, formats: 1, slots: 2, tick_hz: 1 })
    }

    #[test]
    fn enumeration_collects_the_count() {
        let mut c = replay(&[frame(&info(1, PROTOCOL_VERSION)), frame(&info(0, PROTOCOL_VERSION)), frame(&Message::EnumerateEnd { nodes: 2 })]);
        let nodes = enumerate(&mut c, Duration::from_secs(2)).unwrap();
        assert_eq!(nodes.iter().map(|n| n.id).collect::<Vec<_>>(), [0, 1]);
    }

    #[test]
    fn enumeration_names_a_node_of_another_protocol_version() {
        let mut c = replay(&[frame(&info(0, PROTOCOL_VERSION)), frame(&info(1, PROTOCOL_VERSION + 1)), frame(&Message::EnumerateEnd { nodes: 2 })]);
        let e = enumerate(&mut c, Duration::from_secs(2)).unwrap_err().to_string();
        assert!(e.contains(&format!("node 1 speaks protocol version {}", PROTOCOL_VERSION + 1)), "{e}");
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
        let mut c = replay(&[frame(&info(0, PROTOCOL_VERSION)), cobs, frame(&Message::EnumerateEnd { nodes: 2 })]);
        let e = enumerate(&mut c, Duration::from_secs(2)).unwrap_err().to_string();
        assert!(e.contains("node 4 speaks protocol version 9"), "{e}");
    }

    #[test]
    fn enumeration_of_a_silent_port_times_out_clearly() {
        let (_chain, r, w) = board_sim::Chain::start(&board_sim::ChainConfig { nodes: 0, ..Default::default() }, crate::link::READ_POLL);
        let mut c = Connection::new(Box::new(r), Box::new(w), Box::new(()));
        let e = enumerate(&mut c, Duration::from_millis(200)).unwrap_err().to_string();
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
    fn random_order_is_a_fixed_shuffle() {
        let a = patches(320, 240, 8, Order::Random, 7);
        assert_eq!(a, patches(320, 240, 8, Order::Random, 7));
        assert_ne!(a, patches(320, 240, 8, Order::Raster, 7));
        // Early patches come from all over the image, not just the top rows.
        let first: Vec<u16> = a.iter().take(40).map(|p| p.1).collect();
        assert!(first.iter().any(|&y| y > 120) && first.iter().any(|&y| y < 120));
    }
}
