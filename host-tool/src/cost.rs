//! What a pixel costs a board, without the board: the tracer run on a
//! counting number type, its operations weighted by a model calibrated
//! against the real firmware's cycle counts on an emulated RP2040 (or its
//! instruction counts under QEMU `-icount`).
//!
//! The virtual-time chain charges each pixel this cost, so its figures
//! follow the work each patch actually does (a mirror costs more than sky).

use anyhow::{bail, Result};
use firmware::scalar::{Scalar, Q16};
use firmware::trace::Tracer;
use protocol::{NumberFormat, World};
use serde::{Deserialize, Serialize};
use std::cell::Cell;
use std::cmp::Ordering;
use std::ops::{Add, Div, Mul, Neg, Sub};

/// Operations of one pixel, by kind.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Ops {
    /// Pixels counted: 1 for one pixel, more for a patch's sum.
    pub pixels: u64,
    /// Rays traced: a pixel whose primary rays can meet nothing traces none.
    pub rays: u64,
    pub add: u64,
    pub mul: u64,
    /// Of the multiplies, those on the number type's slow path.
    pub wide_mul: u64,
    pub div: u64,
    pub sqrt: u64,
    pub rsqrt: u64,
    pub compare: u64,
    pub convert: u64,
}

impl Ops {
    pub const KINDS: [&'static str; Ops::N] = [
        "pixel", "ray", "add", "mul", "wide mul", "div", "sqrt", "rsqrt", "compare", "convert",
    ];
    /// How many kinds: the features of a fit.
    pub const N: usize = 10;

    /// The counts as features of the fit, led by the pixels themselves.
    pub fn features(&self) -> [f64; Ops::N] {
        [
            self.pixels as f64,
            self.rays as f64,
            self.add as f64,
            self.mul as f64,
            self.wide_mul as f64,
            self.div as f64,
            self.sqrt as f64,
            self.rsqrt as f64,
            self.compare as f64,
            self.convert as f64,
        ]
    }

    fn sum(&mut self, o: &Ops) {
        self.pixels += o.pixels;
        self.rays += o.rays;
        self.add += o.add;
        self.mul += o.mul;
        self.wide_mul += o.wide_mul;
        self.div += o.div;
        self.sqrt += o.sqrt;
        self.rsqrt += o.rsqrt;
        self.compare += o.compare;
        self.convert += o.convert;
    }
}

thread_local! {
    static OPS: Cell<Ops> = Cell::new(Ops::default());
}

fn count(f: impl FnOnce(&mut Ops)) {
    OPS.with(|c| {
        let mut o = c.get();
        f(&mut o);
        c.set(o);
    });
}

/// `S` with every operation counted.
#[derive(Debug, Clone, Copy)]
pub struct Counted<S>(pub S);

macro_rules! counted_op {
    ($tr:ident, $f:ident, $kind:ident) => {
        impl<S: Scalar> $tr for Counted<S> {
            type Output = Self;
            fn $f(self, o: Self) -> Self {
                count(|c| c.$kind += 1);
                Counted(self.0.$f(o.0))
            }
        }
    };
}
counted_op!(Add, add, add);
counted_op!(Sub, sub, add);
counted_op!(Div, div, div);

impl<S: Scalar> Mul for Counted<S> {
    type Output = Self;
    fn mul(self, o: Self) -> Self {
        count_mul(self.0.mul_is_wide(o.0));
        Counted(self.0 * o.0)
    }
}

/// A multiply, and whether it took the slow path.
fn count_mul(wide: bool) {
    count(|c| {
        c.mul += 1;
        c.wide_mul += wide as u64;
    });
}

impl<S: Scalar> Neg for Counted<S> {
    type Output = Self;
    fn neg(self) -> Self {
        count(|c| c.add += 1);
        Counted(-self.0)
    }
}

impl<S: Scalar> PartialEq for Counted<S> {
    fn eq(&self, o: &Self) -> bool {
        count(|c| c.compare += 1);
        self.0 == o.0
    }
}

impl<S: Scalar> PartialOrd for Counted<S> {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        count(|c| c.compare += 1);
        self.0.partial_cmp(&o.0)
    }
}

impl<S: Scalar> Scalar for Counted<S> {
    const ZERO: Self = Counted(S::ZERO);
    const ONE: Self = Counted(S::ONE);
    fn from_f32(v: f32) -> Self {
        count(|c| c.convert += 1);
        Counted(S::from_f32(v))
    }
    fn from_i32(v: i32) -> Self {
        count(|c| c.convert += 1);
        Counted(S::from_i32(v))
    }
    fn sqrt(self) -> Self {
        count(|c| c.sqrt += 1);
        Counted(self.0.sqrt())
    }
    fn rsqrt(self) -> Self {
        count(|c| c.rsqrt += 1);
        Counted(self.0.rsqrt())
    }
    fn floor_i32(self) -> i32 {
        count(|c| c.convert += 1);
        self.0.floor_i32()
    }
    fn to_u8(self) -> u8 {
        count(|c| c.convert += 1);
        self.0.to_u8()
    }
}

