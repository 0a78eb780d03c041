//! `raychain chart`: accuracy against cost for every method, scene and
//! target, measured under QEMU.

use super::{parse_size, scenes_or_bundled, write_json};
use anyhow::{Context, Result};
use clap::Args;
use host_tool::qemu::{Machine, QemuConfig};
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
}

pub fn run(args: ChartArgs) -> Result<()> {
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
