//! `raychain`: render scenes on a chain of boards, real or simulated.

use anyhow::{bail, Context, Result};
use board_sim::ChainConfig;
use clap::{Args, Parser, Subcommand};
use host_tool::control::{LinkTiming, Order};
use host_tool::output::{write_png, Preview};
use host_tool::qemu::{Machine, QemuConfig};
use host_tool::rp2040::Rp2040Config;
use host_tool::scene::Scene;
use host_tool::{connect, run_render, RenderSettings, Target};
use protocol::PixelEncoding;
use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::Duration;

#[derive(Parser)]
#[command(
    name = "raychain",
    version,
    about = "The 1987 transputer ray tracer, on a chain of microcontrollers"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Render a scene file to a PNG.
    Render(RenderArgs),
    /// Count the chain and list its nodes.
    Scan(ChainArgs),
    /// Build the board firmware for every target and print its flash and RAM use.
    Sizes,
    /// Serve a simulated chain on a pseudo-terminal, to try the serial path:
    /// then `raychain render SCENE --port <printed path>` from another shell.
    Serve(ServeArgs),
    /// Render a scene on the host in f64, with no chain: the reference.
    Reference(ReferenceArgs),
    /// Compare a picture with a reference.
    Compare(CompareArgs),
    /// Chart accuracy (PSNR against f64) against cost (instructions per
    /// pixel under QEMU) for every method, scene and target.
    Chart(ChartArgs),
    /// Benchmarks in virtual time (deterministic): scaling with chain size.
    #[command(subcommand)]
    Bench(BenchCommand),
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Speedup and efficiency against chain size, with and without the
    /// throughput buffer, on a virtual chain of RP2040-class boards.
    Scaling(ScalingArgs),
    /// Fit the virtual boards' cost model to the real firmware's
    /// instruction counts per patch under QEMU.
    Calibrate(CalibrateArgs),
    /// The paper's unbuffered chain with the host's replies delayed until a
    /// patch's compute time equals the wait for the next request: its
    /// speedup against the paper's (N+1)/2.
    Ratio(RatioArgs),
    /// The virtual chain against the lockstep emulated Pico chain: the same
    /// scene, settings and baud on both; render times and their ratio.
    Chain(ChainCheckArgs),
}

#[derive(Args)]
struct ChainCheckArgs {
    scene: PathBuf,
    #[arg(long, value_delimiter = ',', default_value = "1,2,4")]
    nodes: Vec<usize>,
    #[arg(long, value_name = "WxH", value_parser = parse_size)]
    size: Option<(u16, u16)>,
    #[arg(long, default_value_t = 8)]
    patch: u8,
    #[arg(long, value_enum, default_value_t = Number::F32)]
    number: Number,
    /// The link rate the Pico firmware was built for.
    #[arg(long, default_value_t = 1_000_000)]
    baud: u32,
    /// The RP2040 boot ROM (or RAYCHAIN_RP2040_BOOTROM).
    #[arg(long, value_name = "FILE")]
    rp2040_bootrom: Option<PathBuf>,
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
}

