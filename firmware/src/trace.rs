//! Whitted's ray tracer (1980): spheres and planes, point lights and suns with hard
//! shadows, ambient + diffuse + Phong specular shading, mirror reflection,
//! Snell refraction with total internal reflection, checkerboard planes and
//! a recursion limit.
//!
//! [`Tracer::new`] converts a [`World`] into the number type `S` once, so
//! the per-ray code does no conversions.

use crate::scalar::Scalar;
use crate::screen::{sphere_rect, PixelRect};
use heapless::Vec;
use protocol::world::{self, World, MAX_LIGHTS, MAX_MATERIALS, MAX_PLANES, MAX_SPHERES};

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct V3<S>(pub S, pub S, pub S);

impl<S: Scalar> V3<S> {
    fn from(v: world::Vec3) -> Self {
        V3(S::from_f32(v[0]), S::from_f32(v[1]), S::from_f32(v[2]))
    }
    fn splat(s: S) -> Self {
        V3(s, s, s)
    }
    fn dot(self, o: Self) -> S {
        self.0 * o.0 + self.1 * o.1 + self.2 * o.2
    }
    fn cross(self, o: Self) -> Self {
        V3(
            self.1 * o.2 - self.2 * o.1,
            self.2 * o.0 - self.0 * o.2,
            self.0 * o.1 - self.1 * o.0,
        )
    }
    fn scale(self, s: S) -> Self {
        V3(self.0 * s, self.1 * s, self.2 * s)
    }
    fn mul(self, o: Self) -> Self {
        V3(self.0 * o.0, self.1 * o.1, self.2 * o.2)
    }
    fn add(self, o: Self) -> Self {
        V3(self.0 + o.0, self.1 + o.1, self.2 + o.2)
    }
    fn sub(self, o: Self) -> Self {
        V3(self.0 - o.0, self.1 - o.1, self.2 - o.2)
    }
    /// Exactly rounded in every format: ray directions must be unit for
    /// the sphere test and for refraction to stay right.
    fn normalize(self) -> Self {
        let len = self.dot(self).sqrt();
        if len > S::ZERO {
            self.scale(S::ONE / len)
        } else {
            self
        }
    }
    /// Mirror `self` (pointing at the surface) about unit normal `n`.
    fn reflect(self, n: Self) -> Self {
        let two = S::from_i32(2);
        self.sub(n.scale(two * self.dot(n)))
    }
}

struct Material<S> {
    color: V3<S>,
    diffuse: S,
    specular: S,
    shininess: u16,
    reflect: S,
    transmit: S,
    ior: S,
    /// The other colour and 1/size.
    checker: Option<(V3<S>, S)>,
}

struct Sphere<S> {
    center: V3<S>,
    radius2: S,
    /// The normal at p is (p − c)/r: a multiply, not a square root.
    inv_radius: S,
    material: u8,
}

struct Plane<S> {
    point: V3<S>,
    normal: V3<S>,
    /// In-plane axes for the checkerboard.
    u: V3<S>,
    v: V3<S>,
    material: u8,
}

struct Light<S> {
    /// A point light's position, or a sun's unit direction.
    position: V3<S>,
    color: V3<S>,
    directional: bool,
}

/// What a world model can be refused for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WorldError {
    /// An object names a material that does not exist.
    BadMaterial,
    /// Image size, samples or a length is zero or otherwise unusable.
    BadShape,
}

#[derive(Clone, Copy)]
enum Object {
    Sphere(u8),
    Plane(u8),
}

struct Hit<S> {
    t: S,
    object: Object,
}

pub struct Tracer<S> {
    width: u16,
    height: u16,
    samples: u8,
    adaptive: S,
    max_depth: u8,
    epsilon: S,
    epsilon_rel: S,
    /// Ray Tracing Gems ch. 7's robust sphere test; off only to show, in
    /// the stability suite, what it saves.
    robust: bool,
    eye: V3<S>,
    forward: V3<S>,
    right: V3<S>,
    up: V3<S>,
    background: V3<S>,
    ambient: V3<S>,
    materials: Vec<Material<S>, MAX_MATERIALS>,
    spheres: Vec<Sphere<S>, MAX_SPHERES>,
    /// Where on screen each sphere can show ([`crate::screen`]).
    on_screen: Vec<PixelRect, MAX_SPHERES>,
    planes: Vec<Plane<S>, MAX_PLANES>,
    lights: Vec<Light<S>, MAX_LIGHTS>,
}

