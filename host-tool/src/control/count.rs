//! The paper's count: `Enumerate` goes down the chain, every node takes the
//! count as its id and passes it on incremented, and the last one turns it
//! around with `EnumerateEnd`.

use super::LinkTiming;
use crate::link::Incoming;
use crate::transport::Transport;
use anyhow::{anyhow, bail, Result};
use protocol::{Message, NodeInfo, PROTOCOL_VERSION};
use std::time::Duration;

/// Counts the chain. Tries again if the count comes back garbled; if
/// nobody ever answers, says what the port did hear.
pub fn enumerate(conn: &mut dyn Transport, timing: LinkTiming, slots: u8, timeout: Duration) -> Result<Vec<NodeInfo>> {
    let (started, before) = (conn.now(), conn.counts());
    let mut last = anyhow!("no attempt");
    for _ in 0..4 {
        match enumerate_once(conn, timing, slots, timeout) {
            Ok(nodes) => return Ok(nodes),
            Err(e) if e.downcast_ref::<Refusal>().is_some() => return Err(e),
            Err(e) => last = e,
        }
    }
    if last.downcast_ref::<NoAnswer>().is_none() {
        return Err(last);
    }
    let (c, waited) = (conn.counts(), conn.now().saturating_sub(started));
    let (bytes, frames) = (c.bytes_rx - before.bytes_rx, c.frames_rx - before.frames_rx);
    let waited = format!("{:.1} s", waited.as_secs_f64());
    bail!(if bytes == 0 {
        format!("nothing heard from the chain in {waited} of counting: is it connected and powered?")
    } else if frames == 0 && c.nonzero_rx == before.nonzero_rx {
        format!(
            "heard {bytes} bytes in {waited}, every one 0x00, and no frame: \
             a line held low (a board in reset or unpowered, or its TX not wired)"
        )
    } else if frames == 0 {
        format!("heard {bytes} bytes in {waited} but no valid frame: is the baud rate right?")
    } else {
        format!(
            "heard {frames} valid frame(s) in {waited} but no answer to the count: \
             is the first board running raychain's firmware?"
        )
    })
}

/// Nobody answered one count.
#[derive(Debug)]
struct NoAnswer;
impl std::fmt::Display for NoAnswer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("no node answered the count")
    }
}
impl std::error::Error for NoAnswer {}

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
                    return Err(NoAnswer.into());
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

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{encode, SceneCapacity, MAX_FRAME};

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

    /// Node 0's data frame number `seq`.
    fn frame(seq: u8, m: &Message) -> Vec<u8> {
        let mut f = [0u8; MAX_FRAME];
        let trailer = protocol::Trailer {
            flags: protocol::arq::flag::DATA,
            seq,
            ack: 0,
        };
        let n = encode(m, trailer, &mut f).unwrap();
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

    /// Enumerates whatever `frames` replay, as the host does for real.
    fn enumerate_replayed(frames: &[Vec<u8>], timeout: Duration) -> Result<Vec<NodeInfo>> {
        enumerate(&mut replay(frames), TIMING, 2, timeout)
    }

    #[test]
    fn enumeration_collects_the_count() {
        let nodes = enumerate_replayed(
            &[
                frame(0, &info(1, PROTOCOL_VERSION)),
                frame(1, &info(0, PROTOCOL_VERSION)),
                frame(2, &Message::EnumerateEnd { nodes: 2 }),
            ],
            Duration::from_secs(2),
        )
        .unwrap();
        assert_eq!(nodes.iter().map(|n| n.id).collect::<Vec<_>>(), [0, 1]);
    }

    #[test]
    fn enumeration_names_a_node_of_another_protocol_version() {
        let e = enumerate_replayed(
            &[
                frame(0, &info(0, PROTOCOL_VERSION)),
                frame(1, &info(1, PROTOCOL_VERSION + 1)),
                frame(2, &Message::EnumerateEnd { nodes: 2 }),
            ],
            Duration::from_secs(2),
        )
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
        // In a link-layer data frame, as every version since 5 sends it; not
        // being read, it takes no place in the sequence.
        let payload = [1u8, 9, 4, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff];
        let mut raw = payload.to_vec();
        raw.extend_from_slice(&[protocol::arq::flag::DATA, 1, 1]);
        let crc = protocol::checksum(&raw).to_le_bytes();
        raw.extend_from_slice(&crc);
        // No zero inside, so COBS is one block: length code, bytes, delimiter.
        assert!(!raw.contains(&0));
        let mut cobs = vec![0u8; raw.len() + 2];
        cobs[0] = raw.len() as u8 + 1;
        cobs[1..=raw.len()].copy_from_slice(&raw);
        cobs[raw.len() + 1] = 0;
        let e = enumerate_replayed(
            &[
                frame(0, &info(0, PROTOCOL_VERSION)),
                cobs,
                frame(1, &Message::EnumerateEnd { nodes: 2 }),
            ],
            Duration::from_secs(2),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("node 4 speaks protocol version 9"), "{e}");
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(32))]
        /// Garbage from the port, around real frames, never crashes the
        /// host, and costs it exactly the frames it runs into: node 0's
        /// NodeInfo is found, and the count of one node succeeds, precisely
        /// when the garbage before it is none or ends with a frame
        /// delimiter (a zero byte), where the decoder starts afresh. Garbage
        /// running on into the frame spoils its checksum, so that node is
        /// missing from the count and enumeration fails.
        #[test]
        fn garbage_from_the_port_is_survived(
            junk in proptest::collection::vec(proptest::num::u8::ANY, 0..5000),
            split in 0usize..5000,
            delimited: bool,
        ) {
            let at = split.min(junk.len());
            let mut before = junk[..at].to_vec();
            if let Some(last) = before.last_mut() {
                if delimited {
                    *last = 0;
                } else if *last == 0 {
                    *last = 1;
                }
            }
            let clean = before.last().is_none_or(|&b| b == 0);
            let frames = [
                before,
                frame(0, &info(0, PROTOCOL_VERSION)),
                junk[at..].to_vec(),
                vec![0],
                frame(1, &Message::EnumerateEnd { nodes: 1 }),
            ];
            match enumerate_replayed(&frames, Duration::from_millis(300)) {
                Ok(nodes) => {
                    proptest::prop_assert!(clean, "a NodeInfo with garbage run into it was taken as good");
                    proptest::prop_assert_eq!(nodes.iter().map(|n| n.id).collect::<Vec<_>>(), vec![0]);
                }
                Err(e) => proptest::prop_assert!(!clean, "the clean NodeInfo was lost: {:#}", e),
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
        assert!(e.contains("nothing heard from the chain in"), "{e}");
    }
}
