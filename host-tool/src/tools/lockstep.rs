//! The virtual-time model checked at chain level against the lockstep
//! emulated Pico chain: the same scene, settings, baud and host code on
//! both, one priced by the cost model, the other running the real image
//! with every byte taking its bit times.

use super::bench::{run_virtual, scene_cost, VirtualSettings};
use crate::rp2040::Rp2040Config;
use crate::scene::Scene;
use crate::{connect, run_render, RenderSettings, Target};
use anyhow::{bail, Result};
use serde::Serialize;

/// One chain size on both.
#[derive(Debug, Clone, Serialize)]
pub struct ChainCheck {
    pub nodes: usize,
    /// The emulated chain's render, first request to last pixel, in emulated seconds.
    pub emulated_s: f64,
    /// The virtual chain's, in virtual seconds.
    pub virtual_s: f64,
    /// virtual over emulated.
    pub ratio: f64,
    /// Cycles a pixel the emulated nodes' timers measured, and the model's figure.
    pub emulated_cycles_per_pixel: f64,
    pub model_cycles_per_pixel: f64,
    /// Whether both gave the same picture.
    pub same_picture: bool,
}

/// The render settings a virtual run stands for.
pub fn render_settings(s: &VirtualSettings) -> RenderSettings {
    RenderSettings {
        schedule: s.schedule.clone(),
        number: Some(s.number),
        ..RenderSettings::default()
    }
}

/// Renders `scene` on `nodes` emulated Picos and on the virtual chain with
/// `base`'s settings, for each chain size.
pub fn check(
    scene: &Scene,
    pico: &Rp2040Config,
    base: &VirtualSettings,
    nodes: &[usize],
    mut progress: impl FnMut(&ChainCheck),
) -> Result<Vec<ChainCheck>> {
    if pico.baud != base.baud {
        bail!(
            "the emulated chain runs at {} baud but the model at {}",
            pico.baud,
            base.baud
        );
    }
    // Refuse a missing boot ROM before the virtual runs, not after.
    crate::rp2040::bootrom(pico.bootrom.as_deref())?;
    let cost = scene_cost(scene, base)?;
    let pixels = scene.width() as f64 * scene.height() as f64;
    let mut out = Vec::new();
    for &n in nodes {
        let v = run_virtual(
            scene,
            &VirtualSettings {
                nodes: n,
                ..base.clone()
            },
            &cost,
        )?;
        let mut c = connect(&Target::Rp2040(Rp2040Config {
            nodes: n,
            ..pico.clone()
        }))?;
        let e = run_render(&mut c, scene, &render_settings(base), |_, _, _| {})?;
        let check = ChainCheck {
            nodes: n,
            emulated_s: e.stats.wall_s,
            virtual_s: v.virtual_s,
            ratio: v.virtual_s / e.stats.wall_s,
            emulated_cycles_per_pixel: e.stats.cost.cycles_per_pixel.unwrap_or(0.0),
            model_cycles_per_pixel: cost.cycles as f64 / pixels,
            same_picture: e.rgb == v.rgb,
        };
        progress(&check);
        out.push(check);
    }
    Ok(out)
}
