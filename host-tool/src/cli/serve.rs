//! `raychain serve`: a simulated chain behind a pseudo-terminal, to try the
//! serial path without boards.

use anyhow::{Context, Result};
use board_sim::ChainConfig;
use clap::Args;
use host_tool::out;
use std::time::Duration;

#[derive(Args)]
pub struct ServeArgs {
    /// Simulated boards behind the port.
    #[arg(long, default_value_t = 4)]
    sim: usize,
    /// Rate of every simulated link.
    #[arg(long, default_value_t = 1_000_000)]
    baud: u32,
    /// Wire the spare links, and serve the host's spare to node 1 on a
    /// second port (for `render --port A --spare-port B`).
    #[arg(long)]
    bypass: bool,
}

pub fn run(args: ServeArgs) -> Result<()> {
    super::chain::check_sim_nodes(args.sim)?;
    super::chain::check_baud(args.baud)?;
    let cfg = ChainConfig {
        nodes: args.sim,
        baud: args.baud,
        bypass: args.bypass,
        ..ChainConfig::default()
    };
    let served = board_sim::pty::serve_pty(&cfg).context("opening a pseudo-terminal")?;
    out!("{}", served.path());
    if let Some(spare) = served.spare_path() {
        out!("{spare}");
        eprintln!("the host's spare port to node 1: {spare}");
    }
    eprintln!(
        "serving {} simulated board(s) on {}; Ctrl-C stops",
        args.sim,
        served.path()
    );
    use std::io::Write as _;
    std::io::stdout().flush()?;
    loop {
        std::thread::sleep(Duration::from_secs(3600));
    }
}