#[derive(Args)]
struct RatioArgs {
    scene: PathBuf,
    #[arg(long, value_delimiter = ',', default_value = "1,2,4,8,16")]
    nodes: Vec<usize>,
    #[arg(long, default_value_t = 8)]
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

#[derive(Args)]
struct CalibrateArgs {
    /// Scenes to calibrate on (SCENE@WxH for a size of its own); every
    /// bundled scene when none is given.
    scenes: Vec<PathBuf>,
    #[arg(long, value_name = "WxH", value_parser = parse_size, default_value = "48x48")]
    size: (u16, u16),
    #[arg(long, default_value_t = 8)]
    patch: u8,
    /// Where the model goes (the one raychain is built with by default).
    #[arg(short, long, default_value = "host-tool/cost-model.json")]
    output: PathBuf,
    /// The board measured: an emulated RP2040 (cycles) or QEMU's Cortex-M3
    /// running the thumbv6m build (instructions).
    #[arg(long, value_enum, default_value_t = CalibrateOn::Qemu)]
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
struct ScalingArgs {
    scene: PathBuf,
    /// Chain sizes to run.
    #[arg(long, value_delimiter = ',', default_value = "1,2,4,8,16,32,64")]
    nodes: Vec<usize>,
    #[arg(long, default_value_t = 1_000_000)]
    baud: u32,
    /// Patch edge in pixels (1 to 16).
    #[arg(long, default_value_t = 8)]
    patch: u8,
    /// Credits of the buffered series: a number of shared slots per node
    /// (the paper's 2), or round-trip for credits per node sized to its
    /// round trip, with addressed requests.
    #[arg(long, default_value = "2")]
    slots: host_tool::tools::bench::Slots,
    /// Only the unbuffered series (one slot per node).
    #[arg(long)]
    no_buffer: bool,
    /// Leave out the unbuffered series.
    #[arg(long, conflicts_with = "no_buffer")]
    buffered_only: bool,
    #[command(flatten)]
    patches: PatchArgs,
    /// The order patches go out in.
    #[arg(long, value_enum, default_value_t = Order::Random)]
    order: Order,
    /// The arithmetic the boards run: f32 (soft float on an RP2040) or fixed.
    #[arg(long, value_enum, default_value_t = Number::F32)]
    number: Number,
    /// Image size, overriding the scene's.
    #[arg(long, value_name = "WxH", value_parser = parse_size)]
    size: Option<(u16, u16)>,
    /// Routing cost per frame and per byte, in cycles.
    #[arg(long, default_value_t = host_tool::tools::bench::VirtualSettings::default().frame_cycles)]
    frame_cycles: u64,
    #[arg(long, default_value_t = host_tool::tools::bench::VirtualSettings::default().byte_cycles)]
    byte_cycles: u64,
    /// Write every run as JSON.
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
    /// The chart, as SVG; a PNG is written beside it.
    #[arg(short, long, default_value = "scaling.svg")]
    output: PathBuf,
}

#[derive(Args)]
struct ChartArgs {
    /// Scenes to chart; every bundled scene when none is given.
    scenes: Vec<PathBuf>,
    /// The chart, as SVG; a PNG is written beside it.
    #[arg(short, long, default_value = "chart.svg")]
    output: PathBuf,
    /// Image size of every run.
    #[arg(long, value_name = "WxH", value_parser = parse_size, default_value = "32x32")]
    size: (u16, u16),
    /// Also write the points as JSON.
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
}

#[derive(Args)]
struct ServeArgs {
    /// Simulated boards behind the port.
    #[arg(long, default_value_t = 4)]
    sim: usize,
    /// Rate of every simulated link.
    #[arg(long, default_value_t = 1_000_000)]
    baud: u32,
}

#[derive(Args)]
struct ReferenceArgs {
    scene: PathBuf,
    #[arg(short, long)]
    output: PathBuf,
    #[arg(long, value_name = "WxH", value_parser = parse_size)]
    size: Option<(u16, u16)>,
    /// Also write what each pixel's central ray hits first, as OUTPUT.ids.png.
    #[arg(long)]
    object_ids: bool,
}

#[derive(Args)]
struct CompareArgs {
    /// The reference picture.
    reference: PathBuf,
    /// The picture to judge.
    other: PathBuf,
    /// Also write the figures as JSON.
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
}

/// `--number`: the arithmetic the nodes render with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Number {
    F32,
    /// Q16.16 fixed point.
    Fixed,
    /// The cheapest format whose predicted error meets the target.
    Auto,
}

#[derive(Args)]
struct ChainArgs {
    /// Run on N simulated boards (board-sim). The default, with 4, when no port is given.
    #[arg(long, value_name = "N", conflicts_with = "port")]
    sim: Option<usize>,
    /// Serial port of the first board, e.g. /dev/ttyACM0.
    #[arg(long, value_name = "DEV", conflicts_with = "qemu")]
    port: Option<String>,
    /// Run the real firmware on N emulated MPS2 boards in QEMU.
    #[arg(long, value_name = "N", conflicts_with_all = ["sim", "rp2040"])]
    qemu: Option<usize>,
    /// Run the real Pico firmware on N emulated RP2040s (rp2040js), in lockstep and emulated time.
    #[arg(long, value_name = "N", conflicts_with_all = ["sim", "port"])]
    rp2040: Option<usize>,
    /// The RP2040 boot ROM image for --rp2040 (or RAYCHAIN_RP2040_BOOTROM); not shipped with raychain.
    #[arg(long, value_name = "FILE", requires = "rp2040")]
    rp2040_bootrom: Option<PathBuf>,
    /// The QEMU board: an385 (Cortex-M3, thumbv6m build) or an386 (Cortex-M4F, hard float).
    #[arg(long, value_enum, default_value_t = Machine::An385)]
    qemu_machine: Machine,
    /// The firmware build to run on QEMU, e.g. thumbv7m-none-eabi; by default the machine's own.
    #[arg(long, value_name = "TRIPLE")]
    qemu_target: Option<String>,
    /// A firmware ELF to run on QEMU instead of building the bundled one.
    #[arg(long, value_name = "ELF")]
    firmware: Option<PathBuf>,
    /// Inject a fault into the simulated chain (repeatable): kill:K@T,
    /// cut:A-B@T, noise:P, stall:K@T+D or reboot:K@T; T in seconds (1.5)
    /// or a share of patches returned (40%). On --rp2040, kill:K@T (a
    /// power cut, T in emulated seconds).
    #[arg(long, value_name = "SPEC")]
    fault: Vec<board_sim::Fault>,
    /// Wire the spare links of the simulated chain (each node, and the
    /// host, also to the node after next) so a failed node is bypassed.
    #[arg(long, requires = "sim")]
    bypass: bool,
    /// Heartbeat period on quiet links, in milliseconds.
    #[arg(long, value_name = "MS")]
    heartbeat_ms: Option<u64>,
    /// A neighbour silent this long (ms) is taken as failed.
    #[arg(long, value_name = "MS")]
    timeout_ms: Option<u64>,
    /// Link rate: of the serial port, or of every simulated link.
    #[arg(long, default_value_t = 1_000_000)]
    baud: u32,
    /// Simulated boards render this many times slower than the host, to
    /// stand for slower boards (1: host speed).
    #[arg(long, default_value_t = 1.0, value_name = "K")]
    sim_slowdown: f64,
}

impl ChainArgs {
    fn timing(&self) -> Option<LinkTiming> {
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

    fn target(&self) -> Result<Target> {
        let only_sim = |what: &str| format!("{what} needs --sim (or kill faults on --rp2040)");
        let kills_only = self.fault.iter().all(|f| matches!(f, board_sim::Fault::Kill { .. }));
        if let Some(nodes) = self.rp2040 {
            if !kills_only || self.bypass {
                bail!("{}", only_sim("--bypass and faults other than kill"));
            }
            return Ok(Target::Rp2040(Rp2040Config {
                bootrom: self.rp2040_bootrom.clone(),
                firmware: self.firmware.clone(),
                faults: self.fault.clone(),
                baud: self.baud,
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
            },
            None => {
                let nodes = self.sim.unwrap_or_else(|| {
                    eprintln!("no --port given: using 4 simulated boards");
                    4
                });
                Target::Sim(ChainConfig {
                    nodes,
                    baud: self.baud,
                    slowdown: self.sim_slowdown.max(1.0),
                    bypass: self.bypass,
                    faults: self.fault.clone(),
                    ..ChainConfig::default()
                })
            }
        })
    }
}

#[derive(Args)]
struct RenderArgs {
    scene: PathBuf,
    /// Output PNG; defaults to the scene's name with .png, here.
    #[arg(short, long)]
    output: Option<PathBuf>,
    #[command(flatten)]
    chain: ChainArgs,
    /// Image size, overriding the scene's, e.g. 64x64.
    #[arg(long, value_name = "WxH", value_parser = parse_size)]
    size: Option<(u16, u16)>,
    /// Patch edge in pixels (1 to 16).
    #[arg(long, default_value_t = 8)]
    patch: u8,
    #[arg(long, value_enum, default_value_t = Order::Random)]
    order: Order,
    /// Seed of the random patch order.
    #[arg(long, default_value_t = 0x5eed)]
    seed: u64,
    /// Write the figures as JSON.
    #[arg(long, value_name = "FILE")]
    stats_json: Option<PathBuf>,
    /// Rewrite the output PNG as patches arrive.
    #[arg(long)]
    progressive_png: bool,
    /// Never draw the live preview.
    #[arg(long)]
    no_preview: bool,
    /// Give up when no result arrives for this many seconds.
    #[arg(long, default_value_t = 20.0)]
    stall_timeout: f64,
    /// The arithmetic the nodes render with.
    #[arg(long, value_enum, default_value_t = Number::F32)]
    number: Number,
    /// Largest predicted error a format may have, as a share of the scene's smallest feature.
    #[arg(long, default_value_t = host_tool::fit::DEFAULT_TARGET)]
    target: f64,
    /// Also write what each pixel's central ray hits first, as OUTPUT.ids.png.
    #[arg(long)]
    object_ids: bool,
    #[command(flatten)]
    credits: CreditArgs,
}

/// How the host hands out work and takes results back.
#[derive(Args)]
struct CreditArgs {
    /// Patches each node takes at once (1 to 8): 2 is the paper's
    /// throughput buffer; more covers a long chain's round trip.
    #[arg(long, default_value_t = 2, conflicts_with = "no_buffer")]
    slots: u8,
    /// No throughput buffer: one patch per node, as the paper's slower variant.
    #[arg(long)]
    no_buffer: bool,
    /// shared: one credit per slot, to whoever has room; round-trip:
    /// credits per node sized to its round trip at --baud, requests
    /// addressed; paper: 2n requests, one for each node but the last and
    /// the rest at the last.
    #[arg(long, value_enum, default_value_t = CreditMode::Shared)]
    credits: CreditMode,
    #[command(flatten)]
    patches: PatchArgs,
}

/// How patches are cut and how their pixels come back.
#[derive(Args)]
struct PatchArgs {
    /// How pixels come back: rgb888 is exact; rgb565 and rgb565-rle take
    /// fewer link bytes and drop the low colour bits.
    #[arg(long, value_enum, default_value_t = Encoding::Rgb888)]
    encoding: Encoding,
    /// Cut the last patches smaller, so no node holds up the end.
    #[arg(long)]
    shrink_tail: bool,
    /// Cut patches the host estimates costly into smaller ones first.
    #[arg(long)]
    split_costly: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum CreditMode {
    Shared,
    RoundTrip,
    Paper,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum Encoding {
    Rgb888,
    Rgb565,
    Rgb565Rle,
}

impl Encoding {
    fn wire(self) -> PixelEncoding {
        match self {
            Encoding::Rgb888 => PixelEncoding::Rgb888,
            Encoding::Rgb565 => PixelEncoding::Rgb565,
            Encoding::Rgb565Rle => PixelEncoding::Rgb565Rle,
        }
    }
}

impl CreditArgs {
    fn apply(&self, s: &mut RenderSettings, baud: u32) {
        s.slots = if self.no_buffer { 1 } else { self.slots };
        s.credits = match self.credits {
            CreditMode::Shared => host_tool::control::Credits::Shared,
            CreditMode::RoundTrip => host_tool::control::Credits::RoundTrip { baud },
            CreditMode::Paper => host_tool::control::Credits::Paper,
        };
        s.encoding = self.patches.encoding.wire();
        s.shrink_tail = self.patches.shrink_tail;
        s.split_costly = self.patches.split_costly;
    }
}

fn parse_size(s: &str) -> Result<(u16, u16), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("expected WxH, like 64x64, got {s:?}"))?;
    let w: u16 = w.parse().map_err(|_| format!("bad width in {s:?}"))?;
    let h: u16 = h.parse().map_err(|_| format!("bad height in {s:?}"))?;
    if w == 0 || h == 0 {
        return Err(format!("size must be at least 1x1, got {s:?}"));
    }
    Ok((w, h))
}

fn main() {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Render(args) => render(args),
        Command::Scan(args) => scan(args),
        Command::Sizes => sizes(),
        Command::Serve(args) => serve(args),
        Command::Reference(args) => reference(args),
        Command::Compare(args) => compare(args),
        Command::Chart(args) => chart(args),
        Command::Bench(BenchCommand::Scaling(args)) => bench_scaling(args),
        Command::Bench(BenchCommand::Calibrate(args)) => bench_calibrate(args),
        Command::Bench(BenchCommand::Ratio(args)) => bench_ratio(args),
        Command::Bench(BenchCommand::Chain(args)) => bench_chain(args),
    };
    if let Err(e) = result {
        eprintln!("raychain: {e:#}");
        std::process::exit(1);
    }
}

fn render(args: RenderArgs) -> Result<()> {
    let mut scene = Scene::load(&args.scene)?;
    if let Some((w, h)) = args.size {
        scene.set_size(w, h);
    }
    let output = args.output.clone().unwrap_or_else(|| {
        PathBuf::from(
            args.scene
                .file_stem()
                .map_or("render".into(), |s| s.to_string_lossy().into_owned()),
        )
        .with_extension("png")
    });
    if output.extension().is_none_or(|e| !e.eq_ignore_ascii_case("png")) {
        bail!("output {} must end in .png", output.display());
    }
    let number = match args.number {
        Number::F32 => Some(protocol::NumberFormat::F32),
        Number::Fixed => Some(protocol::NumberFormat::Fixed16),
        Number::Auto => None,
    };
    let mut settings = RenderSettings {
        patch: args.patch,
        order: args.order,
        seed: args.seed,
        timing: args.chain.timing(),
        number,
        target: args.target,
        ..RenderSettings::default()
    };
    args.credits.apply(&mut settings, args.chain.baud);
    settings.timeouts.stall = Duration::from_secs_f64(args.stall_timeout.max(0.1));
    let mut connected = connect(&args.chain.target()?)?;
    let live = !args.no_preview && std::io::stderr().is_terminal();
    let picture = live && std::io::stdout().is_terminal();
    let mut preview = live.then(|| Preview::new(scene.width(), scene.height(), picture));
    let (w, h) = (scene.width(), scene.height());
    let mut pixels = 0u64;
    let patch_px = args.patch as u64 * args.patch as u64;
    let mut progressive_err = None;
    let rendered = run_render(&mut connected, &scene, &settings, |rgb, done, total| {
        pixels += patch_px;
        if let Some(p) = &mut preview {
            p.update(rgb, done, total, pixels.min(w as u64 * h as u64));
        }
        if args.progressive_png && progressive_err.is_none() {
            progressive_err = write_png(&output, w, h, rgb).err();
        }
    })?;
    if let Some(e) = progressive_err {
        return Err(e.context("--progressive-png"));
    }
    write_png(&output, rendered.width, rendered.height, &rendered.rgb)?;
    if args.object_ids {
        // The nodes' own tracer and number format, run on the host: the same ids they saw.
        let ids = host_tool::quality::object_ids(&rendered.world, false)?;
        host_tool::output::write_gray_png(
            &host_tool::quality::ids_path(&output),
            rendered.width,
            rendered.height,
            &ids,
        )?;
    }
    rendered.stats.print_table(&mut std::io::stdout().lock())?;
    println!("rendered in {:?}; wrote {}", rendered.world.number, output.display());
    if let Some(path) = &args.stats_json {
        let json = serde_json::to_string_pretty(&rendered.stats)?;
        write_json(path, json)?;
    }
    Ok(())
}

fn scan(args: ChainArgs) -> Result<()> {
    let mut connected = connect(&args.target()?)?;
    let timing = args.timing().unwrap_or(connected.timing);
    let nodes = host_tool::control::enumerate(
        connected.conn.as_mut(),
        timing,
        2,
        host_tool::Timeouts::default().enumerate,
    )?;
    println!("{} node(s)", nodes.len());
    println!(
        "{:>4} {:>12} {:>8} {:>8} {:>5} {:>9}  capacity",
        "id", "board", "firmware", "protocol", "slots", "tick Hz"
    );
    for n in &nodes {
        let c = &n.capacity;
        println!(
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

fn sizes() -> Result<()> {
    host_tool::sizes::print_table()
}

fn reference(args: ReferenceArgs) -> Result<()> {
    let mut scene = Scene::load(&args.scene)?;
    if let Some((w, h)) = args.size {
        scene.set_size(w, h);
    }
    // The f32 world (placed as written, with its epsilons) traced in f64:
    // against it, a method's figures measure its arithmetic alone.
    let world = scene.world(protocol::NumberFormat::F32)?;
    let rgb = host_tool::quality::reference(&world)?;
    write_png(&args.output, world.width, world.height, &rgb)?;
    if args.object_ids {
        let ids = host_tool::quality::object_ids(&world, true)?;
        host_tool::output::write_gray_png(
            &host_tool::quality::ids_path(&args.output),
            world.width,
            world.height,
            &ids,
        )?;
    }
    println!("wrote the f64 reference {}", args.output.display());
    Ok(())
}

fn compare(args: CompareArgs) -> Result<()> {
    let (w1, h1, a) = host_tool::output::read_png(&args.reference)?;
    let (w2, h2, b) = host_tool::output::read_png(&args.other)?;
    if (w1, h1) != (w2, h2) {
        bail!(
            "{} is {w1}x{h1} but {} is {w2}x{h2}",
            args.reference.display(),
            args.other.display()
        );
    }
    let (ia, ib) = (
        host_tool::quality::ids_path(&args.reference),
        host_tool::quality::ids_path(&args.other),
    );
    let ids = match (ia.exists(), ib.exists()) {
        (true, true) => Some((
            host_tool::output::read_gray_png(&ia)?,
            host_tool::output::read_gray_png(&ib)?,
        )),
        _ => None,
    };
    let c = host_tool::quality::compare(&a, &b, ids.as_ref().map(|(x, y)| (x.as_slice(), y.as_slice())))?;
    println!(
        "PSNR {:.2} dB, max abs {}, mean abs {:.4}, {:.3}% of pixels off by more than 2",
        c.psnr_db,
        c.max_abs,
        c.mean_abs,
        c.off_by_more_than_2 * 100.0
    );
    match c.wrong_object {
        Some(w) => println!("{:.3}% of pixels see another object first", w * 100.0),
        None => println!("wrong object: unknown (render both with --object-ids)"),
    }
    if let Some(path) = &args.json {
        write_json(path, serde_json::to_string_pretty(&c)?)?;
    }
    Ok(())
}

fn chart(args: ChartArgs) -> Result<()> {
    use host_tool::tools::chart::Point;
    use protocol::NumberFormat;
    host_tool::tools::chart::load_font()?;
    let scenes = scenes_or_bundled(&args.scenes)?;
    let mut points = Vec::new();
    println!(
        "{:<14} {:<8} {:<22} {:>14} {:>9}",
        "scene", "method", "target", "instr/pixel", "PSNR dB"
    );
    for path in &scenes {
        let mut scene = Scene::load(path)?;
        scene.set_size(args.size.0, args.size.1);
        let name = path
            .file_stem()
            .map_or(String::new(), |s| s.to_string_lossy().into_owned());
        let truth = host_tool::quality::reference(&scene.world(NumberFormat::F32)?)?;
        for (number, method) in [(NumberFormat::F32, "f32"), (NumberFormat::Fixed16, "fixed")] {
            if let Err(e) = scene.number_format(Some(number), host_tool::fit::DEFAULT_TARGET, false) {
                println!("{name:<14} {method:<8} refused: {e:#}");
                continue;
            }
            for machine in [Machine::An385, Machine::An386] {
                let cfg = QemuConfig::new(1, machine);
                let target = format!("{} ({})", cfg.target, machine.qemu_name());
                let mut c = connect(&Target::Qemu(cfg.clone()))?;
                let settings = RenderSettings {
                    number: Some(number),
                    ..RenderSettings::default()
                };
                let r = run_render(&mut c, &scene, &settings, |_, _, _| {})?;
                let ipp = r
                    .stats
                    .instructions_per_pixel
                    .context("QEMU reported no instruction counts")?;
                let psnr = host_tool::quality::compare(&truth, &r.rgb, None)?.psnr_db;
                let psnr_db = psnr.is_finite().then_some(psnr);
                println!(
                    "{name:<14} {method:<8} {target:<22} {ipp:>14.0} {:>9}",
                    psnr_db.map_or("identical".into(), |p| format!("{p:.2}"))
                );
                let short = if cfg.target.starts_with("thumbv6m") {
                    "thumbv6m (M0+, no FPU)"
                } else {
                    "thumbv7em-hf (M4F)"
                };
                points.push(Point {
                    scene: name.clone(),
                    method: method.into(),
                    target: short.into(),
                    instructions_per_pixel: ipp,
                    psnr_db,
                });
            }
        }
    }
    let png = host_tool::tools::chart::draw(&points, &args.output)?;
    println!("wrote {} and {}", args.output.display(), png.display());
    if let Some(path) = &args.json {
        write_json(path, serde_json::to_string_pretty(&points)?)?;
    }
    Ok(())
}

fn serve(args: ServeArgs) -> Result<()> {
    if args.sim == 0 {
        bail!("--sim needs at least one node");
    }
    let cfg = ChainConfig {
        nodes: args.sim,
        baud: args.baud,
        ..ChainConfig::default()
    };
    let served = board_sim::pty::serve_pty(&cfg).context("opening a pseudo-terminal")?;
    println!("{}", served.path());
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

fn bench_scaling(args: ScalingArgs) -> Result<()> {
    use host_tool::tools::bench::{scaling, VirtualSettings};
    let mut scene = Scene::load(&args.scene)?;
    if let Some((w, h)) = args.size {
        scene.set_size(w, h);
    }
    let number = match args.number {
        Number::F32 => protocol::NumberFormat::F32,
        Number::Fixed => protocol::NumberFormat::Fixed16,
        Number::Auto => scene.number_format(None, host_tool::fit::DEFAULT_TARGET, false)?,
    };
    if args.patch == 0 || args.patch > protocol::MAX_PATCH_EDGE {
        bail!("--patch must be 1 to {}, got {}", protocol::MAX_PATCH_EDGE, args.patch);
    }
    if args.nodes.is_empty() || args.nodes.contains(&0) {
        bail!("--nodes needs chain sizes of at least 1, like 1,2,4");
    }
    let base = VirtualSettings {
        baud: args.baud,
        patch: args.patch,
        encoding: args.patches.encoding.wire(),
        shrink_tail: args.patches.shrink_tail,
        split_costly: args.patches.split_costly,
        order: args.order,
        number,
        frame_cycles: args.frame_cycles,
        byte_cycles: args.byte_cycles,
        ..VirtualSettings::default()
    };
    println!(
        "{} {}x{} {number:?}, patch {}, {} baud, {:?}{}",
        args.scene.display(),
        scene.width(),
        scene.height(),
        args.patch,
        args.baud,
        base.encoding,
        if args.patches.shrink_tail { ", shrunk tail" } else { "" }
    );
    println!(
        "{:>5} {:>8} {:>5} {:>10} {:>8} {:>6} {:>7} {:>9} {:>9} {:>9} {:>10}",
        "nodes",
        "buffered",
        "slots",
        "virtual s",
        "speedup",
        "eff",
        "(N+1)/2",
        "link bnd",
        "bytes/px",
        "overhead",
        "least busy"
    );
    let slots = (!args.no_buffer).then_some(args.slots);
    let points = scaling(&scene, &base, &args.nodes, slots, !args.buffered_only, |p| {
        println!(
            "{:>5} {:>8} {:>5} {:>10.3} {:>8.2} {:>6.3} {:>7.1} {:>9.1} {:>9.3} {:>8.1}% {:>10.3}",
            p.nodes,
            p.buffered,
            p.slots,
            p.virtual_s,
            p.speedup,
            p.efficiency,
            (p.nodes as f64 + 1.0) / 2.0,
            p.link_bound,
            p.bytes_per_pixel,
            p.overhead * 100.0,
            p.least_busy
        );
    })?;
    if let Some(path) = &args.json {
        write_json(path, serde_json::to_string_pretty(&points)?)?;
    }
    let title = format!(
        "{} {}x{}, {number:?}, patch {}, {} baud",
        args.scene.file_stem().unwrap_or_default().to_string_lossy(),
        scene.width(),
        scene.height(),
        args.patch,
        args.baud
    );
    let png = host_tool::tools::chart::draw_scaling(&points, &title, &args.output)?;
    println!("wrote {} and {}", args.output.display(), png.display());
    Ok(())
}

/// The scenes asked for, or every bundled one.
fn scenes_or_bundled(asked: &[PathBuf]) -> Result<Vec<PathBuf>> {
    if !asked.is_empty() {
        return Ok(asked.to_vec());
    }
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes");
    let mut found: Vec<PathBuf> = std::fs::read_dir(&dir)
        .with_context(|| format!("listing the bundled scenes in {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    found.sort();
    Ok(found)
}

fn bench_calibrate(args: CalibrateArgs) -> Result<()> {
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
        host_tool::tools::calibrate::calibrate(&target, &measured_on, &runs, args.patch, |line| println!("{line}"))?;
    model.command = std::env::args()
        .skip(1)
        .fold("raychain".to_string(), |a, b| a + " " + &b);
    write_json(&args.output, serde_json::to_string_pretty(&model)?)?;
    println!("wrote {}", args.output.display());
    Ok(())
}

fn write_json(path: &std::path::Path, json: String) -> Result<()> {
    host_tool::output::write_atomic(path, (json + "\n").as_bytes())
}

fn bench_ratio(args: RatioArgs) -> Result<()> {
    let mut scene = Scene::load(&args.scene)?;
    if let Some((w, h)) = args.size {
        scene.set_size(w, h);
    }
    let base = host_tool::tools::bench::VirtualSettings {
        patch: args.patch,
        ..Default::default()
    };
    println!(
        "{} {}x{}, patch {}: one slot a node, 2n requests (the paper's unbuffered chain)",
        args.scene.display(),
        scene.width(),
        scene.height(),
        args.patch
    );
    if !(args.ratio > 0.0 && args.ratio < 100.0) {
        bail!("--ratio must be above 0 and below 100, got {}", args.ratio);
    }
    println!(
        "{:>5} {:>12} {:>14} {:>8} {:>7} {:>9} {:>17}",
        "nodes", "host wait ms", "compute/trip", "speedup", "(N+1)/2", "deviation", "1+(N-1)r/(1+r)"
    );
    let points = host_tool::tools::ratio::unbuffered_ratio(&scene, &base, &args.nodes, args.ratio, |p| {
        println!(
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
    println!("worst deviation from (N+1)/2: {:.1}%", worst * 100.0);
    if let Some(path) = &args.json {
        write_json(path, serde_json::to_string_pretty(&points)?)?;
    }
    Ok(())
}

fn bench_chain(args: ChainCheckArgs) -> Result<()> {
    let mut scene = Scene::load(&args.scene)?;
    if let Some((w, h)) = args.size {
        scene.set_size(w, h);
    }
    let number = match args.number {
        Number::F32 => protocol::NumberFormat::F32,
        Number::Fixed => protocol::NumberFormat::Fixed16,
        Number::Auto => bail!("--number auto is not a setting both chains can share; give f32 or fixed"),
    };
    if args.nodes.is_empty() || args.nodes.contains(&0) {
        bail!("--nodes needs chain sizes of at least 1, like 1,2,4");
    }
    let base = host_tool::tools::bench::VirtualSettings {
        baud: args.baud,
        patch: args.patch,
        number,
        ..host_tool::tools::bench::VirtualSettings::default()
    };
    let pico = Rp2040Config {
        bootrom: args.rp2040_bootrom.clone(),
        baud: args.baud,
        ..Rp2040Config::new(1)
    };
    println!(
        "{} {}x{} {number:?}, patch {}, {} baud",
        args.scene.display(),
        scene.width(),
        scene.height(),
        args.patch,
        args.baud
    );
    println!(
        "{:>5} {:>11} {:>10} {:>8} {:>14} {:>14} {:>8}",
        "nodes", "emulated s", "virtual s", "ratio", "emul cyc/px", "model cyc/px", "picture"
    );
    let checks = host_tool::tools::lockstep::check(&scene, &pico, &base, &args.nodes, |c| {
        println!(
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