/// `tracer`'s pixel, each ray it traces counted (the tracer calls
/// `between` once a ray).
fn traced_pixel<S: Scalar>(tracer: &Tracer<Counted<S>>, px: u16, py: u16) -> [u8; 3] {
    tracer.pixel_with(px, py, &mut || count(|o| o.rays += 1))
}

/// Counts the operations of every pixel of `world`, in its own number
/// format, row by row.
pub fn count_ops(world: &World) -> Result<Vec<Ops>> {
    let mut out = Vec::with_capacity(world.width as usize * world.height as usize);
    each_pixel_ops(world, 0..world.height, |o| out.push(o))?;
    Ok(out)
}

/// The operations of each pixel of rows `rows` of `world`, in order, to `f`.
fn each_pixel_ops(world: &World, rows: std::ops::Range<u16>, f: impl FnMut(Ops)) -> Result<()> {
    fn run<S: Scalar>(world: &World, rows: std::ops::Range<u16>, mut f: impl FnMut(Ops)) -> Result<()> {
        let tracer =
            Tracer::<Counted<S>>::new(world).map_err(|e| anyhow::anyhow!("the world model is unusable: {e:?}"))?;
        for py in rows {
            for px in 0..world.width {
                OPS.with(|c| c.set(Ops::default()));
                traced_pixel(&tracer, px, py);
                f(Ops {
                    pixels: 1,
                    ..OPS.with(|c| c.get())
                });
            }
        }
        Ok(())
    }
    match world.number {
        NumberFormat::F32 => run::<f32>(world, rows, f),
        NumberFormat::Fixed16 => run::<Q16>(world, rows, f),
    }
}

/// Instructions of each kind of operation, fitted per number format.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct FormatModel {
    /// Weights in [`Ops::KINDS`] order: instructions per operation.
    pub weights: [f64; Ops::N],
    /// How well the fit matches QEMU on the calibration patches.
    pub fit: FitQuality,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct FitQuality {
    pub patches: usize,
    pub r_squared: f64,
    /// Median and worst error of a patch's predicted instructions.
    pub median_error: f64,
    pub worst_error: f64,
    /// Error of the predicted total, per calibration run.
    pub total_error: Vec<(String, f64)>,
}

/// The calibrated model: how `raychain bench calibrate` measured it.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CostModel {
    /// The firmware build and machine counted.
    pub measured_on: String,
    pub command: String,
    pub f32: FormatModel,
    pub fixed16: FormatModel,
}

/// The model shipped with raychain (from `raychain bench calibrate`).
pub const CALIBRATED: &str = include_str!("../cost-model.json");

impl CostModel {
    pub fn calibrated() -> Result<CostModel> {
        Ok(serde_json::from_str(CALIBRATED)?)
    }

    pub fn format(&self, number: NumberFormat) -> &FormatModel {
        match number {
            NumberFormat::F32 => &self.f32,
            NumberFormat::Fixed16 => &self.fixed16,
        }
    }

