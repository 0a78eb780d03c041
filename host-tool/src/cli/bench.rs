//! `raychain bench …`: benchmarks in virtual time, the cost model's
//! calibration, and the virtual chain checked against the emulated one.

use super::schedule::ScheduleArgs;
use super::{load_sized, parse_size, scenes_or_bundled, write_json, Number};
use anyhow::{bail, Result};
use clap::{Args, Subcommand};
use host_tool::control::Schedule;
use host_tool::out;
use host_tool::qemu::{Machine, QemuConfig};
use host_tool::rp2040::Rp2040Config;
use host_tool::scene::Scene;
use host_tool::Target;
use std::path::{Path, PathBuf};

#[derive(Subcommand)]
pub enum BenchCommand {
    /// Speedup and efficiency against chain size, with and without the
    /// throughput buffer, on a virtual chain of RP2040-class boards.
    Scaling(ScalingArgs),
    /// Fit the virtual boards' cost model to the real firmware's cycles per
    /// patch on an emulated RP2040 (or its instructions under QEMU).
    Calibrate(CalibrateArgs),
    /// The paper's unbuffered chain with the host's replies delayed until a
    /// patch's compute time equals the wait for the next request: its
    /// speedup against the paper's (N+1)/2.
    Ratio(RatioArgs),
    /// The virtual chain against the lockstep emulated Pico chain: the same
    /// scene, settings and baud on both; render times and their ratio.
    Chain(ChainCheckArgs),
    /// The host link's throughput on one emulated Pico running the real
    /// image, over its UART0 and over its own USB port.
    HostLink(HostLinkArgs),
    /// Where one virtual render's time went: the host link's use over the
    /// span, each stretch of the chain's work, and what no schedule beats.
    Timeline(super::timeline::TimelineArgs),
}

pub fn run(command: BenchCommand) -> Result<()> {
    match command {
        BenchCommand::Scaling(args) => scaling(args),
        BenchCommand::Calibrate(args) => calibrate(args),
        BenchCommand::Ratio(args) => ratio(args),
        BenchCommand::Chain(args) => chain(args),
        BenchCommand::HostLink(args) => host_link(args),
        BenchCommand::Timeline(args) => super::timeline::run(args),
    }
}

#[derive(Args)]
pub struct HostLinkArgs {
    /// The scene loaded again and again, down the link.
    #[arg(default_value = "scenes/whitted.toml")]
    scene: PathBuf,
    /// Scene loads on each link.
    #[arg(long, default_value_t = 100)]
    loads: usize,
    /// Reports to ask for on each link.
    #[arg(long, default_value_t = 2000)]
    replies: usize,
    #[command(flatten)]
    pico: PicoArgs,
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
}

/// The emulated Pico a benchmark runs on.
#[derive(Args)]
pub struct PicoArgs {
    /// The link rate the Pico firmware was built for.
    #[arg(long, default_value_t = 1_000_000)]
    baud: u32,
    /// The RP2040 boot ROM (or RAYCHAIN_RP2040_BOOTROM).
    #[arg(long, value_name = "FILE")]
    rp2040_bootrom: Option<PathBuf>,
}

impl PicoArgs {
    fn config(&self) -> Rp2040Config {
        Rp2040Config {
            bootrom: self.rp2040_bootrom.clone(),
            baud: self.baud,
            ..Rp2040Config::new(1)
        }
    }
}

#[derive(Args)]
pub struct ChainCheckArgs {
    scene: PathBuf,
    #[arg(long, value_delimiter = ',', default_value = "1,2,4")]
    nodes: Vec<usize>,
    #[arg(long, value_name = "WxH", value_parser = parse_size)]
    size: Option<(u16, u16)>,
    #[command(flatten)]
    schedule: ScheduleArgs,
    #[arg(long, value_enum, default_value_t = Number::F32)]
    number: Number,
    #[command(flatten)]
    pico: PicoArgs,
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
}

#[derive(Args)]
pub struct RatioArgs {
    scene: PathBuf,
    #[arg(long, value_delimiter = ',', default_value = "1,2,4,8,16")]
    nodes: Vec<usize>,
    #[arg(long, default_value_t = 8, value_parser = super::patch_edge())]
    patch: u8,
    #[arg(long, value_name = "WxH", value_parser = parse_size)]
    size: Option<(u16, u16)>,
    /// The ratio of a patch's compute time to the wait for its next request
    /// to hold the chain at.
    #[arg(long, default_value_t = 1.0)]
    ratio: f64,
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
}

