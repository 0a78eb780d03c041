//! Every number a file gives, checked against its documented range.

use super::{cross, norm, sub, Scene, SceneError, Vec3};
use std::fmt;
use std::ops::{Range, RangeInclusive};
use toml::Spanned;

/// Coordinates (positions, points, the camera's eye, look_at and up, plane
/// normals): finite, within ±1e9. The f32 tracer squares distances (|o − c|²,
/// a light's distance², t² in the shadow test): across a ±1e9 box those
/// reach 3·(2e9)² = 1.2e19, and even the square of that (1.4e38) stays
/// below f32's 3.4e38: no number a file gives can overflow the tracer's
/// arithmetic (a ray grazing a plane still travels far, and the tracer
/// copes with that). Whether
/// the format can resolve the scene at that reach is the error model's
/// question (see `fit`), not the parser's; the stability suite puts a
/// camera at 1e9.
pub const MAX_COORDINATE: f64 = 1e9;
/// Lengths (radii, checker squares): 1e-9 to 1e9. Within those, r², 1/r
/// and 1/r² are ordinary f32 numbers (the smallest is 1.2e-38), so the
/// tracer's r², 1/r and the checker's 1/size neither underflow nor overflow.
/// (Lengths are f32 in the file, so the lower end is f32's nearest to 1e-9.)
pub const MIN_LENGTH: f32 = 1e-9;
pub const MAX_LENGTH: f64 = 1e9;
/// Largest image side (see `Scene::validate`).
pub const MAX_SIDE: f64 = 8192.0;
/// Deepest recursion (see `Scene::validate`): what a node traces.
pub const MAX_DEPTH: f64 = protocol::world::MAX_DEPTH as f64;
/// Largest Phong exponent (see `Scene::validate`).
pub const MAX_SHININESS: f64 = 10_000.0;
/// Index of refraction (see `Scene::validate`).
pub const MIN_IOR: f64 = 0.25;
pub const MAX_IOR: f64 = 4.0;
/// Brightest light colour component (see `Scene::validate`).
pub const MAX_LIGHT: f64 = 16.0;

const COORDINATE: &str = "a finite number within ±1e9";
fn coordinate(x: f64) -> bool {
    x.abs() <= MAX_COORDINATE
}
const LENGTH: &str = "positive (1e-9 to 1e9)";
fn length(x: f64) -> bool {
    (MIN_LENGTH as f64..=MAX_LENGTH).contains(&x)
}
/// Lights may be brighter than white, up to [`MAX_LIGHT`].
const LIGHT_LEVEL: &str = "0 to 16";
fn light_level(x: f64) -> bool {
    (0.0..=MAX_LIGHT).contains(&x)
}
/// Colours of surfaces, the background and ambient light, and the shares
/// of light a surface returns: 0 to 1.
const UNIT: &str = "0 to 1";
fn unit(x: f64) -> bool {
    (0.0..=1.0).contains(&x)
}

impl Scene {
    /// The number at `span` as the file writes it (`1e300`, not the `inf`
    /// it became in an f32), or `value` where the file wrote nothing.
    fn written(&self, span: &Range<usize>, value: impl fmt::Display) -> String {
        match self.text.get(span.clone()) {
            // A literal of a megabyte is shown by its ends.
            Some(t) if t.trim().chars().count() > 40 => {
                let t: Vec<char> = t.trim().chars().collect();
                let (head, tail): (String, String) = (t[..16].iter().collect(), t[t.len() - 16..].iter().collect());
                format!("{head}…{tail} ({} characters), {value}", t.len())
            }
            Some(t) if !t.trim().is_empty() => t.trim().to_owned(),
            _ => value.to_string(),
        }
    }

    /// Checks one number: `ok` must hold (and hold for no NaN), or the
    /// error says what `must` be and what the file wrote.
    fn number<T: Copy + Into<f64> + fmt::Display>(
        &self,
        v: &Spanned<T>,
        field: impl Fn() -> String,
        ok: impl Fn(f64) -> bool,
        must: &str,
    ) -> Result<(), SceneError> {
        let x: f64 = (*v.get_ref()).into();
        if ok(x) {
            return Ok(());
        }
        let got = self.written(&v.span(), v.get_ref());
        Err(self.err(&v.span(), field(), format!("must be {must}, got {got}")))
    }

