//! Model no more than a scene needs: fit the world to the number format,
//! choose epsilons from the format's resolution, and pick the cheapest
//! format whose predicted error meets the target.
//!
//! Ray tracing without light falloff is invariant under uniform scale and
//! translation, so a scene can be moved and shrunk until its box fills the
//! comfortable part of the format's range, and the picture is the same.

use anyhow::{bail, Result};
use firmware::scalar::Q16;
use protocol::{NumberFormat, World};

/// Half the side of the box a Q16.16 scene is fitted into. Squared lengths
/// of up to 22 times this stay inside ±32768, so shading far beyond the box
/// (a floor to the horizon) still does not overflow.
pub const FIXED_HALF_EXTENT: f64 = 8.0;
/// f32 keeps 24 significant bits.
const F32_EPSILON: f64 = 1.0 / 16_777_216.0;
/// Largest predicted error, as a share of the feature it lands on, that a
/// format may have and still be chosen. Set from the stability suite: the
/// cases accepted under it meet 50 dB (f32) and 40 dB (Q16.16).
pub const DEFAULT_TARGET: f64 = 1.0 / 256.0;

/// What the error prediction needs to know of a scene.
#[derive(Debug, Clone)]
pub struct Metrics {
    pub bounds: Bounds,
    /// The smallest length the picture depends on.
    pub smallest_feature: f64,
    /// The largest distance-to-size ratio of a feature seen from the eye: a
    /// direction error of δ radians moves a hit by δ times the distance.
    pub angular_ratio: f64,
    /// The feature with that ratio, as an error names it (`sphere[2], line 14`).
    pub angular_at: String,
    /// The largest image edge times the samples per pixel edge: primary
    /// rays are placed with integers up to twice this.
    pub sample_span: u32,
    /// The angle between neighbouring primary samples at the image's
    /// centre, in radians, and where the field of view that sets it is
    /// written (`camera.fov at line 16`).
    pub sample_step: f64,
    pub sample_step_at: String,
    /// The light farthest from the box's centre, in half extents of the
    /// box: which light, and how far.
    pub light_reach: Option<(usize, f64)>,
}

/// How far from the centre of its box, in half extents, Q16.16 can place a
/// light: shading squares the distance from a surface to each light, and
/// the box is fitted into ±[`FIXED_HALF_EXTENT`], so at 20 half extents
/// (160) plus the box itself the square still stays inside ±32768.
/// Moving a farther light in to this distance would turn its direction by
/// up to 1/20 radian across the box, far beyond any pixel's tolerance, so
/// such a scene is refused in fixed point rather than moved.
pub const FIXED_LIGHT_REACH: f64 = 20.0;

/// Whether `number` can place every light: see [`FIXED_LIGHT_REACH`].
fn places_lights(number: NumberFormat, m: &Metrics) -> bool {
    number != NumberFormat::Fixed16 || m.light_reach.is_none_or(|(_, r)| r <= FIXED_LIGHT_REACH)
}

/// Whether `number` can place every primary ray: Q16.16 holds integers
/// below 32 768 only.
fn places_rays(number: NumberFormat, m: &Metrics) -> bool {
    number != NumberFormat::Fixed16 || 2 * m.sample_span as u64 + 1 < 32_768
}

/// An axis-aligned box.
#[derive(Debug, Clone, Copy)]
pub struct Bounds {
    lo: [f64; 3],
    hi: [f64; 3],
}

impl Bounds {
    pub fn new(p: [f64; 3]) -> Self {
        Bounds { lo: p, hi: p }
    }
    pub fn add(&mut self, p: [f64; 3]) {
        for (i, v) in p.into_iter().enumerate() {
            self.lo[i] = self.lo[i].min(v);
            self.hi[i] = self.hi[i].max(v);
        }
    }
    pub fn center(&self) -> [f64; 3] {
        [0, 1, 2].map(|i| (self.lo[i] + self.hi[i]) / 2.0)
    }
    pub fn half_extent(&self) -> f64 {
        (0..3).map(|i| (self.hi[i] - self.lo[i]) / 2.0).fold(1e-12, f64::max)
    }
    /// Largest coordinate magnitude inside the box.
    pub fn reach(&self) -> f64 {
        (0..3)
            .map(|i| self.lo[i].abs().max(self.hi[i].abs()))
            .fold(1e-12, f64::max)
    }
}

/// The smallest length a format tells apart in a scene placed in `bounds`.
pub fn resolution(number: NumberFormat, bounds: &Bounds) -> f64 {
    match number {
        NumberFormat::F32 => bounds.reach() * F32_EPSILON,
        NumberFormat::Fixed16 => Q16::RESOLUTION * bounds.half_extent() / FIXED_HALF_EXTENT,
    }
}

/// The angle a unit direction in a format can be off by, in radians.
fn direction_error(number: NumberFormat) -> f64 {
    match number {
        NumberFormat::F32 => F32_EPSILON,
        NumberFormat::Fixed16 => Q16::RESOLUTION,
    }
}

/// Steps of a format's direction resolution that neighbouring samples must
/// be apart, or their rays come out the same and the picture in blocks.
const SAMPLE_STEP_RESOLUTIONS: f64 = 4.0;

