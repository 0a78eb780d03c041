//! raychain's host side: the paper's control/display role on a PC.
//!
//! [`connect`] opens a chain (simulated, emulated in QEMU, or real boards on
//! a serial port), [`run_render`] drives one render end to end and gathers
//! its figures.

pub mod boards;
pub mod control;
pub mod cost;
pub mod fit;
pub mod link;
pub mod output;
pub mod processes;
pub mod qemu;
pub mod quality;
pub mod rp2040;
pub mod scene;
pub mod tools;
pub mod transport;

/// Where they stood before the tools had a module of their own.
pub use tools::{bench, chart, sizes};

use anyhow::{bail, Context, Result};
use board_sim::{Chain, ChainConfig};
use control::{LinkTiming, RenderJob, Schedule};
use link::{Connection, READ_POLL};
use output::{LinkFigures, NodeFigures, PerPixel, Stats};
use protocol::{NodeInfo, NumberFormat};
use scene::Scene;
use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::Duration;

/// Where the chain is.
#[derive(Debug, Clone)]
pub enum Target {
    Sim(ChainConfig),
    /// Board 0's port, and the host's spare port to board 1 if wired.
    Serial {
        path: String,
        baud: u32,
        spare: Option<String>,
    },
    Qemu(qemu::QemuConfig),
    Rp2040(rp2040::Rp2040Config),
}

impl Target {
    /// What the chain stands for, as the end of a render says it.
    pub fn stands_for(&self) -> String {
        match self {
            Target::Sim(c) if c.pixel_model.is_some() => {
                format!(
                    "{} × rp2040 at {} baud (simulated, paced by the RP2040 cost model)",
                    c.nodes, c.baud
                )
            }
            Target::Sim(c) if c.slowdown > 1.0 => format!(
                "{} simulated boards at 1/{} of host speed, {} baud",
                c.nodes, c.slowdown, c.baud
            ),
            Target::Sim(c) => format!("{} simulated boards at host speed, {} baud", c.nodes, c.baud),
            Target::Serial { path, baud, spare } => match spare {
                Some(spare) => format!("the boards on {path} (and {spare} to board 1) at {baud} baud"),
                None => format!("the boards on {path} at {baud} baud"),
            },
            Target::Qemu(c) => format!("{} × {:?} in QEMU ({})", c.nodes, c.machine, c.target),
            Target::Rp2040(c) => format!(
                "{} × rp2040 at {} baud{}{} (emulated, rp2040js)",
                c.nodes,
                c.baud,
                if c.host_link == rp2040::HostLink::Usb {
                    ", the host on board 0's USB"
                } else {
                    ""
                },
                if c.bypass { ", PIO spare links" } else { "" }
            ),
        }
    }
}

/// What a node's clock ticks stand for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Ticks {
    /// Time only.
    Time,
    /// Instructions: under QEMU `-icount shift=0` a virtual second is 1e9 of them.
    Instructions { per_second: f64 },
    /// Cycles of the chip: an emulated RP2040's timer runs at 1 MHz of a 125 MHz core.
    Cycles { hz: f64 },
}

impl Ticks {
    /// Units of work (instructions or cycles) a second of node time, where counted.
    pub fn work_per_second(self) -> Option<f64> {
        match self {
            Ticks::Time => None,
            Ticks::Instructions { per_second } => Some(per_second),
            Ticks::Cycles { hz } => Some(hz),
        }
    }
}

/// An open chain and what is known about its clocks.
pub struct Connected {
    pub conn: Box<dyn transport::Transport>,
    pub ticks: Ticks,
    /// The simulated chain, for injecting faults (dropped after `conn`).
    pub sim: Option<Arc<Chain>>,
    /// The QEMU boards, when the chain is emulated (dropped after `conn`).
    pub qemu: Option<qemu::QemuChain>,
    /// Where `conn` keeps wall time: its epoch, to place the sim's faults on its clock.
    pub wall_epoch: Option<std::time::Instant>,
    /// Link timing that suits this kind of chain.
    pub timing: LinkTiming,
    /// The links' rate: what round-trip credits and patch cuts plan for.
    pub baud: u32,
}

impl Connected {
    fn wall(conn: Connection, timing: LinkTiming, baud: u32) -> Connected {
        Connected {
            wall_epoch: Some(conn.epoch()),
            conn: Box::new(conn),
            ticks: Ticks::Time,
            sim: None,
            qemu: None,
            timing,
            baud,
        }
    }

    /// Whether times are emulated (the host runs in lockstep with the chain).
    pub fn emulated(&self) -> bool {
        self.wall_epoch.is_none()
    }
}