    /// [`Self::number`] for a closed range.
    fn within<T: Copy + Into<f64> + fmt::Display>(
        &self,
        v: &Spanned<T>,
        field: &str,
        range: RangeInclusive<f64>,
        must: &str,
    ) -> Result<(), SceneError> {
        self.number(v, || field.into(), |x| range.contains(&x), must)
    }

    /// Checks each component of `v`, named `field[i]`.
    fn vec3<T: Copy + Into<f64> + fmt::Display>(
        &self,
        v: &Vec3<T>,
        field: &str,
        ok: impl Fn(f64) -> bool,
        must: &str,
    ) -> Result<(), SceneError> {
        for (i, c) in v.parts.iter().enumerate() {
            self.number(c, || format!("{field}[{i}]"), &ok, must)?;
        }
        Ok(())
    }

    /// Every number in the file, used or not, is checked against the range
    /// documented beside its check (and in the README's scene section);
    /// NaN fails every check. Then the checks between fields.
    pub(super) fn validate(&self) -> Result<(), SceneError> {
        let f = &self.file;
        let im = &f.image;
        // Image size: 1 to 8192 a side. 8192 holds an 8K frame; beyond it a
        // picture is gigabytes on the host and days on a chain at 1 Mbaud.
        for (name, v) in [("image.width", &im.width), ("image.height", &im.height)] {
            self.number(v, || name.into(), |x| (1.0..=MAX_SIDE).contains(&x), "1 to 8192")?;
        }
        // Samples: 1 to 16 a pixel edge, as INMOS's tracer (256 rays a pixel).
        let most = protocol::world::MAX_SAMPLES as f64;
        self.within(&im.samples, "image.samples", 1.0..=most, "1 to 16")?;
        // Adaptive threshold: a colour difference, 0 (off) to 1.
        self.within(&im.adaptive, "image.adaptive", 0.0..=1.0, "0 (off) to 1")?;
        // Recursion: 0 to 16. Each level is another frame of the tracer on
        // a node's stack, and glass spawns two rays a level (2^depth a
        // sample at worst); 16 is the deepest the stability suite checks.
        self.within(&im.max_depth, "image.max_depth", 0.0..=MAX_DEPTH, "0 to 16")?;
        // Background and ambient: radiances that are shown, not lit with,
        // so 0 to 1 (what a pixel shows).
        self.vec3(&im.background, "image.background", unit, UNIT)?;
        self.vec3(&im.ambient, "image.ambient", unit, UNIT)?;

        let cam = &f.camera;
        self.vec3(&cam.eye, "camera.eye", coordinate, COORDINATE)?;
        self.vec3(&cam.look_at, "camera.look_at", coordinate, COORDINATE)?;
        self.vec3(&cam.up, "camera.up", coordinate, COORDINATE)?;
        // Field of view: strictly between 0 and 180 degrees (tan(fov/2) is
        // finite and positive); tiny ones frame a far speck.
        self.number(
            &cam.fov,
            || "camera.fov".into(),
            |x| x > 0.0 && x < 180.0,
            "between 0 and 180 degrees",
        )?;
        let forward = sub(cam.look_at.get(), cam.eye.get());
        if norm(forward) == 0.0 {
            return Err(self.err(
                &cam.look_at.span,
                "camera.look_at".into(),
                "must differ from camera.eye".into(),
            ));
        }
        let up = cam.up.get();
        if norm(up) == 0.0 {
            return Err(self.err(&cam.up.span, "camera.up".into(), "must not be zero".into()));
        }
        if norm(cross(up, forward)) < 1e-9 * norm(up) * norm(forward) {
            // An up the file did not write has no line: blame the view.
            return Err(if cam.up.span.is_empty() {
                self.err(
                    &cam.look_at.span,
                    "camera.look_at".into(),
                    "must not lie straight above or below camera.eye while camera.up is its default [0, 1, 0]; set camera.up".into(),
                )
            } else {
                self.err(
                    &cam.up.span,
                    "camera.up".into(),
                    "must not be parallel to the view direction".into(),
                )
            });
        }

        for (name, m) in &f.materials {
            let field = |what: &str| format!("materials.{name}.{what}");
            self.vec3(&m.color, &field("color"), unit, UNIT)?;
            // Shares of the light a surface returns: 0 to 1 each. (They need
            // not sum to 1: Whitted's glass has 0.02 + 0.8 + 0.08 + 0.9.)
            for (what, v) in [
                ("diffuse", &m.diffuse),
                ("specular", &m.specular),
                ("reflect", &m.reflect),
                ("transmit", &m.transmit),
            ] {
                self.number(v, || field(what), unit, UNIT)?;
            }
            // Phong exponent: 1 to 10 000. 0 would be a flat sheen, not a
            // highlight (specular = 0 is how to have none); at 10 000 the
            // highlight is 0.7° across, a pixel or two at usual fields of view.
            self.within(&m.shininess, &field("shininess"), 1.0..=MAX_SHININESS, "1 to 10000")?;
            // Index of refraction: 0.25 to 4. Real materials lie within 1 to
            // 4 (water 1.33, glass 1.5, diamond 2.42, silicon about 4); below
            // 1 is a relative index, such as an air bubble in water (0.75).
            self.within(&m.ior, &field("ior"), MIN_IOR..=MAX_IOR, "0.25 to 4")?;
            if let Some(c) = &m.checker {
                self.vec3(&c.color, &field("checker.color"), unit, UNIT)?;
                self.number(&c.size, || field("checker.size"), length, LENGTH)?;
            }
        }
        for (i, s) in f.sphere.iter().enumerate() {
            self.vec3(&s.center, &format!("sphere[{i}].center"), coordinate, COORDINATE)?;
            self.number(&s.radius, || format!("sphere[{i}].radius"), length, LENGTH)?;
            self.check_material(&s.material, format!("sphere[{i}].material"))?;
        }
        for (i, p) in f.plane.iter().enumerate() {
            self.vec3(&p.point, &format!("plane[{i}].point"), coordinate, COORDINATE)?;
            // A direction, normalised in f64 before sending: any size will do.
            self.vec3(&p.normal, &format!("plane[{i}].normal"), coordinate, COORDINATE)?;
            if p.normal.get().iter().all(|&c| c == 0.0) {
                return Err(self.err(&p.normal.span, format!("plane[{i}].normal"), "must not be zero".into()));
            }
            self.check_material(&p.material, format!("plane[{i}].material"))?;
        }
        for (i, l) in f.light.iter().enumerate() {
            self.vec3(&l.position, &format!("light[{i}].position"), coordinate, COORDINATE)?;
            // Lights may be brighter than white, up to 16: without falloff a
            // light of 1 already saturates a white diffuse surface, so more
            // only serves dark or glossy ones; 8 lights of 16 keep every
            // Q16.16 sum of shading far inside its ±32768.
            self.vec3(&l.color, &format!("light[{i}].color"), light_level, LIGHT_LEVEL)?;
        }
        for (i, s) in f.sun.iter().enumerate() {
            // A direction, normalised in f64 before sending: any size will do.
            self.vec3(&s.direction, &format!("sun[{i}].direction"), coordinate, COORDINATE)?;
            if s.direction.get().iter().all(|&c| c == 0.0) {
                return Err(self.err(
                    &s.direction.span,
                    format!("sun[{i}].direction"),
                    "must not be zero".into(),
                ));
            }
            self.vec3(&s.color, &format!("sun[{i}].color"), light_level, LIGHT_LEVEL)?;
        }
        Ok(())
    }

    fn check_material(&self, name: &Spanned<String>, field: String) -> Result<(), SceneError> {
        if self.file.materials.contains_key(name.get_ref()) {
            return Ok(());
        }
        let known: Vec<&str> = self.file.materials.keys().map(|k| k.as_str()).collect();
        Err(self.err(
            &name.span(),
            field,
            format!("no material named {:?} (defined: {})", name.get_ref(), known.join(", ")),
        ))
    }
}