/// Whether `number` tells neighbouring samples' rays apart: a field of view
/// narrow enough (1e-201 degrees is "between 0 and 180") sends every
/// primary ray of the picture along one direction.
fn resolves_samples(number: NumberFormat, m: &Metrics) -> bool {
    m.sample_step >= SAMPLE_STEP_RESOLUTIONS * direction_error(number)
}

/// Predicted error of `number` as a share of the feature it lands on: the
/// position error of the format's resolution on the smallest feature, plus
/// the direction error carried out to the farthest feature for its size.
pub fn predicted_error(number: NumberFormat, m: &Metrics) -> f64 {
    if !places_rays(number, m) || !places_lights(number, m) || !resolves_samples(number, m) {
        return f64::INFINITY;
    }
    resolution(number, &m.bounds) / m.smallest_feature.max(1e-300) + direction_error(number) * m.angular_ratio
}

/// Formats from cheapest to dearest: on an FPU f32 wins, elsewhere integer
/// arithmetic beats soft float by far (see the chart in the README).
pub fn cheapest_first(hard_float: bool) -> [NumberFormat; 2] {
    if hard_float {
        [NumberFormat::F32, NumberFormat::Fixed16]
    } else {
        [NumberFormat::Fixed16, NumberFormat::F32]
    }
}

/// The cheapest format that meets `target`, or why none does.
pub fn choose(m: &Metrics, target: f64, hard_float: bool) -> Result<NumberFormat> {
    for number in cheapest_first(hard_float) {
        if predicted_error(number, m) <= target {
            return Ok(number);
        }
    }
    refuse(m, target)
}

/// Checks that `number` can render the scene within `target`.
pub fn check(number: NumberFormat, m: &Metrics, target: f64) -> Result<()> {
    if predicted_error(number, m) <= target {
        return Ok(());
    }
    let why = verdict(number, m);
    match [NumberFormat::Fixed16, NumberFormat::F32]
        .into_iter()
        .find(|&n| predicted_error(n, m) <= target)
    {
        Some(other) => bail!(
            "{number:?} cannot render this scene within {target:.1e}: {why}; {other:?} can (--number auto picks it)"
        ),
        None => refuse(m, target).map(|_| ()),
    }
}

fn verdict(n: NumberFormat, m: &Metrics) -> String {
    if !places_lights(n, m) {
        let (i, r) = m.light_reach.unwrap_or_default();
        format!(
            "{n:?} cannot place light[{i}], {r:.0} times the scene's half extent from its centre (at most {FIXED_LIGHT_REACH})"
        )
    } else if !resolves_samples(n, m) {
        format!(
            "{n:?} cannot tell neighbouring samples' rays apart, {:.1e} radians apart by {} (it needs {:.1e})",
            m.sample_step,
            m.sample_step_at,
            SAMPLE_STEP_RESOLUTIONS * direction_error(n)
        )
    } else if places_rays(n, m) {
        format!("{n:?} is predicted {:.1e} off", predicted_error(n, m))
    } else {
        format!(
            "{n:?} cannot place {} sample positions across the image (at most 16 383)",
            m.sample_span
        )
    }
}

fn refuse(m: &Metrics, target: f64) -> Result<NumberFormat> {
    let each = [NumberFormat::Fixed16, NumberFormat::F32].map(|n| verdict(n, m));
    bail!(
        "no number format can render this scene within {target:.1e} of its smallest feature ({:.3e} in a scene reaching {:.3e}, seen at up to {:.3e} times its size, {}): {}",
        m.smallest_feature,
        m.bounds.reach(),
        m.angular_ratio,
        if m.angular_at.is_empty() { "from the eye" } else { &m.angular_at },
        each.join("; ")
    )
}

/// Moves and scales `w` for its number format and sets its epsilons.
/// f32 keeps the scene as written (its range is ample) and offsets rays in
/// proportion to the hit point's magnitude; Q16.16 gets the scene centred
/// and scaled into ±[`FIXED_HALF_EXTENT`] and an offset of a fixed number of
/// steps of its resolution.
pub fn fit(w: &mut World, bounds: Bounds) {
    match w.number {
        NumberFormat::F32 => {
            w.epsilon = (bounds.half_extent() * 1e-4) as f32;
            // A few hundred ulps of the hit point, whatever the scale.
            w.epsilon_rel = (F32_EPSILON * 256.0) as f32;
        }
        NumberFormat::Fixed16 => {
            let c = bounds.center();
            let s = FIXED_HALF_EXTENT / bounds.half_extent();
            let place = |p: &mut [f32; 3]| {
                for i in 0..3 {
                    p[i] = ((p[i] as f64 - c[i]) * s) as f32;
                }
            };
            place(&mut w.camera.eye);
            for sp in &mut w.spheres {
                place(&mut sp.center);
                sp.radius = (sp.radius as f64 * s) as f32;
            }
            for p in &mut w.planes {
                place(&mut p.point);
            }
            // A sun's direction is the same at any scale and place.
            for l in w.lights.iter_mut().filter(|l| !l.directional) {
                place(&mut l.position);
            }
            for m in &mut w.materials {
                if let Some(ch) = &mut m.checker {
                    ch.size = (ch.size as f64 * s) as f32;
                }
            }
            w.epsilon = (Q16::RESOLUTION * 64.0) as f32;
            w.epsilon_rel = 0.0;
        }
    }
}