/// The most cycles `--poll-cycles` and its like may charge: sums of them
/// over a render stay far inside a u64, and a what-if past it is no chain.
const MAX_ROUTING_CYCLES: u64 = 10_000_000;

#[derive(Args)]
pub struct CalibrateArgs {
    /// Scenes to calibrate on (SCENE@WxH for a size of its own); every
    /// bundled scene when none is given.
    scenes: Vec<PathBuf>,
    #[arg(long, value_name = "WxH", value_parser = parse_size, default_value = "48x48")]
    size: (u16, u16),
    #[arg(long, default_value_t = 8, value_parser = super::patch_edge())]
    patch: u8,
    /// Where the model goes (the one raychain is built with by default).
    #[arg(short, long, default_value = "host-tool/cost-model.json")]
    output: PathBuf,
    /// The board measured: an emulated RP2040 (cycles) or QEMU's Cortex-M3
    /// running the thumbv6m build (instructions).
    #[arg(long, value_enum, default_value_t = CalibrateOn::Rp2040)]
    on: CalibrateOn,
    /// The RP2040 boot ROM, for `--on rp2040` (or RAYCHAIN_RP2040_BOOTROM).
    #[arg(long, value_name = "FILE")]
    rp2040_bootrom: Option<PathBuf>,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum CalibrateOn {
    Rp2040,
    Qemu,
}

#[derive(Args)]
pub struct ScalingArgs {
    scene: PathBuf,
    /// Chain sizes to run.
    #[arg(long, value_delimiter = ',', default_value = "1,2,4,8,16,32,64")]
    nodes: Vec<usize>,
    #[arg(long, default_value_t = 1_000_000)]
    baud: u32,
    #[command(flatten)]
    schedule: ScheduleArgs,
    /// Also run each size without the throughput buffer (one shared slot a
    /// node), the paper's comparison.
    #[arg(long)]
    unbuffered: bool,
    /// A fault of the virtual chain's links: noise:P hits each byte on
    /// every link (a bit flipped or the byte lost) with probability P;
    /// burst:A-B@T+D garbles the link between nodes A and B for D seconds
    /// from T seconds into the render.
    #[arg(long, value_name = "SPEC")]
    fault: Vec<board_sim::Fault>,
    /// The arithmetic the boards run: f32 (soft float on an RP2040) or fixed.
    #[arg(long, value_enum, default_value_t = Number::F32)]
    number: Number,
    /// Image size, overriding the scene's.
    #[arg(long, value_name = "WxH", value_parser = parse_size)]
    size: Option<(u16, u16)>,
    /// A node's cost of a poll of its links, in cycles (0 to 10 000 000:
    /// 80 ms of a Pico, far past any poll's).
    #[arg(long, default_value_t = host_tool::tools::bench::VirtualSettings::default().poll_cycles,
          value_parser = clap::value_parser!(u64).range(0..=MAX_ROUTING_CYCLES))]
    poll_cycles: u64,
    /// Routing cost per frame and per byte, in cycles (each 0 to 10 000 000).
    #[arg(long, default_value_t = host_tool::tools::bench::VirtualSettings::default().frame_cycles,
          value_parser = clap::value_parser!(u64).range(0..=MAX_ROUTING_CYCLES))]
    frame_cycles: u64,
    #[arg(long, default_value_t = host_tool::tools::bench::VirtualSettings::default().byte_cycles,
          value_parser = clap::value_parser!(u64).range(0..=MAX_ROUTING_CYCLES))]
    byte_cycles: u64,
    /// A pixel's cost besides the pixel (the firmware's loop), in cycles
    /// (0 to 10 000 000).
    #[arg(long, default_value_t = host_tool::tools::bench::VirtualSettings::default().pixel_cycles,
          value_parser = clap::value_parser!(u64).range(0..=MAX_ROUTING_CYCLES))]
    pixel_cycles: u64,
    /// Model the Pico image before core 1 traced: one core routing between
    /// its rays.
    #[arg(long)]
    one_core: bool,
    /// Write every run as JSON.
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
    /// The chart, as SVG; a PNG is written beside it.
    #[arg(short, long, default_value = "scaling.svg")]
    output: PathBuf,
}

/// The scene file and the size it is rendered at, as the tables' headings name it.
fn scene_and_size(path: &Path, scene: &Scene) -> String {
    format!("{} {}x{}", path.display(), scene.width(), scene.height())
}