/// Every sphere, as a set of sphere indices (bit i for sphere i).
const EVERY_SPHERE: u32 = u32::MAX;

impl<S: Scalar> Tracer<S> {
    pub fn new(w: &World) -> Result<Self, WorldError> {
        // The host refuses these too; a node must not trust it: at depth 255
        // a mirror's rays never end, and the recursion overruns the stack.
        let samples = 1..=protocol::world::MAX_SAMPLES;
        if w.width == 0 || w.height == 0 || !samples.contains(&w.samples) || w.max_depth > protocol::world::MAX_DEPTH {
            return Err(WorldError::BadShape);
        }
        let n_mat = w.materials.len();
        let mat_ok = |m: u8| (m as usize) < n_mat;
        if !w.spheres.iter().all(|s| mat_ok(s.material)) || !w.planes.iter().all(|p| mat_ok(p.material)) {
            return Err(WorldError::BadMaterial);
        }
        let mut t = Tracer {
            width: w.width,
            height: w.height,
            samples: w.samples,
            adaptive: S::from_f32(w.adaptive),
            max_depth: w.max_depth,
            epsilon: S::from_f32(w.epsilon),
            epsilon_rel: S::from_f32(w.epsilon_rel),
            robust: true,
            eye: V3::from(w.camera.eye),
            forward: V3::from(w.camera.forward),
            right: V3::from(w.camera.right),
            up: V3::from(w.camera.up),
            background: V3::from(w.background),
            ambient: V3::from(w.ambient),
            materials: Vec::new(),
            spheres: Vec::new(),
            on_screen: Vec::new(),
            planes: Vec::new(),
            lights: Vec::new(),
        };
        // Capacities match the World's, so these pushes cannot fail.
        for m in &w.materials {
            let _ = t.materials.push(Material {
                color: V3::from(m.color),
                diffuse: S::from_f32(m.diffuse),
                specular: S::from_f32(m.specular),
                shininess: m.shininess,
                reflect: S::from_f32(m.reflect),
                transmit: S::from_f32(m.transmit),
                ior: S::from_f32(m.ior),
                checker: m.checker.map(|c| (V3::from(c.color), S::ONE / S::from_f32(c.size))),
            });
        }
        for s in &w.spheres {
            let r = S::from_f32(s.radius);
            let _ = t.spheres.push(Sphere {
                center: V3::from(s.center),
                radius2: r * r,
                inv_radius: S::ONE / r,
                material: s.material,
            });
            let _ = t.on_screen.push(sphere_rect(w, s.center, s.radius));
        }
        for p in &w.planes {
            let n = V3::<S>::from(p.normal).normalize();
            let helper = if n.2.abs() > S::from_f32(0.9) {
                V3(S::ONE, S::ZERO, S::ZERO)
            } else {
                V3(S::ZERO, S::ZERO, S::ONE)
            };
            let u = n.cross(helper).normalize();
            let v = n.cross(u);
            let _ = t.planes.push(Plane {
                point: V3::from(p.point),
                normal: n,
                u,
                v,
                material: p.material,
            });
        }
        for l in &w.lights {
            let _ = t.lights.push(Light {
                position: V3::from(l.position),
                color: V3::from(l.color),
                directional: l.directional,
            });
        }
        Ok(t)
    }

    /// The textbook sphere test instead of the robust one (for comparison).
    pub fn naive(mut self) -> Self {
        self.robust = false;
        // Its spurious hits, which the stability suite shows, are not culled away.
        self.unculled()
    }

    /// Every sphere tested for every primary ray, as before the screen
    /// bounds: to show that they change no pixel.
    pub fn unculled(mut self) -> Self {
        self.on_screen.iter_mut().for_each(|r| *r = PixelRect::ALL);
        self
    }

