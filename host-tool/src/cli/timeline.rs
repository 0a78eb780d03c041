//! `raychain bench timeline`: where one virtual render's time went, as
//! figures and a chart ([`host_tool::tools::timeline`]).

use super::schedule::ScheduleArgs;
use super::{load_sized, parse_size, write_json, Number};
use anyhow::{bail, Result};
use clap::Args;
use host_tool::out;
use std::path::PathBuf;

#[derive(Args)]
pub struct TimelineArgs {
    scene: PathBuf,
    /// The chain's length.
    #[arg(long, default_value_t = 64)]
    nodes: usize,
    #[arg(long, default_value_t = 1_000_000)]
    baud: u32,
    #[command(flatten)]
    schedule: ScheduleArgs,
    #[arg(long, value_enum, default_value_t = Number::F32)]
    number: Number,
    /// Image size, overriding the scene's.
    #[arg(long, value_name = "WxH", value_parser = parse_size)]
    size: Option<(u16, u16)>,
    /// The host link's use is summed over this many milliseconds.
    #[arg(long, default_value_t = 20)]
    bucket_ms: u32,
    /// Stretches of the chain the work is shown for.
    #[arg(long, default_value_t = 8)]
    groups: usize,
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
    /// The chart, as SVG; a PNG is written beside it.
    #[arg(short, long, default_value = "timeline.svg")]
    output: PathBuf,
}

pub fn run(args: TimelineArgs) -> Result<()> {
    use host_tool::tools::bench::{run_virtual, scene_cost, VirtualSettings};
    let scene = load_sized(&args.scene, args.size)?;
    let number = args.number.for_scene(&scene)?;
    super::bench::check_chain_sizes(&[args.nodes])?;
    super::chain::check_baud(args.baud)?;
    if args.bucket_ms == 0 || args.groups == 0 {
        bail!("--bucket-ms and --groups must be at least 1");
    }
    super::Outputs::new()
        .chart(&args.output, "the chart")
        .json(args.json.as_deref(), "--json")
        .reads([args.scene.as_path()], "the scene")
        .check()?;
    let s = VirtualSettings {
        nodes: args.nodes,
        ..super::bench::virtual_settings(&args.scene, &scene, &args.schedule, number, args.baud)?
    };
    let run = run_virtual(&scene, &s, &scene_cost(&scene, &s)?)?;
    let t = host_tool::tools::timeline::timeline(&run, args.baud, args.bucket_ms as f64 / 1000.0, args.groups);
    out!(
        "{} nodes: {:.3} s. No schedule beats {:.3} s (the compute spread evenly) or {:.3} s \
         (these results on the link); costliest first on links that take no time: {:.3} s",
        t.nodes,
        t.span_s,
        t.compute_s,
        t.link_s,
        t.free_links_s
    );
    out!(
        "host link carrying results, % of line rate, each {} ms:",
        args.bucket_ms
    );
    for (row, chunk) in t.link_use.chunks(10).enumerate() {
        let cells: Vec<String> = chunk.iter().map(|u| format!("{:>4.0}", u * 100.0)).collect();
        out!("  {:>7.3} s {}", row as f64 * 10.0 * t.bucket_s, cells.join(""));
    }
    out!(
        "{:>9} {:>8} {:>6} {:>6} {:>6} {:>8} {:>8}",
        "nodes",
        "patches",
        "busy",
        "idle",
        "held",
        "first s",
        "last s"
    );
    let at = |s: Option<f64>| s.map_or("-".into(), |s| format!("{s:.3}"));
    for g in &t.groups {
        out!(
            "{:>9} {:>8} {:>6.3} {:>6.3} {:>6.3} {:>8} {:>8}",
            format!("{}-{}", g.from, g.to),
            g.patches,
            g.busy,
            g.idle,
            g.held,
            at(g.first_s),
            at(g.last_s)
        );
    }
    if let Some(path) = &args.json {
        write_json(path, serde_json::to_string_pretty(&t)?)?;
    }
    let title = format!(
        "{} {}x{}, {} boards, {:.3} s",
        args.scene.file_stem().unwrap_or_default().to_string_lossy(),
        scene.width(),
        scene.height(),
        t.nodes,
        t.span_s
    );
    let png = host_tool::tools::chart::draw_timeline(&t, &title, &args.output)?;
    out!("wrote {} and {}", args.output.display(), png.display());
    Ok(())
}
