//! Where each sphere can show on screen: the rectangle of pixels outside
//! which no primary ray meets it. A primary ray tests only the spheres
//! whose rectangle holds its pixel; on sparse's background, four sphere
//! tests that all missed were nearly the whole cost of a pixel.

use protocol::world::World;

/// Pixels `x0..=x1` by `y0..=y1`; a sphere that can show anywhere has them all.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PixelRect {
    pub x0: i32,
    pub x1: i32,
    pub y0: i32,
    pub y1: i32,
}

/// Pixels added on every side: the tracer's own rounding (f32, and Q16
/// far more) moves a silhouette by well under a pixel, and the bound is
/// worked out in f64.
const MARGIN: f64 = 2.0;

impl PixelRect {
    pub const ALL: PixelRect = PixelRect {
        x0: i32::MIN,
        x1: i32::MAX,
        y0: i32::MIN,
        y1: i32::MAX,
    };

    pub fn contains(&self, px: u16, py: u16) -> bool {
        let (x, y) = (px as i32, py as i32);
        self.x0 <= x && x <= self.x1 && self.y0 <= y && y <= self.y1
    }
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// The pixels of `w`'s image whose primary rays may meet the sphere at
/// `center` of `radius`; [`PixelRect::ALL`] where no bound is safe: the
/// camera's axes not square to each other, the sphere reaching behind the
/// eye, or any figure not finite.
///
/// A pixel's rays go along `forward + u·right + v·up` for (u, v) within
/// the pixel. For a given u they lie in the plane through the eye spanned
/// by `up` and `forward + u·right`; the sphere meets that plane only where
/// its centre lies within a radius of it, which bounds u by the roots of a
/// quadratic, and v likewise.
pub fn sphere_rect(w: &World, center: [f32; 3], radius: f32) -> PixelRect {
    let v64 = |v: [f32; 3]| v.map(|x| x as f64);
    let c = &w.camera;
    let (f, r, u) = (v64(c.forward), v64(c.right), v64(c.up));
    let len = |v| libm::sqrt(dot(v, v));
    let (lf, lr, lu) = (len(f), len(r), len(u));
    let square = |a, b, la: f64, lb: f64| libm::fabs(dot(a, b)) <= 1e-5 * la * lb;
    let usable =
        lf > 0.0 && lr > 0.0 && lu > 0.0 && square(f, r, lf, lr) && square(f, u, lf, lu) && square(r, u, lr, lu);
    if !usable {
        return PixelRect::ALL;
    }
    let eye = v64(c.eye);
    let q = [0, 1, 2].map(|k| center[k] as f64 - eye[k]);
    // The tracer squares the radius: a negative one is its magnitude.
    let rad = libm::fabs(radius as f64);
    let z = dot(q, f) / lf;
    // In front of the eye with room to spare (false for NaN too).
    let in_front = z > rad * 1.001 + 1e-9;
    if !in_front {
        return PixelRect::ALL;
    }
    // The range of image coordinate (u or v) whose planes come within the
    // radius of the centre, `x` along that axis of length `scale`.
    let range = |x: f64, scale: f64| {
        let (a, b) = (z * z - rad * rad, libm::sqrt(x * x + z * z - rad * rad));
        let k = lf / (a * scale);
        ((x * z - rad * b) * k, (x * z + rad * b) * k)
    };
    let (u0, u1) = range(dot(q, r) / lr, lr);
    let (v0, v1) = range(dot(q, u) / lu, lu);
    // Pixel px spans u from 2px/W - 1 to 2(px+1)/W - 1; row py spans v
    // from 1 - 2(py+1)/H to 1 - 2py/H.
    let (wd, ht) = (w.width as f64, w.height as f64);
    let bounds = [
        libm::floor((u0 + 1.0) * wd / 2.0 - MARGIN),
        libm::ceil((u1 + 1.0) * wd / 2.0 + MARGIN),
        libm::floor((1.0 - v1) * ht / 2.0 - MARGIN),
        libm::ceil((1.0 - v0) * ht / 2.0 + MARGIN),
    ];
    if !bounds.iter().all(|b| b.is_finite()) {
        return PixelRect::ALL;
    }
    let pixel = |b: f64| b.clamp(-1.0, 65536.0) as i32;
    PixelRect {
        x0: pixel(bounds[0]),
        x1: pixel(bounds[1]),
        y0: pixel(bounds[2]),
        y1: pixel(bounds[3]),
    }
}
