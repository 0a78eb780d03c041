//! `raychain render`: a scene on a chain, drawn as it comes back.

use super::chain::ChainArgs;
use super::{load_sized, parse_size, write_json, Number, PatchArgs};
use anyhow::{bail, Result};
use clap::Args;
use host_tool::control::{Credits, Order};
use host_tool::output::{write_png, Preview};
use host_tool::{connect, run_render, RenderSettings};
use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::Duration;

#[derive(Args)]
pub struct RenderArgs {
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
    /// Patches each node takes at once (1 to 32): 2 is the paper's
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

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum CreditMode {
    Shared,
    RoundTrip,
    Paper,
}

impl CreditArgs {
    fn apply(&self, s: &mut RenderSettings, baud: u32) {
        s.slots = if self.no_buffer { 1 } else { self.slots };
        s.credits = match self.credits {
            CreditMode::Shared => Credits::Shared,
            CreditMode::RoundTrip => Credits::RoundTrip { baud },
            CreditMode::Paper => Credits::Paper,
        };
        s.encoding = self.patches.encoding.wire();
        s.shrink_tail = self.patches.shrink_tail;
        s.split_costly = self.patches.split_costly;
    }
}

pub fn run(args: RenderArgs) -> Result<()> {
    let scene = load_sized(&args.scene, args.size)?;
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
    let mut settings = RenderSettings {
        patch: args.patch,
        order: args.order,
        seed: args.seed,
        timing: args.chain.timing(),
        number: args.number.format(),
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
