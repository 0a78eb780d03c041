//! Accuracy: the f64 reference render, object-id buffers, and how far one
//! picture is from another: PSNR and NVIDIA's FLIP.

use anyhow::{bail, Result};
use firmware::node::Scene as Traced;
use firmware::trace::Tracer;
use protocol::World;
use serde::Serialize;

/// Renders `world` on the host in f64: the reference every method is judged by.
pub fn reference(world: &World) -> Result<Vec<u8>> {
    let t = Tracer::<f64>::new(world).map_err(|e| anyhow::anyhow!("the world model is unusable: {e:?}"))?;
    Ok(render_with(world, |x, y| t.pixel(x, y)))
}

/// Renders `world` in its own number format on the host, as the nodes do,
/// with the same code: the same bytes as a chain render.
pub fn host_render(world: &World) -> Result<Vec<u8>> {
    let t = Traced::new(world).map_err(|e| anyhow::anyhow!("the world model is unusable: {e:?}"))?;
    Ok(render_with(world, |x, y| t.pixel(x, y)))
}

/// [`host_render`] with every sphere tested for every primary ray
/// ([`Tracer::unculled`]), and the f64 reference likewise when `f64_reference`.
pub fn unculled_render(world: &World, f64_reference: bool) -> Result<Vec<u8>> {
    let bad = |e| anyhow::anyhow!("the world model is unusable: {e:?}");
    Ok(match (f64_reference, world.number) {
        (true, _) => {
            let t = Tracer::<f64>::new(world).map_err(bad)?.unculled();
            render_with(world, |x, y| t.pixel(x, y))
        }
        (false, protocol::NumberFormat::F32) => {
            let t = Tracer::<f32>::new(world).map_err(bad)?.unculled();
            render_with(world, |x, y| t.pixel(x, y))
        }
        (false, protocol::NumberFormat::Fixed16) => {
            let t = Tracer::<firmware::scalar::Q16>::new(world).map_err(bad)?.unculled();
            render_with(world, |x, y| t.pixel(x, y))
        }
    })
}

/// Renders `world` in f32 on the host with the textbook sphere test instead
/// of the robust one, to show what the robust one is for.
pub fn naive_f32_render(world: &World) -> Result<Vec<u8>> {
    let t = Tracer::<f32>::new(world)
        .map_err(|e| anyhow::anyhow!("the world model is unusable: {e:?}"))?
        .naive();
    Ok(render_with(world, |x, y| t.pixel(x, y)))
}

/// Whether every f32 radiance of the picture is a finite number.
pub fn f32_radiance_is_finite(world: &World) -> Result<bool> {
    let t = Tracer::<f32>::new(world).map_err(|e| anyhow::anyhow!("the world model is unusable: {e:?}"))?;
    Ok((0..world.height).all(|y| (0..world.width).all(|x| t.radiance(x, y).iter().all(|c| c.is_finite()))))
}

/// What the central ray of each pixel hits first, in `world`'s own number
/// format (see [`Tracer::first_hit`]); `f64` for the reference.
pub fn object_ids(world: &World, f64_reference: bool) -> Result<Vec<u8>> {
    let bad = |e| anyhow::anyhow!("the world model is unusable: {e:?}");
    let ids: Box<dyn Fn(u16, u16) -> u8> = if f64_reference {
        let t = Tracer::<f64>::new(world).map_err(bad)?;
        Box::new(move |x, y| t.first_hit(x, y))
    } else {
        let t = Traced::new(world).map_err(bad)?;
        Box::new(move |x, y| t.first_hit(x, y))
    };
    let mut out = Vec::with_capacity(world.width as usize * world.height as usize);
    for y in 0..world.height {
        for x in 0..world.width {
            out.push(ids(x, y));
        }
    }
    Ok(out)
}

fn render_with(world: &World, pixel: impl Fn(u16, u16) -> [u8; 3] + Sync) -> Vec<u8> {
    let (w, h) = (world.width as usize, world.height as usize);
    let mut rgb = vec![0u8; w * h * 3];
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let rows_per = h.div_ceil(threads).max(1);
    std::thread::scope(|s| {
        for (band, chunk) in rgb.chunks_mut(rows_per * w * 3).enumerate() {
            let pixel = &pixel;
            s.spawn(move || {
                for (i, px) in chunk.chunks_exact_mut(3).enumerate() {
                    let (x, y) = (i % w, band * rows_per + i / w);
                    px.copy_from_slice(&pixel(x as u16, y as u16));
                }
            });
        }
    });
    rgb
}

/// How far a picture is from the reference.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Comparison {
    /// Peak signal-to-noise ratio over all channels, in dB (infinite if equal).
    pub psnr_db: f64,
    pub max_abs: u8,
    pub mean_abs: f64,
    /// Share of pixels with some channel more than 2 levels off.
    pub off_by_more_than_2: f64,
    /// Share of pixels whose first hit is another object, when both object-id buffers are known.
    pub wrong_object: Option<f64>,
    /// Mean of the per-pixel LDR-FLIP error (0 = indistinguishable, 1 =
    /// as different as can be), when the picture's size is known.
    pub flip_mean: Option<f64>,
    /// 99th percentile of the per-pixel LDR-FLIP error.
    pub flip_p99: Option<f64>,
}