pub fn connect(target: &Target) -> Result<Connected> {
    let sim_timing = LinkTiming {
        heartbeat: Duration::from_millis(25),
        timeout: Duration::from_millis(250),
    };
    match target {
        Target::Sim(cfg) => {
            if cfg.nodes == 0 {
                bail!("--sim needs at least one node");
            }
            let (chain, links) = Chain::start(cfg, READ_POLL);
            let halves =
                |(r, w): (board_sim::HostReader, board_sim::HostWriter)| -> link::Halves { (Box::new(r), Box::new(w)) };
            let conn = Connection::new(halves(links.primary), links.spare.map(halves), Box::new(()));
            Ok(Connected {
                sim: Some(Arc::new(chain)),
                ..Connected::wall(conn, sim_timing, cfg.baud)
            })
        }
        Target::Serial { path, baud, spare } => {
            let open = |path: &str| -> Result<link::Halves> {
                let port = serialport::new(path, *baud)
                    .timeout(READ_POLL)
                    .open()
                    .with_context(|| format!("opening serial port {path} at {baud} baud"))?;
                let writer = port
                    .try_clone()
                    .with_context(|| format!("cloning serial port {path}"))?;
                Ok((Box::new(port), Box::new(writer)))
            };
            let primary = open(path)?;
            let spare = spare.as_deref().map(open).transpose()?;
            let conn = Connection::new(primary, spare, Box::new(()));
            // Real boards may spend long on one pixel of a heavy scene.
            let timing = LinkTiming {
                heartbeat: Duration::from_millis(100),
                timeout: Duration::from_secs(2),
            };
            Ok(Connected::wall(conn, timing, *baud))
        }
        Target::Qemu(cfg) => {
            let (chain, stream) = qemu::QemuChain::start(cfg)?;
            stream.set_read_timeout(Some(READ_POLL))?;
            let writer = stream.try_clone()?;
            let conn = Connection::new((Box::new(stream), Box::new(writer)), None, Box::new(()));
            // Board clocks run in virtual time, slower than real time when busy.
            let timing = LinkTiming {
                heartbeat: Duration::from_millis(50),
                timeout: Duration::from_secs(2),
            };
            Ok(Connected {
                ticks: Ticks::Instructions { per_second: 1e9 },
                qemu: Some(chain),
                // QEMU's UARTs are not paced: plan for the rate the boards are built for.
                ..Connected::wall(conn, timing, 1_000_000)
            })
        }
        Target::Rp2040(cfg) => {
            let chain = rp2040::Rp2040Chain::start(cfg)?;
            Ok(Connected {
                conn: Box::new(transport::Stepped::new(chain, cfg.faults.clone())),
                ticks: Ticks::Cycles { hz: rp2040::CPU_HZ },
                sim: None,
                qemu: None,
                wall_epoch: None,
                timing: rp2040::TIMING,
                baud: cfg.baud,
            })
        }
    }
}

/// Timeouts the host applies; every wait is bounded.
#[derive(Debug, Clone)]
pub struct Timeouts {
    pub enumerate: Duration,
    pub scene: Duration,
    /// Give up when nothing at all comes back for this long.
    pub stall: Duration,
    /// An outstanding patch older than this (or 4x the slowest seen) is
    /// audited; `None` takes twice the neighbour timeout.
    pub patch: Option<Duration>,
}

impl Default for Timeouts {
    fn default() -> Self {
        Timeouts {
            enumerate: Duration::from_secs(3),
            scene: Duration::from_secs(5),
            stall: Duration::from_secs(20),
            patch: None,
        }
    }
}

pub struct RenderSettings {
    /// How the work is handed out and the pixels come back.
    pub schedule: Schedule,
    pub timeouts: Timeouts,
    /// Overrides the chain kind's heartbeat period and neighbour timeout.
    pub timing: Option<LinkTiming>,
    /// The arithmetic; `None` picks the cheapest that meets `target`.
    pub number: Option<NumberFormat>,
    /// Largest predicted error, as a share of the scene's smallest feature.
    pub target: f64,
}

impl Default for RenderSettings {
    fn default() -> Self {
        RenderSettings {
            schedule: Schedule::default(),
            timeouts: Timeouts::default(),
            timing: None,
            number: Some(NumberFormat::F32),
            target: fit::DEFAULT_TARGET,
        }
    }
}

pub struct Rendered {
    pub rgb: Vec<u8>,
    /// The world model as sent, fitted to `number`.
    pub world: protocol::World,
    /// Every patch as it came back, in order.
    pub records: Vec<control::PatchRecord>,
    /// The patches as cut; a record's `patch` indexes this.
    pub patches: Vec<control::Rect>,
    pub max_outstanding: usize,
    pub refused: u32,
    pub width: u16,
    pub height: u16,
    pub chain: Vec<NodeInfo>,
    pub stats: Stats,
}

