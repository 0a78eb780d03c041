//! `raychain scan`: the chain counted, node by node.

use super::chain::ChainArgs;
use anyhow::{Context, Result};
use host_tool::connect;
use host_tool::out;

pub fn run(args: ChainArgs) -> Result<()> {
    let mut connected = connect(&args.target()?)?;
    let timing = args.timing().unwrap_or(connected.timing);
    // Node 0 takes a host silent for its timeout as lost, even mid-count.
    connected.conn.keep_alive(timing.heartbeat);
    let nodes = host_tool::control::enumerate(
        connected.conn.as_mut(),
        timing,
        2,
        host_tool::Timeouts::default().enumerate,
    )
    .with_context(|| format!("counting the chain, links at {} baud", args.baud))?;
    out!("{} node(s)", nodes.len());
    out!(
        "{:>4} {:>12} {:>8} {:>8} {:>5} {:>9}  capacity",
        "id",
        "board",
        "firmware",
        "protocol",
        "slots",
        "tick Hz"
    );
    for n in &nodes {
        let c = &n.capacity;
        out!(
            "{:>4} {:>12} {:>8} {:>8} {:>5} {:>9}  {} bytes, {} materials, {} spheres, {} planes, {} lights",
            n.id,
            n.board,
            format!("{}.{}.{}", n.firmware[0], n.firmware[1], n.firmware[2]),
            n.protocol,
            n.slots,
            n.tick_hz,
            c.bytes,
            c.materials,
            c.spheres,
            c.planes,
            c.lights
        );
    }
    Ok(())
}
