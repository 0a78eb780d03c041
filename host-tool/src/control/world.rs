//! The world model goes down the chain in segments; every node stores and
//! forwards them and acknowledges the whole with its checksum.

use crate::link::Incoming;
use crate::transport::Transport;
use anyhow::{anyhow, bail, Result};
use protocol::{ErrorCode, Message, PixelEncoding, World, MAX_WORLD_BYTES, SEGMENT_BYTES};
use std::time::Duration;

/// The world model as the wire carries it.
pub fn world_bytes(world: &World) -> Result<Vec<u8>> {
    let mut buf = vec![0u8; MAX_WORLD_BYTES * 2];
    let len = world
        .to_bytes(&mut buf)
        .map_err(|e| anyhow!("encoding the world model: {e}"))?
        .len();
    buf.truncate(len);
    Ok(buf)
}

/// Sends the world model as segments and waits until every node has
/// acknowledged it with the right checksum. A damaged segment makes a node
/// refuse the model, so it is sent again, up to 32 times (a noisy chain
/// of six damages one load in ten at a bit error rate of 1e-4).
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
    for _attempt in 0..32 {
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
                    // An answer to the last job's requests, still on its way.
                    ErrorCode::TooBig { .. } | ErrorCode::NoRoom { .. } => {}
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
