//! The cost model fitted to the real firmware: every patch's operation
//! counts on the host against the work (instructions or cycles) it took on
//! an emulated board.

use crate::control::Schedule;
use crate::cost::{count_ops, fit_weights, patch_ops, predict, CostModel, FitQuality, FormatModel, Ops};
use crate::scene::Scene;
use anyhow::{anyhow, Result};
use protocol::{NumberFormat, PixelEncoding};

/// One calibration run: a scene rendered by the real firmware under QEMU.
pub struct CalibrationRun {
    pub name: String,
    pub scene: Scene,
}

/// Renders each scene on one emulated board of `target` (the thumbv6m build
/// under QEMU, or an emulated RP2040) in each number format, and fits the
/// operation weights to the work (instructions or cycles) each patch took.
pub fn calibrate(
    target: &crate::Target,
    measured_on: &str,
    runs: &[CalibrationRun],
    patch: u8,
    mut log: impl FnMut(&str),
) -> Result<CostModel> {
    let measured_on = measured_on.to_string();
    let mut models = Vec::new();
    for number in [NumberFormat::F32, NumberFormat::Fixed16] {
        let mut rows = Vec::new();
        let mut per_run = Vec::new();
        for run in runs {
            let mut c = crate::connect(target)?;
            let settings = crate::RenderSettings {
                number: Some(number),
                // Whole patches of one size: every row is priced alike.
                schedule: Schedule {
                    patch,
                    encoding: PixelEncoding::Qoi,
                    ..Schedule::paper()
                },
                ..crate::RenderSettings::default()
            };
            let r = crate::run_render(&mut c, &run.scene, &settings, |_, _, _| {})?;
            let ips = c
                .ticks
                .work_per_second()
                .ok_or_else(|| anyhow!("{measured_on}: the nodes' clocks count no work"))?;
            let hz = r.chain[0].tick_hz.max(1) as f64;
            let ops = count_ops(&r.world)?;
            let start = rows.len();
            for rec in &r.records {
                let rect = *r
                    .patches
                    .get(rec.patch as usize)
                    .ok_or_else(|| anyhow!("unknown patch {}", rec.patch))?;
                rows.push((patch_ops(&ops, r.width, rect.into()), rec.ticks as f64 / hz * ips));
            }
            per_run.push((run.name.clone(), start..rows.len()));
            log(&format!(
                "{} {number:?}: {} patches, {:.0} per pixel",
                run.name,
                r.records.len(),
                rows[start..].iter().map(|r| r.1).sum::<f64>() / (r.width as f64 * r.height as f64)
            ));
        }
        // Relative errors, not absolute: the heavy scene must not drown the
        // light ones, whose patches are the ones a tail is made of.
        let relative: Vec<([f64; Ops::N], f64)> = rows
            .iter()
            .map(|(o, y)| (o.features().map(|v| v / y.max(1.0)), 1.0))
            .collect();
        let weights = fit_weights(&relative)?;
        let predicted: Vec<f64> = rows.iter().map(|(o, _)| predict(&weights, o)).collect();
        let mean = rows.iter().map(|r| r.1).sum::<f64>() / rows.len() as f64;
        let ss_res: f64 = rows.iter().zip(&predicted).map(|(r, p)| (r.1 - p).powi(2)).sum();
        let ss_tot: f64 = rows.iter().map(|r| (r.1 - mean).powi(2)).sum();
        let mut errors: Vec<f64> = rows
            .iter()
            .zip(&predicted)
            .map(|(r, p)| ((p - r.1) / r.1).abs())
            .collect();
        errors.sort_by(f64::total_cmp);
        let total_error = per_run
            .into_iter()
            .map(|(name, range)| {
                let measured: f64 = rows[range.clone()].iter().map(|r| r.1).sum();
                let model: f64 = predicted[range].iter().sum();
                (name, model / measured - 1.0)
            })
            .collect();
        let fit = FitQuality {
            patches: rows.len(),
            r_squared: 1.0 - ss_res / ss_tot.max(1e-12),
            median_error: errors[errors.len() / 2],
            worst_error: *errors.last().unwrap_or(&0.0),
            total_error,
        };
        log(&format!(
            "{number:?} fit: R² {:.4}, patch error median {:.1}% worst {:.1}%",
            fit.r_squared,
            fit.median_error * 100.0,
            fit.worst_error * 100.0
        ));
        models.push(FormatModel { weights, fit });
    }
    let fixed16 = models.pop().ok_or_else(|| anyhow!("no fixed-point fit"))?;
    let f32 = models.pop().ok_or_else(|| anyhow!("no f32 fit"))?;
    Ok(CostModel {
        measured_on,
        command: String::new(),
        f32,
        fixed16,
    })
}