    /// What every pixel of `world` costs, row by row, in the unit the model
    /// was fitted to (cycles of an RP2040): priced on every core, in bands
    /// of rows, and only the costs kept (an 8192×8192 scene's operation
    /// counts alone would take 5 GB).
    pub fn pixel_cost(&self, world: &World) -> Result<Vec<u64>> {
        let w = self.format(world.number).weights;
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get()).min(64) as u32;
        let band = (world.height as u32).div_ceil(threads).max(1);
        let bands: Vec<std::ops::Range<u16>> = (0..world.height as u32)
            .step_by(band as usize)
            .map(|y| y as u16..(y + band).min(world.height as u32) as u16)
            .collect();
        let priced: Vec<Result<Vec<u64>>> = std::thread::scope(|scope| {
            let handles: Vec<_> = bands
                .iter()
                .map(|rows| {
                    let rows = rows.clone();
                    scope.spawn(move || {
                        let mut costs = Vec::with_capacity(rows.len() * world.width as usize);
                        each_pixel_ops(world, rows, |o| costs.push(predict(&w, &o).round().max(1.0) as u64))?;
                        Ok(costs)
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| {
                    h.join()
                        .unwrap_or_else(|_| Err(anyhow::anyhow!("pricing a band of rows failed")))
                })
                .collect()
        });
        let mut out = Vec::with_capacity(world.width as usize * world.height as usize);
        for band in priced {
            out.extend(band?);
        }
        Ok(out)
    }
}

/// A rough cost of each patch: its corner and centre pixels (every pixel of
/// a patch of up to [`PROBE_ALL`]), counted and priced by the calibrated
/// model (by raw operation counts without one). Cheap next to the render:
/// five pixels a patch, on the PC, and the small pieces that costly
/// patches are cut into are priced exactly.
pub const PROBE_ALL: u32 = 16;

/// A patch as [`estimate_patches`] sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PatchEstimate {
    /// Cycles on the modelled board.
    pub cycles: f64,
    /// Every probe came out the same colour: likely one flat colour, which
    /// a compressing pixel code takes in a few bytes.
    pub flat: bool,
}

pub fn estimate_patches(world: &World, patches: &[(u16, u16, u8, u8)]) -> Vec<PatchEstimate> {
    fn run<S: Scalar>(
        world: &World,
        patches: &[(u16, u16, u8, u8)],
        weights: [f64; Ops::N],
    ) -> Option<Vec<PatchEstimate>> {
        let tracer = Tracer::<Counted<S>>::new(world).ok()?;
        Some(
            patches
                .iter()
                .map(|&(x, y, w, h)| {
                    let (r, b) = (x + w as u16 - 1, y + h as u16 - 1);
                    let probes: Vec<(u16, u16)> = if (w as u32 * h as u32) <= PROBE_ALL {
                        (y..=b).flat_map(|py| (x..=r).map(move |px| (px, py))).collect()
                    } else {
                        vec![(x, y), (r, y), (x, b), (r, b), ((x + r) / 2, (y + b) / 2)]
                    };
                    let mut ops = Ops::default();
                    let mut colours = Vec::with_capacity(probes.len());
                    for &(px, py) in &probes {
                        OPS.with(|c| {
                            c.set(Ops {
                                pixels: 1,
                                ..Ops::default()
                            })
                        });
                        colours.push(traced_pixel(&tracer, px, py));
                        ops.sum(&OPS.with(|c| c.get()));
                    }
                    PatchEstimate {
                        cycles: predict(&weights, &ops) * (w as f64 * h as f64) / probes.len() as f64,
                        flat: colours.windows(2).all(|p| p[0] == p[1]),
                    }
                })
                .collect(),
        )
    }
    let weights = CostModel::calibrated().map_or([1.0; Ops::N], |m| m.format(world.number).weights);
    let cost = match world.number {
        NumberFormat::F32 => run::<f32>(world, patches, weights),
        NumberFormat::Fixed16 => run::<Q16>(world, patches, weights),
    };
    let unknown = PatchEstimate {
        cycles: 0.0,
        flat: false,
    };
    cost.unwrap_or_else(|| vec![unknown; patches.len()])
}

pub fn predict(weights: &[f64; Ops::N], ops: &Ops) -> f64 {
    weights.iter().zip(ops.features()).map(|(w, f)| w * f).sum()
}

/// The operations of a rectangle of the image.
pub fn patch_ops(per_pixel: &[Ops], width: u16, (x, y, w, h): (u16, u16, u8, u8)) -> Ops {
    let mut sum = Ops::default();
    for py in y..y + h as u16 {
        for px in x..x + w as u16 {
            sum.sum(&per_pixel[py as usize * width as usize + px as usize]);
        }
    }
    sum
}

/// Least squares with non-negative weights (an operation cannot save
/// instructions): solve, drop the most negative weight, solve again.
pub fn fit_weights(rows: &[([f64; Ops::N], f64)]) -> Result<[f64; Ops::N]> {
    let mut active: Vec<usize> = (0..Ops::N).collect();
    loop {
        let k = active.len();
        if k == 0 || rows.len() < k {
            bail!("too few calibration patches ({}) for {k} weights", rows.len());
        }
        // Columns are scaled to unit size, so counts in the millions and a
        // per-pixel one can share a system.
        let scale: Vec<f64> = active
            .iter()
            .map(|&j| rows.iter().map(|(f, _)| f[j] * f[j]).sum::<f64>().sqrt().max(1e-9))
            .collect();
        let mut a = vec![vec![0.0; k + 1]; k];
        for (f, y) in rows {
            for r in 0..k {
                let fr = f[active[r]] / scale[r];
                for c in 0..k {
                    a[r][c] += fr * f[active[c]] / scale[c];
                }
                a[r][k] += fr * y;
            }
        }
        // A little ridge keeps kinds that never occur (or always together) solvable.
        for (r, row) in a.iter_mut().enumerate() {
            row[r] += 1e-9;
        }
        let x = solve(a)?;
        let w: Vec<f64> = x.iter().zip(&scale).map(|(v, s)| v / s).collect();
        match w
            .iter()
            .enumerate()
            .filter(|(_, v)| **v < 0.0)
            .min_by(|a, b| a.1.total_cmp(b.1))
        {
            Some((i, _)) => {
                active.remove(i);
            }
            None => {
                let mut out = [0.0; Ops::N];
                for (i, &j) in active.iter().enumerate() {
                    out[j] = w[i];
                }
                return Ok(out);
            }
        }
    }
}

/// Gaussian elimination with partial pivoting on an augmented matrix.
fn solve(mut a: Vec<Vec<f64>>) -> Result<Vec<f64>> {
    let n = a.len();
    for c in 0..n {
        let p = (c..n)
            .max_by(|&i, &j| a[i][c].abs().total_cmp(&a[j][c].abs()))
            .unwrap_or(c);
        if a[p][c].abs() < 1e-15 {
            bail!("the calibration cannot tell the operation kinds apart");
        }
        a.swap(c, p);
        let pivot = a[c].clone();
        for (r, row) in a.iter_mut().enumerate() {
            if r != c {
                let f = row[c] / pivot[c];
                for (x, pv) in row.iter_mut().zip(&pivot).skip(c) {
                    *x -= f * pv;
                }
            }
        }
    }
    Ok((0..n).map(|i| a[i][n] / a[i][i]).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fit_recovers_known_weights() {
        let truth = [500.0, 150.0, 20.0, 45.0, 90.0, 300.0, 0.0, 0.0, 6.0, 30.0];
        let mut seed = 12345u64;
        let mut next = |scale: f64| {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (seed >> 33) as f64 / (1u64 << 31) as f64 * scale
        };
        let rows: Vec<([f64; Ops::N], f64)> = (0..40)
            .map(|_| {
                let mut f = [
                    64.0,
                    0.0,
                    1000.0 + next(500.0),
                    800.0 + next(400.0),
                    0.0,
                    next(20.0),
                    0.0,
                    0.0,
                    300.0 + next(100.0),
                    50.0 + next(50.0),
                ];
                // Drawn last, so the other kinds see the draws they always had.
                f[4] = next(100.0);
                f[1] = 64.0 + next(128.0);
                let y = truth.iter().zip(f).map(|(w, v)| w * v).sum();
                (f, y)
            })
            .collect();
        let w = fit_weights(&rows).unwrap();
        for (a, b) in w.iter().zip(truth) {
            assert!((a - b).abs() < 1e-3 * b.max(1.0), "{w:?}");
        }
    }

    fn same_pixels<S: Scalar>(world: &World) {
        let (plain, counted) = (
            Tracer::<S>::new(world).unwrap(),
            Tracer::<Counted<S>>::new(world).unwrap(),
        );
        for (x, y) in (0..world.height).flat_map(|y| (0..world.width).map(move |x| (x, y))) {
            assert_eq!(plain.pixel(x, y), counted.pixel(x, y), "pixel {x},{y}");
        }
    }

    #[test]
    fn counting_does_not_change_the_picture() {
        let mut scene = crate::scene::Scene::load(std::path::Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../scenes/whitted.toml"
        )))
        .unwrap();
        scene.set_size(24, 16);
        for number in [NumberFormat::F32, NumberFormat::Fixed16] {
            let world = scene.world(number).unwrap();
            match number {
                NumberFormat::F32 => same_pixels::<f32>(&world),
                NumberFormat::Fixed16 => same_pixels::<Q16>(&world),
            }
            let ops = count_ops(&world).unwrap();
            assert_eq!(ops.len(), 24 * 16);
            // The mirror and glass spheres cost more than the sky.
            let (min, max) = ops
                .iter()
                .map(|o| o.mul)
                .fold((u64::MAX, 0), |(a, b), m| (a.min(m), b.max(m)));
            assert!(min > 0 && max > 3 * min, "{min} {max}");
        }
    }
}

#[cfg(test)]
mod shipped {
    use super::*;

    /// The model raychain is built with fits the real firmware closely. The
    /// worst patch is the lightest kind, background that meets nothing,
    /// into which a link's interrupt falls: in 4×4 patches that was 16.7%
    /// of one in Q16.16, which is why the model is fitted in 8×8 patches.
    #[test]
    fn the_shipped_model_was_calibrated_and_fits() {
        let m = CostModel::calibrated().unwrap();
        assert!(m.measured_on.contains("rp2040js") && m.command.contains("calibrate --on rp2040"));
        for f in [&m.f32, &m.fixed16] {
            assert!(
                f.fit.patches >= 64 && f.fit.r_squared > 0.999 && f.fit.median_error < 0.02 && f.fit.worst_error < 0.1,
                "{:?}",
                f.fit
            );
            assert!(
                f.fit.total_error.iter().all(|(_, e)| e.abs() < 0.01),
                "{:?}",
                f.fit.total_error
            );
        }
    }
}