    /// The spheres a primary ray of pixel (`px`, `py`) may meet.
    fn seen_from(&self, px: u16, py: u16) -> u32 {
        (self.on_screen.iter().enumerate())
            .filter(|(_, r)| r.contains(px, py))
            .fold(0, |set, (i, _)| set | 1 << i)
    }

    pub fn width(&self) -> u16 {
        self.width
    }

    pub fn height(&self) -> u16 {
        self.height
    }

    /// The colour of image pixel (`px`, `py`), averaged over its samples.
    pub fn pixel(&self, px: u16, py: u16) -> [u8; 3] {
        self.pixel_with(px, py, &mut || {})
    }

    /// [`Tracer::pixel`], calling `between` before every ray it follows:
    /// a node routes there, so a frame waits for a ray, not a pixel.
    pub fn pixel_with<F: FnMut()>(&self, px: u16, py: u16, between: &mut F) -> [u8; 3] {
        let [r, g, b] = self.radiance_with(px, py, between);
        [r.to_u8(), g.to_u8(), b.to_u8()]
    }

    /// The pixel's colour before it is clamped and quantised.
    pub fn radiance(&self, px: u16, py: u16) -> [S; 3] {
        self.radiance_with(px, py, &mut || {})
    }

    fn radiance_with<F: FnMut()>(&self, px: u16, py: u16, between: &mut F) -> [S; 3] {
        let n = self.samples as i32;
        let seen = self.seen_from(px, py);
        // Nothing to meet: no ray need be traced, nor its direction worked out.
        let empty = seen == 0 && self.planes.is_empty();
        let mut sample = |sx, sy| {
            if empty {
                self.background
            } else {
                self.trace_among(self.eye, self.primary(px, py, sx, sy), 0, seen, between)
            }
        };
        let corner = |sx, sy| sx % (n - 1).max(1) == 0 && sy % (n - 1).max(1) == 0;
        let mut sum = V3::splat(S::ZERO);
        if n > 2 && self.adaptive > S::ZERO {
            // Corners first: where they agree, they stand for the pixel.
            let c = [sample(0, 0), sample(n - 1, 0), sample(0, n - 1), sample(n - 1, n - 1)];
            let spread = |f: fn(&V3<S>) -> S| {
                let (lo, hi) = c
                    .iter()
                    .map(f)
                    .fold((f(&c[0]), f(&c[0])), |(lo, hi), v| (lo.min(v), hi.max(v)));
                hi - lo
            };
            let flat = spread(|v| v.0) <= self.adaptive
                && spread(|v| v.1) <= self.adaptive
                && spread(|v| v.2) <= self.adaptive;
            sum = c.iter().fold(sum, |s, v| s.add(*v));
            if flat {
                let a = sum.scale(S::ONE / S::from_i32(4));
                return [a.0, a.1, a.2];
            }
            for sy in 0..n {
                for sx in 0..n {
                    if !corner(sx, sy) {
                        sum = sum.add(sample(sx, sy));
                    }
                }
            }
        } else {
            for sy in 0..n {
                for sx in 0..n {
                    sum = sum.add(sample(sx, sy));
                }
            }
        }
        let c = sum.scale(S::ONE / S::from_i32(n * n));
        [c.0, c.1, c.2]
    }

    /// Direction of sample (`sx`, `sy`) of pixel (`px`, `py`): sample
    /// centres lie on an n×n grid inside the pixel.
    fn primary(&self, px: u16, py: u16, sx: i32, sy: i32) -> V3<S> {
        // Image coordinates in half-sample units, so only integers are divided.
        let n = self.samples as i32;
        // (The host refuses fixed point for images where 2·size·samples
        // would leave its integer range.)
        let fx = S::from_i32(2 * px as i32 * n + 2 * sx + 1) / S::from_i32(n * self.width as i32);
        let fy = S::from_i32(2 * py as i32 * n + 2 * sy + 1) / S::from_i32(n * self.height as i32);
        let (u, v) = (fx - S::ONE, S::ONE - fy);
        self.forward.add(self.right.scale(u)).add(self.up.scale(v)).normalize()
    }