pub fn compare(reference: &[u8], other: &[u8], ids: Option<(&[u8], &[u8])>) -> Result<Comparison> {
    if reference.len() != other.len() || !reference.len().is_multiple_of(3) {
        bail!(
            "the pictures differ in size ({} and {} bytes)",
            reference.len(),
            other.len()
        );
    }
    let n = reference.len();
    let (mut sq, mut sum, mut max) = (0u64, 0u64, 0u8);
    let mut off = 0usize;
    for (a, b) in reference.chunks_exact(3).zip(other.chunks_exact(3)) {
        let mut worst = 0u8;
        for c in 0..3 {
            let d = a[c].abs_diff(b[c]);
            sq += d as u64 * d as u64;
            sum += d as u64;
            worst = worst.max(d);
        }
        max = max.max(worst);
        off += (worst > 2) as usize;
    }
    let mse = sq as f64 / n as f64;
    let psnr_db = if mse == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (255.0f64 * 255.0 / mse).log10()
    };
    let wrong_object = match ids {
        Some((a, b)) if a.len() == b.len() && a.len() * 3 == n => {
            Some(a.iter().zip(b).filter(|(x, y)| x != y).count() as f64 / a.len() as f64)
        }
        Some(_) => bail!("the object-id buffers do not match the pictures in size"),
        None => None,
    };
    Ok(Comparison {
        psnr_db,
        max_abs: max,
        mean_abs: sum as f64 / n as f64,
        off_by_more_than_2: off as f64 * 3.0 / n as f64,
        wrong_object,
        flip_mean: None,
        flip_p99: None,
    })
}

/// [`compare`], with FLIP too: that needs the pictures' shape, as its
/// filters are spatial.
pub fn compare_with_flip(
    reference: &[u8],
    other: &[u8],
    width: u32,
    height: u32,
    ids: Option<(&[u8], &[u8])>,
) -> Result<Comparison> {
    let mut c = compare(reference, other, ids)?;
    let f = flip(reference, other, width, height)?;
    (c.flip_mean, c.flip_p99) = (Some(f.mean), Some(f.p99));
    Ok(c)
}

/// NVIDIA's FLIP of two pictures, pooled.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Flip {
    /// Mean over the pixels: the single figure FLIP's authors recommend.
    pub mean: f64,
    /// 99th percentile over the pixels (nearest rank): the worst spots,
    /// which the mean of a mostly perfect picture hides.
    pub p99: f64,
}

/// LDR-FLIP (Andersson et al., "FLIP: A Difference Evaluator for
/// Alternating Images", HPG 2020) of two sRGB RGB888 pictures of
/// `width`×`height`, through the `nv-flip` crate, which builds NVIDIA's own
/// C++ implementation; viewed at its default 67 pixels a degree (a 0.7 m
/// wide 4K monitor from 0.7 m).
pub fn flip(reference: &[u8], other: &[u8], width: u32, height: u32) -> Result<Flip> {
    let n = width as usize * height as usize;
    if n == 0 || reference.len() != n * 3 || other.len() != n * 3 {
        bail!(
            "FLIP needs two {width}x{height} RGB pictures ({} bytes), got {} and {} bytes",
            n * 3,
            reference.len(),
            other.len()
        );
    }
    let image = |rgb: &[u8]| nv_flip::FlipImageRgb8::with_data(width, height, rgb);
    let map = nv_flip::flip(image(reference), image(other), nv_flip::DEFAULT_PIXELS_PER_DEGREE);
    let mut errors = map.to_vec();
    let mean = errors.iter().map(|&e| e as f64).sum::<f64>() / n as f64;
    // Pooled here rather than by the C++ pool, whose percentile indexes
    // one rank too far (the maximum for 100 pixels at 0.99).
    errors.sort_by(f32::total_cmp);
    let p99 = errors[(n * 99).div_ceil(100) - 1] as f64;
    Ok(Flip { mean, p99 })
}

