//! The host link's throughput on the real Pico image, over its UART0 and
//! over its own USB port: down, a scene loaded again and again (segments
//! of up to a kilobyte, each acknowledged); up, the Pico asked for its
//! counters (`Report`) as fast as it answers, a few requests always
//! outstanding. Everything between the host's link layer and the node's is
//! the real thing, so the figures are what the firmware moves, not what
//! the wire could.

use crate::control::{enumerate, load_scene, world_bytes};
use crate::link::Incoming;
use crate::rp2040::{HostLink, Rp2040Config};
use crate::scene::Scene;
use crate::{connect, Target, Timeouts};
use anyhow::{bail, Result};
use protocol::{Message, NumberFormat, PixelEncoding};
use serde::Serialize;
use std::time::Duration;

/// One host link's figures, in emulated time; bytes are on the host link,
/// framing and acknowledgements included.
#[derive(Debug, Clone, Serialize)]
pub struct LinkThroughput {
    pub link: &'static str,
    /// Scene loads, each acknowledged by the Pico with its checksum.
    pub loads: usize,
    pub load_s: f64,
    pub down_bytes: u64,
    pub down_bytes_per_s: f64,
    pub replies: usize,
    pub reply_s: f64,
    pub up_bytes: u64,
    pub up_bytes_per_s: f64,
    pub replies_per_s: f64,
}

/// Requests kept outstanding: enough to keep both ways busy.
const AHEAD: usize = 8;
/// A Pico that says nothing for this long has stopped answering.
const SILENCE: Duration = Duration::from_secs(1);

/// Loads `scene` on one Pico on `link` `loads` times, then asks it for
/// `replies` reports; each timed from its first message to its last answer.
pub fn measure(
    pico: &Rp2040Config,
    link: HostLink,
    scene: &Scene,
    loads: usize,
    replies: usize,
) -> Result<LinkThroughput> {
    let world = world_bytes(&scene.world(NumberFormat::F32)?)?;
    let mut c = connect(&Target::Rp2040(Rp2040Config {
        nodes: 1,
        host_link: link,
        ..pico.clone()
    }))?;
    let conn = c.conn.as_mut();
    enumerate(conn, c.timing, 2, Timeouts::default().enumerate)?;
    let (before, started) = (conn.counts(), conn.now());
    for job in 1..=loads {
        load_scene(conn, 1, job as u16, &world, PixelEncoding::Rgb888, SILENCE)?;
    }
    let load_s = (conn.now() - started).as_secs_f64();
    let down_bytes = conn.counts().bytes_tx - before.bytes_tx;
    let (before, started) = (conn.counts(), conn.now());
    let (mut asked, mut answered) = (0, 0);
    while answered < replies {
        while asked < replies && asked - answered < AHEAD {
            conn.send(&Message::Report)?;
            asked += 1;
        }
        match conn.recv_until(conn.now() + SILENCE) {
            Some(Incoming::Message(Message::NodeStats(_))) => answered += 1,
            Some(Incoming::Closed(why)) => bail!("the chain closed after {answered} of {replies} reports: {why}"),
            None => bail!("the Pico stopped answering after {answered} of {replies} reports"),
            Some(_) => {}
        }
    }
    let reply_s = (conn.now() - started).as_secs_f64();
    let up_bytes = conn.counts().bytes_rx - before.bytes_rx;
    Ok(LinkThroughput {
        link: link.name(),
        loads,
        load_s,
        down_bytes,
        down_bytes_per_s: down_bytes as f64 / load_s,
        replies,
        reply_s,
        up_bytes,
        up_bytes_per_s: up_bytes as f64 / reply_s,
        replies_per_s: replies as f64 / reply_s,
    })
}
