//! Accuracy: the f64 reference render, object-id buffers, and how far one
//! picture is from another.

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
    })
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
}
