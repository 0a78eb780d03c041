//! Which chain to talk to, and how: the arguments of `render` and `scan`.

use anyhow::{bail, Result};
use board_sim::ChainConfig;
use clap::Args;
use host_tool::control::LinkTiming;
use host_tool::qemu::{Machine, QemuConfig};
use host_tool::rp2040::{HostLink, Rp2040Config};
use host_tool::Target;
use std::path::PathBuf;
use std::time::Duration;

#[derive(Args)]
pub struct ChainArgs {
    /// Run on N simulated boards (board-sim). The default, with 4, when no port is given.
    #[arg(long, value_name = "N", conflicts_with = "port")]
    pub sim: Option<usize>,
    /// Serial port of the first board, e.g. /dev/ttyACM0.
    #[arg(long, value_name = "DEV", conflicts_with = "qemu")]
    pub port: Option<String>,
    /// The host's spare port, wired to the second board's up spare link
    /// (a Pico's GP8/GP9), so the first board may die too.
    #[arg(long, value_name = "DEV", requires = "port")]
    pub spare_port: Option<String>,
    /// Run the real firmware on N emulated MPS2 boards in QEMU.
    #[arg(long, value_name = "N", conflicts_with_all = ["sim", "rp2040"])]
    pub qemu: Option<usize>,
    /// Run the real Pico firmware on N emulated RP2040s (rp2040js), in lockstep and emulated time.
    #[arg(long, value_name = "N", conflicts_with_all = ["sim", "port"])]
    pub rp2040: Option<usize>,
    /// The RP2040 boot ROM image for --rp2040 (or RAYCHAIN_RP2040_BOOTROM); not shipped with raychain.
    #[arg(long, value_name = "FILE", requires = "rp2040")]
    pub rp2040_bootrom: Option<PathBuf>,
    /// On --rp2040: what the host is plugged into on board 0, its UART0 or
    /// its own USB port (a CDC-ACM serial port).
    #[arg(long, value_enum, default_value_t = HostLink::Uart, requires = "rp2040")]
    pub host_link: HostLink,
    /// The QEMU board: an385 (Cortex-M3, thumbv6m build) or an386 (Cortex-M4F, hard float).
    #[arg(long, value_enum, default_value_t = Machine::An385)]
    pub qemu_machine: Machine,
    /// The firmware build to run on QEMU, e.g. thumbv7m-none-eabi; by default the machine's own.
    #[arg(long, value_name = "TRIPLE")]
    pub qemu_target: Option<String>,
    /// A firmware ELF to run on QEMU instead of building the bundled one.
    #[arg(long, value_name = "ELF")]
    pub firmware: Option<PathBuf>,
    /// Inject a fault into the simulated chain (repeatable): kill:K@T,
    /// cut:A-B@T, noise:P, stall:K@T+D or reboot:K@T; T in seconds (1.5)
    /// or a share of patches returned (40%). On --rp2040, kill:K@T (a
    /// power cut, T in emulated seconds) and noise:P (each byte on every
    /// UART line hit with probability P, at most 0.1: a bit flipped, the
    /// byte missed or a framing error).
    #[arg(long, value_name = "SPEC")]
    pub fault: Vec<board_sim::Fault>,
    /// Wire the spare links (each node also to the node after next, and
    /// on --sim the host to node 1) so a failed node is bypassed. On
    /// --rp2040, the Picos' PIO spare links.
    #[arg(long)]
    pub bypass: bool,
    /// Heartbeat period on quiet links, in milliseconds.
    #[arg(long, value_name = "MS")]
    pub heartbeat_ms: Option<u64>,
    /// A neighbour silent this long (ms) is taken as failed.
    #[arg(long, value_name = "MS")]
    pub timeout_ms: Option<u64>,
    /// Link rate: of the serial port, or of every simulated link.
    #[arg(long, default_value_t = 1_000_000)]
    pub baud: u32,
    /// How fast simulated boards render: rp2040, each pixel taking what
    /// the RP2040 cost model says (so the chain shows what Picos would
    /// do); host, as fast as the PC can.
    #[arg(long, value_enum, default_value_t = SimSpeed::Rp2040)]
    pub sim_speed: SimSpeed,
    /// At host speed, render this many times slower than the host.
    #[arg(long, default_value_t = 1.0, value_name = "K", value_parser = super::parse_slowdown)]
    pub sim_slowdown: f64,
}