/// Where the object ids of picture `png` are kept: `X.png` has `X.ids.png`.
pub fn ids_path(png: &std::path::Path) -> std::path::PathBuf {
    png.with_extension("ids.png")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn comparison_figures() {
        let a = vec![100u8; 30];
        assert_eq!(compare(&a, &a, None).unwrap().psnr_db, f64::INFINITY);
        let mut b = a.clone();
        b[0] = 110; // one channel of one pixel of ten, 10 levels off
        let c = compare(&a, &b, Some((&[1; 10], &[1, 2, 1, 1, 1, 1, 1, 1, 1, 1]))).unwrap();
        assert_eq!(c.max_abs, 10);
        assert!((c.mean_abs - 10.0 / 30.0).abs() < 1e-12);
        assert!((c.off_by_more_than_2 - 0.1).abs() < 1e-12);
        assert_eq!(c.wrong_object, Some(0.1));
        let mse: f64 = 100.0 / 30.0;
        assert!((c.psnr_db - 10.0 * (65025.0 / mse).log10()).abs() < 1e-9);
        assert!(compare(&a, &a[..27], None).is_err());
    }

    #[test]
    fn flip_of_identical_pictures_is_zero() {
        let a: Vec<u8> = (0..24 * 16 * 3).map(|i| (i * 37 % 256) as u8).collect();
        assert_eq!(flip(&a, &a, 24, 16).unwrap(), Flip { mean: 0.0, p99: 0.0 });
        let c = compare_with_flip(&a, &a, 24, 16, None).unwrap();
        assert_eq!((c.flip_mean, c.flip_p99), (Some(0.0), Some(0.0)));
        // Without the shape there is no FLIP, rather than a wrong one.
        assert_eq!(compare(&a, &a, None).unwrap().flip_mean, None);
    }

    #[test]
    fn flip_grows_with_the_change() {
        let a = vec![100u8; 32 * 32 * 3];
        let mut one = a.clone();
        one[(16 * 32 + 16) * 3] = 140; // one pixel's red, 40 levels up
        let mut many = one.clone();
        for px in many.chunks_exact_mut(3).step_by(7) {
            px[0] = 140;
        }
        let (f1, fm) = (flip(&a, &one, 32, 32).unwrap(), flip(&a, &many, 32, 32).unwrap());
        assert!(f1.mean > 0.0 && f1.mean < fm.mean, "{f1:?} {fm:?}");
        // The 99th percentile sees the one bad spot (FLIP's filters spread
        // it over its neighbours) that the mean of 1024 pixels dilutes.
        assert!(f1.p99 > 10.0 * f1.mean, "{f1:?}");
        assert!(flip(&a, &a[..30], 32, 32).is_err());
        assert!(flip(&a, &a, 16, 16).is_err());
    }

    /// FLIP's colour pipeline by hand, from the paper, for a picture of one
    /// colour: its filters leave a flat picture flat and find no edges or
    /// points in it, so the error is the colour error alone.
    fn flat_flip(a: [f64; 3], b: [f64; 3]) -> f64 {
        let linear = |c: f64| {
            if c <= 0.04045 {
                c / 12.92
            } else {
                ((c + 0.055) / 1.055).powf(2.4)
            }
        };
        // sRGB (D65) to CIELAB, then the Hunt effect: chroma fades with lightness.
        let lab = |rgb: [f64; 3]| {
            let [r, g, b] = rgb.map(linear);
            let xyz = [
                0.4124564 * r + 0.3575761 * g + 0.1804375 * b,
                0.2126729 * r + 0.7151522 * g + 0.0721750 * b,
                0.0193339 * r + 0.1191920 * g + 0.9503041 * b,
            ];
            let white = [0.9504700, 1.0, 1.0888300];
            let f = |t: f64| {
                let d = 6.0f64 / 29.0;
                if t > d * d * d {
                    t.cbrt()
                } else {
                    t / (3.0 * d * d) + 4.0 / 29.0
                }
            };
            let [fx, fy, fz] = [0, 1, 2].map(|i| f(xyz[i] / white[i]));
            let l = 116.0 * fy - 16.0;
            [l, 0.01 * l * 500.0 * (fx - fy), 0.01 * l * 200.0 * (fy - fz)]
        };
        let hyab = |x: [f64; 3], y: [f64; 3]| (x[0] - y[0]).abs() + (x[1] - y[1]).hypot(x[2] - y[2]);
        let (qc, pc, pt) = (0.7, 0.4, 0.95);
        let cmax = hyab(lab([0.0, 1.0, 0.0]), lab([0.0, 0.0, 1.0])).powf(qc);
        let e = hyab(lab(a), lab(b)).powf(qc);
        if e < pc * cmax {
            e * pt / (pc * cmax)
        } else {
            pt + (e - pc * cmax) / (cmax - pc * cmax) * (1.0 - pt)
        }
    }

    #[test]
    fn flip_of_flat_pictures_is_the_papers_colour_error() {
        for (a, b) in [
            ([0u8, 0, 0], [255u8, 255, 255]),
            ([200, 40, 40], [40, 40, 200]),
            ([90, 90, 90], [100, 90, 90]),
        ] {
            let flat = |c: [u8; 3]| c.repeat(20 * 12);
            let got = flip(&flat(a), &flat(b), 20, 12).unwrap();
            let want = flat_flip(a.map(|c| c as f64 / 255.0), b.map(|c| c as f64 / 255.0));
            assert!(
                (got.mean - want).abs() < 1e-4 && (got.p99 - want).abs() < 1e-4,
                "{a:?} {b:?}: {got:?}, paper {want:.4}"
            );
        }
    }
}