/// A virtual chain's settings from the flags, announced as the table's heading.
pub(super) fn virtual_settings(
    path: &Path,
    scene: &Scene,
    schedule: &ScheduleArgs,
    number: protocol::NumberFormat,
    baud: u32,
) -> Result<host_tool::tools::bench::VirtualSettings> {
    let schedule = schedule.schedule();
    schedule.check()?;
    out!(
        "{} {number:?}, {}, {baud} baud",
        scene_and_size(path, scene),
        schedule.summary()
    );
    Ok(host_tool::tools::bench::VirtualSettings {
        baud,
        schedule,
        number,
        ..Default::default()
    })
}

/// The longest virtual chain: eight times the longest the benchmarks run.
pub const MAX_VIRTUAL_NODES: usize = 1024;

pub(super) fn check_chain_sizes(nodes: &[usize]) -> Result<()> {
    if nodes.is_empty() {
        bail!("--nodes needs a chain size, like 8, or several, like 1,2,4");
    }
    if nodes.contains(&0) {
        bail!("--nodes needs chain sizes of at least 1, got 0");
    }
    if let Some(n) = nodes.iter().find(|&&n| n > MAX_VIRTUAL_NODES) {
        bail!("--nodes {n}: a virtual chain holds {MAX_VIRTUAL_NODES} boards at most; longer ones run for minutes");
    }
    Ok(())
}

fn scaling(args: ScalingArgs) -> Result<()> {
    use host_tool::tools::bench::{Sweep, VirtualSettings};
    let scene = load_sized(&args.scene, args.size)?;
    let number = args.number.for_scene(&scene)?;
    check_chain_sizes(&args.nodes)?;
    super::chain::check_baud(args.baud)?;
    super::Outputs::new()
        .chart(&args.output, "the chart")
        .json(args.json.as_deref(), "--json")
        .reads([args.scene.as_path()], "the scene")
        .check()?;
    let mut noise = 0.0;
    let mut bursts = Vec::new();
    for f in &args.fault {
        match f {
            board_sim::Fault::Noise { p } => noise = *p,
            // Chains too short for the link render without it.
            board_sim::Fault::Burst { b, .. } if args.nodes.iter().any(|&n| *b < n) => bursts.push(*f),
            board_sim::Fault::Burst { b, .. } => bail!("--fault {f:?}: node {b} is beyond every chain of --nodes"),
            other => bail!(
                "--fault {other:?}: only noise:P and burst:A-B@T+D run in virtual time; the others run on --sim chains"
            ),
        }
    }
    let base = VirtualSettings {
        poll_cycles: args.poll_cycles,
        frame_cycles: args.frame_cycles,
        byte_cycles: args.byte_cycles,
        pixel_cycles: args.pixel_cycles,
        noise,
        bursts,
        second_core: !args.one_core,
        ..virtual_settings(&args.scene, &scene, &args.schedule, number, args.baud)?
    };
    let title = format!(
        "{} {}x{}, {number:?}, {}, {} baud",
        args.scene.file_stem().unwrap_or_default().to_string_lossy(),
        scene.width(),
        scene.height(),
        base.schedule.summary(),
        args.baud
    );
    out!(
        "{:>5} {:>8} {:>10} {:>10} {:>8} {:>6} {:>7} {:>9} {:>8} {:>9} {:>9} {:>10}",
        "nodes",
        "buffered",
        "credits",
        "virtual s",
        "speedup",
        "eff",
        "(N+1)/2",
        "link bnd",
        "of bnd",
        "bytes/px",
        "overhead",
        "least busy"
    );
    let points = Sweep::new(&scene, &base, &args.nodes)?.scaling(args.unbuffered, |p| {
        out!(
            "{:>5} {:>8} {:>10} {:>10.3} {:>8.2} {:>6.3} {:>7.1} {:>9.1} {:>8.3} {:>9.3} {:>8.1}% {:>10.3}",
            p.nodes,
            p.buffered,
            p.slot_policy,
            p.virtual_s,
            p.speedup,
            p.efficiency,
            (p.nodes as f64 + 1.0) / 2.0,
            p.link_bound,
            p.of_bound,
            p.bytes_per_pixel,
            p.overhead * 100.0,
            p.least_busy
        );
        let f = &p.faults;
        if f.frames_dropped + (f.patches_reissued + f.audits + f.rendered_by_host + f.detected) as u64 > 0 {
            out!(
                "      faults: {} frames dropped, {} audits, {} patches reissued, {} nodes lost {:?}, {} patches rendered by the host",
                f.frames_dropped, f.audits, f.patches_reissued, f.detected, f.lost, f.rendered_by_host
            );
            for (node, at) in &f.rejoined {
                out!("      node {node} rejoined at {at:.3} s");
            }
        }
        if let Some(c) = &p.fault_free {
            out!(
                "      without the fault {:.3} s: it costs {:.3}x; picture {}",
                c.virtual_s,
                c.cost,
                if c.same_picture { "identical" } else { "DIFFERS" }
            );
        }
    })?;
    if let Some(path) = &args.json {
        write_json(path, serde_json::to_string_pretty(&points)?)?;
    }
    let png = host_tool::tools::chart::draw_scaling(&points, &title, &args.output)?;
    out!("wrote {} and {}", args.output.display(), png.display());
    Ok(())
}