/// Boards the thread mode holds: a thread each, with timeouts that hold at
/// this length (measured: 256 render, 500 do not finish counting).
pub const MAX_SIM_NODES: usize = 256;

/// `--sim N`: the thread mode's chain lengths.
pub fn check_sim_nodes(n: usize) -> Result<()> {
    if n == 0 {
        bail!("--sim needs at least one node");
    }
    if n > MAX_SIM_NODES {
        bail!(
            "--sim {n}: the thread mode runs a thread a board and holds {MAX_SIM_NODES} at most; \
             `raychain bench scaling SCENE --nodes {n}` runs longer chains in virtual time"
        );
    }
    Ok(())
}

/// A link rate the UARTs can run ([`firmware::board::BAUD_RANGE`], which
/// the boards' builds check too).
pub fn check_baud(baud: u32) -> Result<()> {
    let range = firmware::board::BAUD_RANGE;
    if !range.contains(&baud) {
        bail!(
            "--baud must be {} to {} (a UART's range), got {baud}",
            range.start(),
            range.end()
        );
    }
    Ok(())
}

/// A neighbour timeout the heartbeats can keep: a busy board routes, and so
/// sends its heartbeats, once half a heartbeat (`Node::route_period`), so
/// one may come up to half a heartbeat late.
pub fn check_timing(t: LinkTiming) -> Result<()> {
    let (hb, to) = (t.heartbeat.as_millis(), t.timeout.as_millis());
    if hb == 0 || to > u16::MAX as u128 {
        bail!("--heartbeat-ms must be at least 1 and --timeout-ms at most 65535 (got {hb} and {to})");
    }
    if to < 2 * hb {
        bail!(
            "--timeout-ms {to} is under two heartbeats (--heartbeat-ms {hb}): a busy board's heartbeat may come \
             half a heartbeat late, and its neighbours would take it for lost"
        );
    }
    Ok(())
}

