//! `raychain chart`: accuracy against cost for every method, scene and
//! target, measured under QEMU and on the emulated RP2040.

use super::{parse_size, scenes_or_bundled, write_json};
use anyhow::{Context, Result};
use clap::Args;
use host_tool::out;
use host_tool::qemu::{Machine, QemuConfig};
use host_tool::rp2040::Rp2040Config;
use host_tool::scene::Scene;
use host_tool::{connect, run_render, RenderSettings, Target};
use std::path::PathBuf;

#[derive(Args)]
pub struct ChartArgs {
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
    /// The RP2040 boot ROM (or RAYCHAIN_RP2040_BOOTROM), for the chip's series.
    #[arg(long, value_name = "FILE")]
    rp2040_bootrom: Option<PathBuf>,
}

pub fn run(args: ChartArgs) -> Result<()> {
    use host_tool::tools::chart::Point;
    use protocol::NumberFormat;
    super::Outputs::new()
        .chart(&args.output, "the chart")
        .json(args.json.as_deref(), "--json")
        .reads(args.scenes.iter().map(PathBuf::as_path), "the scene")
        .check()?;
    host_tool::tools::chart::load_font()?;
    // The real chip's cycles too, when its boot ROM is at hand.
    let rom = host_tool::rp2040::bootrom(args.rp2040_bootrom.as_deref());
    if let Err(e) = &rom {
        out!("no RP2040 series: {e:#}");
    }
    let scenes = scenes_or_bundled(&args.scenes)?;
    let mut points = Vec::new();
    out!(
        "{:<14} {:<8} {:<30} {:>14} {:>9} {:>10}",
        "scene",
        "method",
        "target",
        "cost/pixel",
        "PSNR dB",
        "FLIP mean"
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
                out!("{name:<14} {method:<8} refused: {e:#}");
                continue;
            }
            let mut targets: Vec<(Target, &str)> = [Machine::An385, Machine::An386]
                .into_iter()
                .map(|m| {
                    let cfg = QemuConfig::new(1, m);
                    let short = if cfg.target.starts_with("thumbv6m") {
                        "thumbv6m (M0+, no FPU), QEMU"
                    } else {
                        "thumbv7em-hf (M4F), QEMU"
                    };
                    (Target::Qemu(cfg), short)
                })
                .collect();
            if rom.is_ok() {
                let pico = Rp2040Config {
                    bootrom: args.rp2040_bootrom.clone(),
                    ..Rp2040Config::new(1)
                };
                targets.push((Target::Rp2040(pico), "RP2040 cycles (rp2040js)"));
            }
            for (target, short) in targets {
                let mut c = connect(&target)?;
                let settings = RenderSettings {
                    number: Some(number),
                    ..RenderSettings::default()
                };
                let r = run_render(&mut c, &scene, &settings, |_, _, _| {})?;
                let cost = r.stats.cost.either().context("the target counted no work")?;
                let (w, h) = (r.width as u32, r.height as u32);
                let q = host_tool::quality::compare_with_flip(&truth, &r.rgb, w, h, None)?;
                let psnr_db = q.psnr_db.is_finite().then_some(q.psnr_db);
                let flip_mean = q.flip_mean.unwrap_or(0.0);
                out!(
                    "{name:<14} {method:<8} {short:<30} {cost:>14.0} {:>9} {flip_mean:>10.6}",
                    psnr_db.map_or("identical".into(), |p| format!("{p:.2}"))
                );
                points.push(Point {
                    scene: name.clone(),
                    method: method.into(),
                    target: short.into(),
                    cost_per_pixel: cost,
                    psnr_db,
                    flip_mean,
                });
            }
        }
    }
    let png = host_tool::tools::chart::draw(&points, &args.output)?;
    out!("wrote {} and {}", args.output.display(), png.display());
    if let Some(path) = &args.json {
        write_json(path, serde_json::to_string_pretty(&points)?)?;
    }
    Ok(())
}