fn calibrate(args: CalibrateArgs) -> Result<()> {
    super::Outputs::new()
        .json(Some(&args.output), "the model")
        .reads(
            args.scenes
                .iter()
                .map(|s| match s.to_str().and_then(|t| t.split_once('@')) {
                    Some((path, _)) => Path::new(path),
                    None => s.as_path(),
                }),
            "the scene",
        )
        .check()?;
    let mut runs = Vec::new();
    // SCENE@WxH gives a scene its own size: a heavy scene can be measured smaller.
    let mut sized = Vec::new();
    for asked in &args.scenes {
        let text = asked.to_string_lossy();
        match text.rsplit_once('@') {
            Some((path, size)) => sized.push((PathBuf::from(path), parse_size(size).map_err(anyhow::Error::msg)?)),
            None => sized.push((asked.clone(), args.size)),
        }
    }
    let paths: Vec<PathBuf> = sized.iter().map(|(p, _)| p.clone()).collect();
    for path in scenes_or_bundled(&paths)? {
        let size = sized.iter().find(|(p, _)| *p == path).map_or(args.size, |&(_, s)| s);
        let mut scene = Scene::load(&path)?;
        scene.set_size(size.0, size.1);
        runs.push(host_tool::tools::calibrate::CalibrationRun {
            name: path.file_stem().unwrap_or_default().to_string_lossy().into_owned(),
            scene,
        });
    }
    let (target, measured_on) = match args.on {
        CalibrateOn::Qemu => {
            let cfg = QemuConfig::new(1, Machine::An385);
            let on = format!(
                "{} firmware on QEMU {} (-icount shift=0)",
                cfg.target,
                Machine::An385.qemu_name()
            );
            (Target::Qemu(cfg), on)
        }
        CalibrateOn::Rp2040 => {
            let cfg = Rp2040Config {
                bootrom: args.rp2040_bootrom.clone(),
                ..Rp2040Config::new(1)
            };
            let on = format!(
                "rp2040 firmware ({}) on rp2040js, cycles at 125 MHz",
                host_tool::rp2040::TARGET
            );
            (Target::Rp2040(cfg), on)
        }
    };
    let mut model =
        host_tool::tools::calibrate::calibrate(&target, &measured_on, &runs, args.patch, |line| out!("{line}"))?;
    // The ROM's path is this machine's, not part of how the model was made.
    let mut words = std::env::args().skip(1);
    let mut command = "raychain".to_string();
    while let Some(w) = words.next() {
        if w == "--rp2040-bootrom" {
            words.next();
        } else if !w.starts_with("--rp2040-bootrom=") {
            command = command + " " + &w;
        }
    }
    model.command = command;
    write_json(&args.output, serde_json::to_string_pretty(&model)?)?;
    out!("wrote {}", args.output.display());
    Ok(())
}