/// Refuses a fault aimed at a node the chain of `nodes` does not have: it
/// would never strike, and the run would pass for one that survived it.
pub fn check_fault_nodes(faults: &[board_sim::Fault], nodes: usize) -> Result<()> {
    if let Some(k) = faults.iter().filter_map(|f| f.highest_node()).find(|&k| k >= nodes) {
        bail!(
            "--fault names node {k}, but the chain's nodes are 0 to {}",
            nodes.saturating_sub(1)
        );
    }
    Ok(())
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SimSpeed {
    Rp2040,
    Host,
}

impl ChainArgs {
    pub fn timing(&self) -> Option<LinkTiming> {
        let d = |ms: Option<u64>, default: Duration| ms.map_or(default, Duration::from_millis);
        (self.heartbeat_ms.is_some() || self.timeout_ms.is_some()).then(|| {
            let base = LinkTiming {
                heartbeat: Duration::from_millis(25),
                timeout: Duration::from_millis(250),
            };
            LinkTiming {
                heartbeat: d(self.heartbeat_ms, base.heartbeat),
                timeout: d(self.timeout_ms, base.timeout),
            }
        })
    }

    /// The chain to open for `scene` rendered in `number`: a simulated
    /// chain at RP2040 speed has its pixels priced first.
    pub fn target_for(&self, scene: &host_tool::scene::Scene, number: protocol::NumberFormat) -> Result<Target> {
        let mut target = self.target()?;
        if let Target::Sim(cfg) = &mut target {
            if self.sim_speed == SimSpeed::Rp2040 {
                if self.sim_slowdown != 1.0 {
                    bail!("--sim-slowdown paces host-speed boards; give --sim-speed host with it");
                }
                let hz = host_tool::bench::RP2040_HZ;
                cfg.pixel_model = Some(host_tool::bench::price_pixels(scene, number, hz)?.model);
            }
        }
        Ok(target)
    }

    /// Options that only one kind of chain reads, refused on the others
    /// rather than ignored.
    fn check_applies(&self) -> Result<()> {
        let needs = [
            (self.spare_port.is_some(), "--spare-port", self.port.is_some(), "--port"),
            (
                self.rp2040_bootrom.is_some(),
                "--rp2040-bootrom",
                self.rp2040.is_some(),
                "--rp2040",
            ),
            (
                self.host_link != HostLink::Uart,
                "--host-link",
                self.rp2040.is_some(),
                "--rp2040",
            ),
            (
                self.qemu_target.is_some(),
                "--qemu-target",
                self.qemu.is_some(),
                "--qemu",
            ),
            (
                self.qemu_machine != Machine::An385,
                "--qemu-machine",
                self.qemu.is_some(),
                "--qemu",
            ),
            (
                self.firmware.is_some(),
                "--firmware",
                self.qemu.is_some() || self.rp2040.is_some(),
                "--qemu or --rp2040",
            ),
        ];
        for (given, option, chain, needed) in needs {
            if given && !chain {
                bail!("{option} needs {needed}: no other chain reads it");
            }
        }
        Ok(())
    }

    pub fn target(&self) -> Result<Target> {
        self.check_applies()?;
        check_baud(self.baud)?;
        if let Some(t) = self.timing() {
            check_timing(t)?;
        }
        if let Some(n) = self.sim {
            check_sim_nodes(n)?;
        }
        let only_sim = |what: &str| format!("{what} needs --sim (or --rp2040 for kill and noise faults and --bypass)");
        let on_picos =
            |f: &board_sim::Fault| matches!(f, board_sim::Fault::Kill { .. } | board_sim::Fault::Noise { .. });
        if let Some(nodes) = self.rp2040 {
            if !self.fault.iter().all(on_picos) {
                bail!("{}", only_sim("faults other than kill and noise"));
            }
            let too_noisy = self.fault.iter().find_map(|f| match *f {
                board_sim::Fault::Noise { p } if p > host_tool::rp2040::MAX_NOISE => Some(p),
                _ => None,
            });
            if let Some(p) = too_noisy {
                bail!(
                    "--fault noise:{p}: on --rp2040 at most {} (a byte in ten hit)",
                    host_tool::rp2040::MAX_NOISE
                );
            }
            check_fault_nodes(&self.fault, nodes)?;
            return Ok(Target::Rp2040(Rp2040Config {
                bootrom: self.rp2040_bootrom.clone(),
                firmware: self.firmware.clone(),
                faults: self.fault.clone(),
                baud: self.baud,
                host_link: self.host_link,
                bypass: self.bypass,
                ..Rp2040Config::new(nodes)
            }));
        }
        if self.sim.is_none() && (!self.fault.is_empty() || self.bypass) {
            bail!("{}", only_sim("--fault and --bypass"));
        }
        if let Some(nodes) = self.qemu {
            let mut cfg = QemuConfig::new(nodes, self.qemu_machine);
            if let Some(t) = &self.qemu_target {
                cfg.target = t.clone();
            }
            cfg.firmware = self.firmware.clone();
            return Ok(Target::Qemu(cfg));
        }
        Ok(match &self.port {
            Some(path) => Target::Serial {
                path: path.clone(),
                baud: self.baud,
                spare: self.spare_port.clone(),
            },
            None => {
                let nodes = self.sim.unwrap_or_else(|| {
                    eprintln!("no --port given: using 4 simulated boards");
                    4
                });
                check_fault_nodes(&self.fault, nodes)?;
                Target::Sim(ChainConfig {
                    nodes,
                    baud: self.baud,
                    slowdown: self.sim_slowdown,
                    bypass: self.bypass,
                    faults: self.fault.clone(),
                    ..ChainConfig::default()
                })
            }
        })
    }
}