    /// What the central sample of a pixel sees first: a sphere's index, the
    /// number of spheres plus a plane's index, or [`Tracer::BACKGROUND`].
    pub fn first_hit(&self, px: u16, py: u16) -> u8 {
        let c = self.samples as i32 / 2;
        let seen = self.seen_from(px, py);
        match self
            .nearest(self.eye, self.primary(px, py, c, c), seen)
            .map(|h| h.object)
        {
            Some(Object::Sphere(i)) => i,
            Some(Object::Plane(i)) => self.spheres.len() as u8 + i,
            None => Self::BACKGROUND,
        }
    }

    pub const BACKGROUND: u8 = 255;

    /// The nearest of the spheres in set `among`, and of the planes.
    fn nearest(&self, o: V3<S>, d: V3<S>, among: u32) -> Option<Hit<S>> {
        let mut best: Option<Hit<S>> = None;
        let mut consider = |t: S, object| {
            if t > self.epsilon && best.as_ref().is_none_or(|b| t < b.t) {
                best = Some(Hit { t, object });
            }
        };
        for (i, s) in self.spheres.iter().enumerate() {
            if among & 1 << i == 0 {
                continue;
            }
            if let Some(t) = self.hit_sphere(s, o, d) {
                consider(t, Object::Sphere(i as u8));
            }
        }
        for (i, p) in self.planes.iter().enumerate() {
            if let Some(t) = hit_plane(p, o, d) {
                consider(t, Object::Plane(i as u8));
            }
        }
        best
    }

    /// Whether anything lies on the ray within distance √`dist2`: the
    /// shadow test, which may stop at the first blocker.
    /// Whether anything lies along `d` from `o` before the light, at a
    /// squared distance `dist2` (`None`: a sun, beyond everything).
    fn occluded(&self, o: V3<S>, d: V3<S>, dist2: Option<S>) -> bool {
        let blocks = |t: S| t > self.epsilon && dist2.is_none_or(|d2| t * t < d2);
        self.spheres
            .iter()
            .any(|s| self.hit_sphere(s, o, d).is_some_and(blocks))
            || self.planes.iter().any(|p| hit_plane(p, o, d).is_some_and(blocks))
    }

    /// Nearest root beyond epsilon of |o + t·d − c|² = r² for unit `d`,
    /// using the Hearn–Baker discriminant and the Press et al. stable
    /// quadratic (Ray Tracing Gems, ch. 7), which keep far or small spheres
    /// from cancelling to garbage.
    fn hit_sphere(&self, s: &Sphere<S>, o: V3<S>, d: V3<S>) -> Option<S> {
        let f = o.sub(s.center);
        let b = f.dot(d);
        let c = f.dot(f) - s.radius2;
        let (t0, t1) = if self.robust {
            let l = f.sub(d.scale(b));
            let disc = s.radius2 - l.dot(l);
            if disc < S::ZERO {
                return None;
            }
            let root = disc.sqrt();
            let q = if b > S::ZERO { -(b + root) } else { root - b };
            if q == S::ZERO {
                (S::ZERO, S::ZERO)
            } else {
                (c / q, q)
            }
        } else {
            // The textbook form: b² − c cancels catastrophically when the
            // sphere is small or far, and −b ± √ cancels for the near root.
            let disc = b * b - c;
            if disc < S::ZERO {
                return None;
            }
            let root = disc.sqrt();
            (-b - root, -b + root)
        };
        let (near, far) = if t0 < t1 { (t0, t1) } else { (t1, t0) };
        if near > self.epsilon {
            Some(near)
        } else if far > self.epsilon {
            Some(far)
        } else {
            None
        }
    }

    fn trace<F: FnMut()>(&self, o: V3<S>, d: V3<S>, depth: u8, between: &mut F) -> V3<S> {
        self.trace_among(o, d, depth, EVERY_SPHERE, between)
    }