fn ratio(args: RatioArgs) -> Result<()> {
    check_chain_sizes(&args.nodes)?;
    if !(args.ratio > 0.0 && args.ratio < 100.0) {
        bail!("--ratio must be above 0 and below 100, got {}", args.ratio);
    }
    super::Outputs::new()
        .json(args.json.as_deref(), "--json")
        .reads([args.scene.as_path()], "the scene")
        .check()?;
    let scene = load_sized(&args.scene, args.size)?;
    // The paper's chain: its patches, credits and pixels.
    let base = host_tool::tools::bench::VirtualSettings {
        schedule: Schedule {
            patch: args.patch,
            ..Schedule::paper()
        },
        ..Default::default()
    };
    base.schedule.check()?;
    out!(
        "{}, patch {}: one slot a node, 2n requests (the paper's unbuffered chain)",
        scene_and_size(&args.scene, &scene),
        args.patch
    );
    out!(
        "{:>5} {:>12} {:>14} {:>8} {:>7} {:>9} {:>17}",
        "nodes",
        "host wait ms",
        "compute/trip",
        "speedup",
        "(N+1)/2",
        "deviation",
        "1+(N-1)r/(1+r)"
    );
    let sweep = host_tool::tools::bench::Sweep::new(&scene, &base, &args.nodes)?;
    let points = sweep.unbuffered_ratio(args.ratio, |p| {
        out!(
            "{:>5} {:>12.0} {:>14.3} {:>8.2} {:>7.1} {:>+8.1}% {:>17.2}",
            p.nodes,
            p.latency_ms,
            p.compute_over_round_trip,
            p.speedup,
            p.paper,
            p.deviation * 100.0,
            p.model
        );
    })?;
    let worst = points.iter().map(|p| p.deviation.abs()).fold(0.0, f64::max);
    out!("worst deviation from (N+1)/2: {:.1}%", worst * 100.0);
    if let Some(path) = &args.json {
        write_json(path, serde_json::to_string_pretty(&points)?)?;
    }
    Ok(())
}

fn host_link(args: HostLinkArgs) -> Result<()> {
    use host_tool::rp2040::HostLink;
    super::Outputs::new()
        .json(args.json.as_deref(), "--json")
        .reads([args.scene.as_path()], "the scene")
        .check()?;
    let pico = args.pico.config();
    let scene = Scene::load(&args.scene)?;
    out!(
        "{:>5} {:>6} {:>9} {:>10} {:>8} {:>9} {:>10} {:>10}",
        "link",
        "loads",
        "down s",
        "down B/s",
        "replies",
        "up s",
        "up B/s",
        "replies/s"
    );
    let mut runs = Vec::new();
    for link in [HostLink::Uart, HostLink::Usb] {
        let r = host_tool::tools::host_link::measure(&pico, link, &scene, args.loads, args.replies)?;
        out!(
            "{:>5} {:>6} {:>9.4} {:>10.0} {:>8} {:>9.4} {:>10.0} {:>10.0}",
            r.link,
            r.loads,
            r.load_s,
            r.down_bytes_per_s,
            r.replies,
            r.reply_s,
            r.up_bytes_per_s,
            r.replies_per_s
        );
        runs.push(r);
    }
    out!(
        "usb / uart: {:.2}x the bytes down a second, {:.2}x the bytes up",
        runs[1].down_bytes_per_s / runs[0].down_bytes_per_s,
        runs[1].up_bytes_per_s / runs[0].up_bytes_per_s
    );
    if let Some(path) = &args.json {
        write_json(path, serde_json::to_string_pretty(&runs)?)?;
    }
    Ok(())
}

fn chain(args: ChainCheckArgs) -> Result<()> {
    let scene = load_sized(&args.scene, args.size)?;
    let Some(number) = args.number.format() else {
        bail!("--number auto is not a setting both chains can share; give f32 or fixed");
    };
    check_chain_sizes(&args.nodes)?;
    super::Outputs::new()
        .json(args.json.as_deref(), "--json")
        .reads([args.scene.as_path()], "the scene")
        .check()?;
    let base = virtual_settings(&args.scene, &scene, &args.schedule, number, args.pico.baud)?;
    let pico = args.pico.config();
    out!(
        "{:>5} {:>11} {:>10} {:>8} {:>14} {:>14} {:>8}",
        "nodes",
        "emulated s",
        "virtual s",
        "ratio",
        "emul cyc/px",
        "model cyc/px",
        "picture"
    );
    let checks = host_tool::tools::lockstep::check(&scene, &pico, &base, &args.nodes, |c| {
        out!(
            "{:>5} {:>11.4} {:>10.4} {:>8.4} {:>14.0} {:>14.0} {:>8}",
            c.nodes,
            c.emulated_s,
            c.virtual_s,
            c.ratio,
            c.emulated_cycles_per_pixel,
            c.model_cycles_per_pixel,
            if c.same_picture { "same" } else { "DIFFERS" }
        );
    })?;
    if let Some(path) = &args.json {
        write_json(path, serde_json::to_string_pretty(&checks)?)?;
    }
    Ok(())
}
