//! `raychain render`: a scene on a chain, drawn as it comes back.

use super::chain::ChainArgs;
use super::schedule::ScheduleArgs;
use super::{load_sized, parse_size, write_json, Number};
use anyhow::Result;
use clap::Args;
use host_tool::out;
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
    #[arg(long, default_value_t = 20.0, value_parser = super::parse_stall_timeout)]
    stall_timeout: f64,
    /// The arithmetic the nodes render with.
    #[arg(long, value_enum, default_value_t = Number::F32)]
    number: Number,
    /// Largest predicted error a format may have, as a share of the scene's smallest feature.
    #[arg(long, default_value_t = host_tool::fit::DEFAULT_TARGET, value_parser = super::parse_target)]
    target: f64,
    /// Also write what each pixel's central ray hits first, as OUTPUT.ids.png.
    #[arg(long)]
    object_ids: bool,
    #[command(flatten)]
    schedule: ScheduleArgs,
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
    // Where the results go must take them, before any work is done.
    let mut outputs = super::Outputs::new().png(&output, "the output");
    if args.object_ids {
        outputs = outputs.png(&host_tool::quality::ids_path(&output), "the object ids");
    }
    outputs
        .json(args.stats_json.as_deref(), "--stats-json")
        .reads([args.scene.as_path()], "the scene")
        .check()?;
    let mut settings = RenderSettings {
        schedule: args.schedule.schedule(),
        timing: args.chain.timing(),
        number: args.number.format(),
        target: args.target,
        ..RenderSettings::default()
    };
    settings.timeouts.stall = Duration::from_secs_f64(args.stall_timeout);
    // An RP2040 has no FPU: the format the fit would choose for one.
    let number = scene.number_format(settings.number, settings.target, false)?;
    let target = args.chain.target_for(&scene, number)?;
    let mut connected = connect(&target)?;
    let live = !args.no_preview && std::io::stderr().is_terminal();
    let picture = live && std::io::stdout().is_terminal();
    let mut preview = live.then(|| Preview::new(scene.width(), scene.height(), picture));
    let (w, h) = (scene.width(), scene.height());
    let mut progressive_err = None;
    let rendered = run_render(&mut connected, &scene, &settings, |rgb, done, total| {
        if let Some(p) = &mut preview {
            p.update(rgb, done, total);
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
    out!("on {}", target.stands_for());
    out!("rendered in {:?}; wrote {}", rendered.world.number, output.display());
    if let Some(path) = &args.stats_json {
        let json = serde_json::to_string_pretty(&rendered.stats)?;
        write_json(path, json)?;
    }
    Ok(())
}