/// Enumerates, checks the scene against the nodes' capacity, sends it and
/// renders it. `on_patch` is given the growing picture after every patch.
pub fn run_render(
    c: &mut Connected,
    scene: &Scene,
    settings: &RenderSettings,
    mut on_patch: impl FnMut(&[u8], usize, usize),
) -> Result<Rendered> {
    let schedule = &settings.schedule;
    schedule.check()?;
    // Refuse an unrenderable scene before touching the chain.
    scene.number_format(settings.number, settings.target, false)?;
    let timing = settings.timing.unwrap_or(c.timing);
    c.conn.keep_alive(timing.heartbeat);
    let chain = control::enumerate(
        c.conn.as_mut(),
        timing,
        schedule.credits.asked_slots(schedule.slots),
        settings.timeouts.enumerate,
    )
    .with_context(|| format!("counting the chain, links at {} baud", c.baud))?;
    // The cheapest format is the slowest node's: f32 only if every node has an FPU.
    let number = scene.number_format(settings.number, settings.target, chain.iter().all(|n| n.hard_float))?;
    for n in &chain {
        if n.formats & number.bit() == 0 {
            bail!("node {} ({}) cannot render {number:?}", n.id, n.board);
        }
        scene.check_capacity(&n.capacity, &format!("node {} ({})", n.id, n.board))?;
    }
    let world = scene.world(number)?;
    let bytes = control::world_bytes(&world)?;
    let smallest = chain.iter().map(|n| n.capacity.bytes).min().unwrap_or(0);
    if bytes.len() > smallest as usize {
        bail!("{}: the world model takes {} bytes, but the nodes hold at most {smallest} (capacity reported at enumeration); nothing was sent", scene.path.display(), bytes.len());
    }
    // Real boards keep their state between runs: a new job id tells this
    // run's replies from an earlier one's. An emulated chain starts afresh,
    // and a fixed id keeps its frames, and so its timing, the same each run.
    let job = if c.emulated() {
        1
    } else {
        (std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(1, |d| d.as_millis())
            % 65_000) as u16
            + 1
    };
    control::load_scene(
        c.conn.as_mut(),
        chain.len(),
        job,
        &bytes,
        schedule.encoding,
        settings.timeouts.scene,
    )?;
    let render_job = RenderJob {
        job,
        world: &world,
        schedule,
        baud: c.baud,
        timing,
        patch_deadline: settings.timeouts.patch.unwrap_or(timing.timeout * 2),
        stall_timeout: settings.timeouts.stall,
    };
    let sim = c.sim.clone();
    if let Some(s) = &sim {
        s.arm();
    }
    c.conn.arm();
    let outcome = control::render(c.conn.as_mut(), &chain, &render_job, |rgb, done, total| {
        on_patch(rgb, done, total);
        if let Some(s) = &sim {
            s.progress(done as f64 / total as f64);
        }
    })?;
    let node_stats = control::report(
        c.conn.as_mut(),
        &outcome.reachable,
        settings.timeouts.scene.min(timing.timeout * 4),
    )?;
    let stats = figures(c, &chain, &outcome, &node_stats);
    Ok(Rendered {
        world: world.clone(),
        records: outcome.records.clone(),
        patches: outcome.patches.clone(),
        max_outstanding: outcome.max_outstanding,
        refused: outcome.refused,
        rgb: outcome.rgb,
        width: world.width,
        height: world.height,
        chain,
        stats,
    })
}