    /// [`Tracer::trace`], meeting only the spheres in set `among` first.
    fn trace_among<F: FnMut()>(&self, o: V3<S>, d: V3<S>, depth: u8, among: u32, between: &mut F) -> V3<S> {
        between();
        let Some(hit) = self.nearest(o, d, among) else {
            return self.background;
        };
        let p = o.add(d.scale(hit.t));
        let (outward, material) = match hit.object {
            Object::Sphere(i) => {
                let s = &self.spheres[i as usize];
                (p.sub(s.center).scale(s.inv_radius), s.material)
            }
            Object::Plane(i) => {
                let pl = &self.planes[i as usize];
                (pl.normal, pl.material)
            }
        };
        let m = &self.materials[material as usize];
        let inside = outward.dot(d) > S::ZERO;
        let n = if inside { outward.scale(-S::ONE) } else { outward };
        let base = match (m.checker, hit.object) {
            (Some((other, inv_size)), Object::Plane(i)) => {
                let pl = &self.planes[i as usize];
                let rel = p.sub(pl.point);
                let cu = (rel.dot(pl.u) * inv_size).floor_i32();
                let cv = (rel.dot(pl.v) * inv_size).floor_i32();
                if (cu.wrapping_add(cv)) & 1 == 0 {
                    m.color
                } else {
                    other
                }
            }
            _ => m.color,
        };

        let mut color = self.ambient.mul(base);
        let offset = self.epsilon + self.epsilon_rel * p.0.abs().max(p.1.abs()).max(p.2.abs());
        let lifted = p.add(n.scale(offset));
        for light in &self.lights {
            let (l, dist2) = if light.directional {
                (light.position, None)
            } else {
                let to_light = light.position.sub(lifted);
                let dist2 = to_light.dot(to_light);
                if dist2 <= S::ZERO {
                    continue;
                }
                // Shading and the shadow test tolerate the fast reciprocal root.
                (to_light.scale(dist2.rsqrt()), Some(dist2))
            };
            let lambert = n.dot(l);
            // Hard shadow: anything between the point and the light blocks it.
            if lambert <= S::ZERO || self.occluded(lifted, l, dist2) {
                continue;
            }
            color = color.add(base.mul(light.color).scale(m.diffuse * lambert));
            if m.specular > S::ZERO {
                let r = l.scale(-S::ONE).reflect(n);
                let cos = r.dot(d.scale(-S::ONE));
                if cos > S::ZERO {
                    color = color.add(light.color.scale(m.specular * powi(cos, m.shininess)));
                }
            }
        }

        if depth >= self.max_depth {
            return color;
        }
        // A unit vector mirrored about a unit normal stays unit.
        let reflected = d.reflect(n);
        if m.reflect > S::ZERO {
            color = color.add(self.trace(lifted, reflected, depth + 1, between).scale(m.reflect));
        }
        if m.transmit > S::ZERO {
            // Snell's law; `eta` is n1/n2 for the side the ray comes from.
            let eta = if inside { m.ior } else { S::ONE / m.ior };
            let cos_i = -n.dot(d);
            let k = S::ONE - eta * eta * (S::ONE - cos_i * cos_i);
            let bent = if k < S::ZERO {
                // Total internal reflection: the energy goes back in.
                self.trace(lifted, reflected, depth + 1, between)
            } else {
                let t = d.scale(eta).add(n.scale(eta * cos_i - k.sqrt())).normalize();
                self.trace(p.sub(n.scale(offset)), t, depth + 1, between)
            };
            color = color.add(bent.scale(m.transmit));
        }
        color
    }
}

fn hit_plane<S: Scalar>(p: &Plane<S>, o: V3<S>, d: V3<S>) -> Option<S> {
    let denom = p.normal.dot(d);
    let num = p.point.sub(o).dot(p.normal);
    // t = num/denom is positive only if the signs agree: test before dividing.
    if denom == S::ZERO || num == S::ZERO || (num > S::ZERO) != (denom > S::ZERO) {
        return None;
    }
    Some(num / denom)
}

/// `x^n` by repeated squaring: cheap in every number format.
fn powi<S: Scalar>(x: S, mut n: u16) -> S {
    let mut base = x;
    let mut acc = S::ONE;
    while n > 0 {
        if n & 1 == 1 {
            acc = acc * base;
        }
        base = base * base;
        n >>= 1;
    }
    acc
}