fn figures(
    c: &Connected,
    chain: &[NodeInfo],
    outcome: &control::RenderOutcome,
    node_stats: &[protocol::NodeStats],
) -> Stats {
    let wall_s = outcome.wall.as_secs_f64();
    let mut per_node: BTreeMap<u16, Vec<&control::PatchRecord>> = BTreeMap::new();
    for r in &outcome.records {
        if let Some(n) = r.node {
            per_node.entry(n).or_default().push(r);
        }
    }
    let nodes: Vec<NodeFigures> = chain
        .iter()
        .map(|info| {
            let recs = per_node.remove(&info.id).unwrap_or_default();

            let hz = info.tick_hz.max(1) as f64;
            let ticks: u64 = recs.iter().map(|r| r.ticks as u64).sum();
            let pixels: u64 = recs.iter().map(|r| r.pixels as u64).sum();
            // Starved time: from queuing one result to starting the next
            // patch (records are in each node's order: its results go up in turn).
            let gaps: u64 = recs.iter().skip(1).map(|r| r.idle as u64).sum();
            let span = recs.iter().map(|r| r.elapsed as u64).sum::<u64>() + gaps;
            let ns = node_stats.iter().find(|s| s.node == info.id);
            NodeFigures {
                id: info.id,
                board: info.board.to_string(),
                patches: recs.len() as u32,
                pixels,
                // In the node's own clock: QEMU's virtual time is not wall time.
                busy: ns
                    .filter(|s| s.elapsed_ticks > 0)
                    .map_or(0.0, |s| (s.busy_ticks as f64 / s.elapsed_ticks as f64).min(1.0)),
                idle: if span > 0 {
                    (gaps as f64 / span as f64).min(1.0)
                } else {
                    0.0
                },
                cost: PerPixel::of(c.ticks, ticks as f64 / hz, pixels),
                lost: !outcome.reachable.contains(&info.id),
                spans: spans(&recs, info.id, &outcome.faults),
            }
        })
        .collect();
    let host = c.conn.counts();
    let mut links = vec![LinkFigures {
        from: "host".into(),
        to: "node0".into(),
        bytes_down: host.bytes_tx,
        bytes_up: host.bytes_rx,
        frames_dropped: host.frames_dropped
            + node_stats
                .iter()
                .find(|s| s.node == 0)
                .map_or(0, |s| s.up.frames_dropped as u64),
    }];
    for pair in node_stats.windows(2).filter(|p| p[1].node == p[0].node + 1) {
        links.push(LinkFigures {
            from: format!("node{}", pair[0].node),
            to: format!("node{}", pair[1].node),
            bytes_down: pair[0].down.bytes_tx as u64,
            bytes_up: pair[0].down.bytes_rx as u64,
            frames_dropped: (pair[0].down.frames_dropped + pair[1].up.frames_dropped) as u64,
        });
    }
    let pixels = outcome.records.iter().map(|r| r.pixels as u64).sum();
    let hz = |node: u16| {
        chain
            .iter()
            .find(|n| n.id == node)
            .map_or(1.0, |n| n.tick_hz.max(1) as f64)
    };
    let seconds: f64 = outcome
        .records
        .iter()
        .filter_map(|r| r.node.map(|n| r.ticks as f64 / hz(n)))
        .sum();
    let mut faults = outcome.faults.clone();
    faults.frames_dropped = c.conn.frames_dropped()
        + node_stats
            .iter()
            .map(|s| (s.up.frames_dropped + s.down.frames_dropped) as u64)
            .sum::<u64>();
    let mut fired = c.conn.fired();
    if let (Some(sim), Some(epoch)) = (&c.sim, c.wall_epoch) {
        fired.extend(sim.fired().into_iter().map(|(fault, at)| transport::Fired {
            fault,
            at: at.saturating_duration_since(epoch),
        }));
    }
    faults.detect_ms = detect_ms(&fired, outcome.started, &faults.detections);
    Stats {
        wall_s,
        pixels,
        pixels_per_s: if wall_s > 0.0 { pixels as f64 / wall_s } else { 0.0 },
        patches: outcome.records.len(),
        cost: PerPixel::of(c.ticks, seconds, pixels),
        clock: if c.emulated() { "emulated" } else { "wall" },
        nodes,
        links,
        faults,
    }
}

/// Worst delay from an injected fault to the detection of a node it took out.
fn detect_ms(fired: &[transport::Fired], started: Duration, detections: &[(u16, Duration)]) -> Option<f64> {
    use board_sim::Fault;
    detections
        .iter()
        .filter_map(|&(node, found)| {
            let found = started + found;
            let n = node as usize;
            fired
                .iter()
                .filter(|f| {
                    f.at <= found
                        && match f.fault {
                            Fault::Kill { node, .. } | Fault::Stall { node, .. } => node == n,
                            Fault::Cut { a, b, .. } | Fault::Burst { a, b, .. } => a == n || b == n,
                            Fault::Reboot { node, .. } => node == n,
                            Fault::Noise { .. } => false,
                        }
                })
                .map(|f| (found - f.at).as_secs_f64() * 1000.0)
                .reduce(f64::min)
        })
        .reduce(f64::max)
}

/// When `node`'s results came back: one span, or one before it was lost
/// and one after it rejoined.
fn spans(recs: &[&control::PatchRecord], node: u16, faults: &control::FaultFigures) -> Vec<(f64, f64)> {
    let times: Vec<f64> = recs.iter().map(|r| r.received.as_secs_f64()).collect();
    let cuts = faults.rejoined.iter().filter(|(n, _)| *n == node).map(|&(_, at)| at);
    let mut out = Vec::new();
    let mut from = f64::NEG_INFINITY;
    for to in cuts.chain([f64::INFINITY]) {
        let part: Vec<f64> = times.iter().copied().filter(|&t| t > from && t <= to).collect();
        if let (Some(a), Some(b)) = (part.first(), part.last()) {
            out.push((*a, *b));
        }
        from = to;
    }
    out
}
