//! Scene files: TOML written by hand, turned into the wire's [`World`].
//!
//! Errors name the file, the line and the field, like
//! `scenes/x.toml:14: sphere[2].radius: must be positive, got -1`.

use heapless::Vec as HVec;
use protocol::{Camera, Checker, Light, Material, NumberFormat, Plane, SceneCapacity, Sphere, World};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::fmt;
use std::ops::Range;
use std::path::{Path, PathBuf};
use toml::Spanned;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneFile {
    #[serde(default)]
    pub image: Image,
    pub camera: CameraSpec,
    #[serde(default)]
    pub materials: BTreeMap<String, MaterialSpec>,
    #[serde(default)]
    pub sphere: Vec<SphereSpec>,
    #[serde(default)]
    pub plane: Vec<PlaneSpec>,
    #[serde(default)]
    pub light: Vec<LightSpec>,
}

/// Three numbers as the file gives them: each remembers where it was
/// written, so that an error can name the line and the component.
#[derive(Debug, Clone)]
pub struct Vec3<T> {
    /// The whole array's place in the file.
    pub span: Range<usize>,
    pub parts: [Spanned<T>; 3],
}

impl<T: Copy> Vec3<T> {
    /// Numbers the file did not write (defaults, or computed).
    pub fn new(v: [T; 3]) -> Self {
        Vec3 {
            span: 0..0,
            parts: v.map(|c| Spanned::new(0..0, c)),
        }
    }

    pub fn get(&self) -> [T; 3] {
        self.parts.each_ref().map(|c| *c.get_ref())
    }

    /// The same places, other values.
    fn map(&self, f: impl Fn(T) -> T) -> Self {
        Vec3 {
            span: self.span.clone(),
            parts: self.parts.each_ref().map(|c| Spanned::new(c.span(), f(*c.get_ref()))),
        }
    }
}

impl<'de, T: Deserialize<'de>> Deserialize<'de> for Vec3<T> {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let whole = Spanned::<[Spanned<T>; 3]>::deserialize(d)?;
        Ok(Vec3 {
            span: whole.span(),
            parts: whole.into_inner(),
        })
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Image {
    pub width: Spanned<u16>,
    pub height: Spanned<u16>,
    pub samples: Spanned<u8>,
    /// Supersample only where the grid's corners differ by more than this.
    pub adaptive: Spanned<f32>,
    pub max_depth: Spanned<u8>,
    pub background: Vec3<f32>,
    pub ambient: Vec3<f32>,
}

impl Default for Image {
    fn default() -> Self {
        Image {
            width: Spanned::new(0..0, 320),
            height: Spanned::new(0..0, 240),
            samples: Spanned::new(0..0, 1),
            adaptive: Spanned::new(0..0, 0.0),
            max_depth: Spanned::new(0..0, protocol::DEFAULT_MAX_DEPTH),
            background: Vec3::new([0.0, 0.0, 0.0]),
            ambient: Vec3::new([0.1, 0.1, 0.1]),
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    pub eye: Vec3<f64>,
    pub look_at: Vec3<f64>,
    #[serde(default = "default_up")]
    pub up: Vec3<f64>,
    /// Vertical field of view, degrees.
    #[serde(default = "default_fov")]
    pub fov: Spanned<f64>,
}

fn default_up() -> Vec3<f64> {
    Vec3::new([0.0, 1.0, 0.0])
}
fn default_fov() -> Spanned<f64> {
    Spanned::new(0..0, 45.0)
}

#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields, default)]
pub struct MaterialSpec {
    pub color: Vec3<f32>,
    pub diffuse: Spanned<f32>,
    pub specular: Spanned<f32>,
    pub shininess: Spanned<u16>,
    pub reflect: Spanned<f32>,
    pub transmit: Spanned<f32>,
    pub ior: Spanned<f32>,
    pub checker: Option<CheckerSpec>,
}

impl Default for MaterialSpec {
    fn default() -> Self {
        let n = |v| Spanned::new(0..0, v);
        MaterialSpec {
            color: Vec3::new([1.0; 3]),
            diffuse: n(0.8),
            specular: n(0.0),
            shininess: Spanned::new(0..0, 32),
            reflect: n(0.0),
            transmit: n(0.0),
            ior: n(1.5),
            checker: None,
        }
    }
}

#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct CheckerSpec {
    pub color: Vec3<f32>,
    pub size: Spanned<f32>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SphereSpec {
    pub center: Vec3<f32>,
    pub radius: Spanned<f32>,
    pub material: Spanned<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlaneSpec {
    pub point: Vec3<f32>,
    pub normal: Vec3<f32>,
    pub material: Spanned<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LightSpec {
    pub position: Vec3<f32>,
    #[serde(default = "white")]
    pub color: Vec3<f32>,
}

fn white() -> Vec3<f32> {
    Vec3::new([1.0; 3])
}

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
/// Deepest recursion (see `Scene::validate`).
pub const MAX_DEPTH: f64 = 16.0;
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
/// Colours of surfaces, the background and ambient light, and the shares
/// of light a surface returns: 0 to 1.
const UNIT: &str = "0 to 1";
fn unit(x: f64) -> bool {
    (0.0..=1.0).contains(&x)
}

/// A scene that could not be read, with where and why.
#[derive(Debug)]
pub struct SceneError {
    pub file: PathBuf,
    pub line: Option<usize>,
    pub field: Option<String>,
    pub message: String,
}

impl fmt::Display for SceneError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.file.display())?;
        if let Some(line) = self.line {
            write!(f, ":{line}")?;
        }
        if let Some(field) = &self.field {
            write!(f, ": {field}")?;
        }
        write!(f, ": {}", self.message)
    }
}

impl std::error::Error for SceneError {}

/// A parsed scene, remembering its text for error positions.
pub struct Scene {
    pub path: PathBuf,
    pub file: SceneFile,
    text: String,
}

fn line_of(text: &str, span: &Range<usize>) -> Option<usize> {
    (span.end > 0).then(|| text[..span.start.min(text.len())].matches('\n').count() + 1)
}

impl Scene {
    pub fn load(path: &Path) -> Result<Scene, SceneError> {
        let text = std::fs::read_to_string(path).map_err(|e| SceneError {
            file: path.to_owned(),
            line: None,
            field: None,
            message: format!("cannot read: {e}"),
        })?;
        Self::parse(path, text)
    }

    pub fn parse(path: &Path, text: String) -> Result<Scene, SceneError> {
        let de = toml::Deserializer::parse(&text).map_err(|e| SceneError {
            file: path.to_owned(),
            line: e.span().and_then(|s| line_of(&text, &s)),
            field: None,
            message: e.message().to_owned(),
        })?;
        let file: SceneFile = serde_path_to_error::deserialize(de).map_err(|e| {
            // Spanned<T> adds a private segment to the path; users never wrote it.
            let field = e.path().to_string().replace(".$__serde_spanned_private_value", "");
            let inner = e.into_inner();
            SceneError {
                file: path.to_owned(),
                line: inner.span().and_then(|s| line_of(&text, &s)),
                field: (field != ".").then_some(field),
                message: inner.message().to_owned(),
            }
        })?;
        let scene = Scene {
            path: path.to_owned(),
            file,
            text,
        };
        scene.validate()?;
        Ok(scene)
    }

    fn err(&self, span: &Range<usize>, field: String, message: String) -> SceneError {
        SceneError {
            file: self.path.clone(),
            line: line_of(&self.text, span),
            field: Some(field),
            message,
        }
    }

    /// The number at `span` as the file writes it (`1e300`, not the `inf`
    /// it became in an f32), or `value` where the file wrote nothing.
    fn written(&self, span: &Range<usize>, value: impl fmt::Display) -> String {
        match self.text.get(span.clone()) {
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
    fn validate(&self) -> Result<(), SceneError> {
        let f = &self.file;
        let im = &f.image;
        // Image size: 1 to 8192 a side. 8192 holds an 8K frame; beyond it a
        // picture is gigabytes on the host and days on a chain at 1 Mbaud.
        for (name, v) in [("image.width", &im.width), ("image.height", &im.height)] {
            self.number(v, || name.into(), |x| (1.0..=MAX_SIDE).contains(&x), "1 to 8192")?;
        }
        // Samples: 1 to 16 a pixel edge, as INMOS's tracer (256 rays a pixel).
        self.number(
            &im.samples,
            || "image.samples".into(),
            |x| (1.0..=16.0).contains(&x),
            "1 to 16",
        )?;
        // Adaptive threshold: a colour difference, 0 (off) to 1.
        self.number(
            &im.adaptive,
            || "image.adaptive".into(),
            |x| (0.0..=1.0).contains(&x),
            "0 (off) to 1",
        )?;
        // Recursion: 0 to 16. Each level is another frame of the tracer on
        // a node's stack, and glass spawns two rays a level (2^depth a
        // sample at worst); 16 is the deepest the stability suite checks.
        self.number(
            &im.max_depth,
            || "image.max_depth".into(),
            |x| (0.0..=MAX_DEPTH).contains(&x),
            "0 to 16",
        )?;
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
            self.number(
                &m.shininess,
                || field("shininess"),
                |x| (1.0..=MAX_SHININESS).contains(&x),
                "1 to 10000",
            )?;
            // Index of refraction: 0.25 to 4. Real materials lie within 1 to
            // 4 (water 1.33, glass 1.5, diamond 2.42, silicon about 4); below
            // 1 is a relative index, such as an air bubble in water (0.75).
            self.number(
                &m.ior,
                || field("ior"),
                |x| (MIN_IOR..=MAX_IOR).contains(&x),
                "0.25 to 4",
            )?;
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
            self.vec3(
                &l.color,
                &format!("light[{i}].color"),
                |x| (0.0..=MAX_LIGHT).contains(&x),
                "0 to 16",
            )?;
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

    pub fn width(&self) -> u16 {
        *self.file.image.width.get_ref()
    }

    pub fn height(&self) -> u16 {
        *self.file.image.height.get_ref()
    }

    /// Scales the whole scene by `k` about the origin: in exact arithmetic
    /// the picture does not change, which the stability suite relies on.
    pub fn scale(&mut self, k: f64) {
        let f = &mut self.file;
        let s3 = |v: &mut Vec3<f32>| *v = v.map(|c| (c as f64 * k) as f32);
        f.camera.eye = f.camera.eye.map(|c| c * k);
        f.camera.look_at = f.camera.look_at.map(|c| c * k);
        for s in &mut f.sphere {
            s3(&mut s.center);
            s.radius = Spanned::new(0..0, (*s.radius.get_ref() as f64 * k) as f32);
        }
        for p in &mut f.plane {
            s3(&mut p.point);
        }
        for l in &mut f.light {
            s3(&mut l.position);
        }
        for m in f.materials.values_mut() {
            if let Some(c) = &mut m.checker {
                c.size = Spanned::new(0..0, (*c.size.get_ref() as f64 * k) as f32);
            }
        }
    }

    /// Overrides the image size (the CLI's `--size`).
    pub fn set_size(&mut self, width: u16, height: u16) {
        self.file.image.width = Spanned::new(0..0, width);
        self.file.image.height = Spanned::new(0..0, height);
    }

    /// Refuses a scene bigger than what every node reported it can hold.
    pub fn check_capacity(&self, cap: &SceneCapacity, reported_by: &str) -> anyhow::Result<()> {
        let f = &self.file;
        let used: Vec<&String> = self.used_materials();
        for (what, have, max) in [
            ("spheres", f.sphere.len(), cap.spheres as usize),
            ("planes", f.plane.len(), cap.planes as usize),
            ("lights", f.light.len(), cap.lights as usize),
            ("materials in use", used.len(), cap.materials as usize),
        ] {
            if have > max {
                anyhow::bail!(
                    "{}: scene has {have} {what}, but the nodes hold at most {max} (capacity reported by {reported_by} at enumeration); nothing was sent",
                    self.path.display()
                );
            }
        }
        Ok(())
    }

    /// Materials that objects use, in a fixed order; unused ones are not sent.
    fn used_materials(&self) -> Vec<&String> {
        let f = &self.file;
        let mut names: Vec<&String> = f
            .sphere
            .iter()
            .map(|s| s.material.get_ref())
            .chain(f.plane.iter().map(|p| p.material.get_ref()))
            .collect();
        names.sort();
        names.dedup();
        names
    }

    /// The format to render in: `wanted`, if it meets `target`, or else
    /// (with `None`) the cheapest that does; a scene no format can render
    /// within the target is refused, saying why.
    /// `hard_float` says whether f32 is the cheaper format on the chain.
    pub fn number_format(
        &self,
        wanted: Option<NumberFormat>,
        target: f64,
        hard_float: bool,
    ) -> anyhow::Result<NumberFormat> {
        let m = self.metrics();
        let checked = match wanted {
            Some(n) => crate::fit::check(n, &m, target).map(|_| n),
            None => crate::fit::choose(&m, target, hard_float),
        };
        checked.map_err(|e| anyhow::anyhow!("{}: {e}", self.path.display()))
    }

    /// The world model for the nodes, fitted to `number`. Call
    /// [`Scene::check_capacity`] first.
    pub fn world(&self, number: NumberFormat) -> anyhow::Result<World> {
        let mut w = self.world_as_written(number)?;
        crate::fit::fit(&mut w, self.fit_box());
        Ok(w)
    }

    /// The box the fitting maps onto the format's range: everything placed
    /// in the scene (planes by their point).
    fn fit_box(&self) -> crate::fit::Bounds {
        let f = &self.file;
        let mut b = crate::fit::Bounds::new(f.camera.eye.get());
        for s in &f.sphere {
            let r = *s.radius.get_ref() as f64;
            b.add(s.center.get().map(|c| c as f64 - r));
            b.add(s.center.get().map(|c| c as f64 + r));
        }
        for l in &f.light {
            b.add(l.position.get().map(f64::from));
        }
        for p in &f.plane {
            b.add(p.point.get().map(f64::from));
        }
        b
    }

    /// What the error prediction needs: the box, the smallest feature and
    /// how far away features are for their size.
    pub fn metrics(&self) -> crate::fit::Metrics {
        let f = &self.file;
        let eye = f.camera.eye.get();
        let mut angular = 0.0f64;
        for s in &f.sphere {
            angular = angular.max(norm(sub(eye, s.center.get().map(f64::from))) / *s.radius.get_ref() as f64);
        }
        for p in &f.plane {
            let Some(size) = f
                .materials
                .get(p.material.get_ref())
                .and_then(|m| m.checker.as_ref())
                .map(|c| *c.size.get_ref() as f64)
            else {
                continue;
            };
            let n = p.normal.get().map(f64::from);
            let h = sub(eye, p.point.get().map(f64::from));
            angular = angular.max((h[0] * n[0] + h[1] * n[1] + h[2] * n[2]).abs() / norm(n) / size);
        }
        let sample_span = self.width().max(self.height()) as u32 * *f.image.samples.get_ref() as u32;
        crate::fit::Metrics {
            bounds: self.fit_box(),
            smallest_feature: self.smallest_feature(),
            angular_ratio: angular,
            sample_span,
        }
    }

    /// The smallest length the picture depends on: a radius, a checker
    /// square, or the camera's clearance from a sphere's surface.
    pub fn smallest_feature(&self) -> f64 {
        let f = &self.file;
        let eye = f.camera.eye.get();
        let mut m = f64::INFINITY;
        for s in &f.sphere {
            let r = *s.radius.get_ref() as f64;
            m = m.min(r);
            let d = norm(sub(eye, s.center.get().map(f64::from)));
            m = m.min((d - r).abs().max(1e-12));
        }
        for c in f.materials.values().filter_map(|m| m.checker.as_ref()) {
            m = m.min(*c.size.get_ref() as f64);
        }
        for p in &f.plane {
            let n = p.normal.get().map(f64::from);
            let h = sub(eye, p.point.get().map(f64::from));
            m = m.min((h[0] * n[0] + h[1] * n[1] + h[2] * n[2]).abs() / norm(n));
        }
        m
    }

    /// The world model exactly as the file gives it, for the f64 reference.
    pub fn world_as_written(&self, number: NumberFormat) -> anyhow::Result<World> {
        let f = &self.file;
        let full = |what: &str| anyhow::anyhow!("{}: too many {what} for the wire format", self.path.display());
        let used = self.used_materials();
        let index = |name: &String| used.iter().position(|n| *n == name).unwrap_or(0) as u8;
        let mut materials = HVec::new();
        for name in &used {
            let m = &f.materials[*name];
            materials
                .push(Material {
                    color: m.color.get(),
                    diffuse: *m.diffuse.get_ref(),
                    specular: *m.specular.get_ref(),
                    shininess: *m.shininess.get_ref(),
                    reflect: *m.reflect.get_ref(),
                    transmit: *m.transmit.get_ref(),
                    ior: *m.ior.get_ref(),
                    checker: m.checker.as_ref().map(|c| Checker {
                        color: c.color.get(),
                        size: *c.size.get_ref(),
                    }),
                })
                .map_err(|_| full("materials"))?;
        }
        let mut spheres = HVec::new();
        for s in &f.sphere {
            spheres
                .push(Sphere {
                    center: s.center.get(),
                    radius: *s.radius.get_ref(),
                    material: index(s.material.get_ref()),
                })
                .map_err(|_| full("spheres"))?;
        }
        let mut planes = HVec::new();
        for p in &f.plane {
            let n = p.normal.get().map(f64::from);
            let n = scale(n, 1.0 / norm(n)).map(|c| c as f32);
            planes
                .push(Plane {
                    point: p.point.get(),
                    normal: n,
                    material: index(p.material.get_ref()),
                })
                .map_err(|_| full("planes"))?;
        }
        let mut lights = HVec::new();
        for l in &f.light {
            lights
                .push(Light {
                    position: l.position.get(),
                    color: l.color.get(),
                })
                .map_err(|_| full("lights"))?;
        }
        Ok(World {
            number,
            width: self.width(),
            height: self.height(),
            camera: self.camera(),
            samples: *f.image.samples.get_ref(),
            adaptive: *f.image.adaptive.get_ref(),
            max_depth: *f.image.max_depth.get_ref(),
            epsilon: (self.fit_box().half_extent() * 1e-4) as f32,
            epsilon_rel: 0.0,
            background: f.image.background.get(),
            ambient: f.image.ambient.get(),
            materials,
            spheres,
            planes,
            lights,
        })
    }

    /// The camera as basis vectors, computed in f64 once, here.
    fn camera(&self) -> Camera {
        let c = &self.file.camera;
        let forward = normalize(sub(c.look_at.get(), c.eye.get()));
        let right = normalize(cross(c.up.get(), forward));
        let up = cross(forward, right);
        let half_h = (c.fov.get_ref().to_radians() / 2.0).tan();
        let half_w = half_h * self.width() as f64 / self.height() as f64;
        let f32s = |v: [f64; 3]| v.map(|x| x as f32);
        Camera {
            eye: f32s(c.eye.get()),
            forward: f32s(forward),
            right: f32s(scale(right, half_w)),
            up: f32s(scale(up, half_h)),
        }
    }
}

pub(crate) fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn scale(a: [f64; 3], s: f64) -> [f64; 3] {
    a.map(|c| c * s)
}
fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
pub(crate) fn norm(a: [f64; 3]) -> f64 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}
fn normalize(a: [f64; 3]) -> [f64; 3] {
    scale(a, 1.0 / norm(a))
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
[camera]
eye = [0, 1, -5]
look_at = [0, 1, 0]

[materials.red]
color = [1, 0, 0]

[[sphere]]
center = [0, 1, 0]
radius = 1
material = "red"

[[light]]
position = [5, 5, -5]
"#;

    fn parse(text: &str) -> Result<Scene, SceneError> {
        Scene::parse(Path::new("t.toml"), text.to_owned())
    }

    #[test]
    fn good_scene_parses_with_defaults() {
        let s = parse(GOOD).unwrap();
        let w = s.world(NumberFormat::F32).unwrap();
        assert_eq!((w.width, w.height, w.max_depth), (320, 240, 6));
        assert_eq!(w.spheres.len(), 1);
        assert_eq!(w.materials.len(), 1);
    }

    #[test]
    fn wrong_type_names_line_and_field() {
        let bad = GOOD.replace("radius = 1", "radius = \"big\"");
        let e = parse(&bad).err().unwrap();
        assert_eq!(e.line, Some(11), "{e}");
        assert_eq!(e.field.as_deref(), Some("sphere[0].radius"), "{e}");
        assert!(
            e.to_string().starts_with("t.toml:11: sphere[0].radius: invalid type"),
            "{e}"
        );
    }

    #[test]
    fn unknown_field_is_named() {
        let bad = GOOD.replace("radius = 1", "radius = 1\nradiu = 2");
        let e = parse(&bad).err().unwrap();
        assert_eq!(e.line, Some(12), "{e}");
        assert!(e.message.contains("radiu"), "{e}");
    }

    #[test]
    fn semantic_errors_name_line_and_field() {
        let e = parse(&GOOD.replace("radius = 1", "radius = -1")).err().unwrap();
        assert_eq!(
            (e.line, e.field.as_deref()),
            (Some(11), Some("sphere[0].radius")),
            "{e}"
        );
        let e = parse(&GOOD.replace("material = \"red\"", "material = \"blue\""))
            .err()
            .unwrap();
        assert_eq!(
            (e.line, e.field.as_deref()),
            (Some(12), Some("sphere[0].material")),
            "{e}"
        );
        assert!(e.message.contains("\"blue\"") && e.message.contains("red"), "{e}");
    }

    #[test]
    fn syntax_error_names_line() {
        let e = parse(&GOOD.replace("[[light]]", "[[light]")).err().unwrap();
        assert_eq!(e.line, Some(14), "{e}");
    }

    #[test]
    fn unused_materials_are_not_sent() {
        let s = parse(&format!("{GOOD}\n[materials.unused]\ncolor = [0, 1, 0]\n")).unwrap();
        assert_eq!(s.world(NumberFormat::F32).unwrap().materials.len(), 1);
    }

    /// Every field written, one a line, so that a test can break any one.
    const FULL: &str = r#"
[image]
width = 320
height = 240
samples = 1
adaptive = 0
max_depth = 6
background = [0.1, 0.2, 0.3]
ambient = [0.1, 0.1, 0.1]

[camera]
eye = [0, 1, -5]
look_at = [0, 1, 0]
up = [0, 1, 0]
fov = 45

[materials.red]
color = [1, 0, 0]
diffuse = 0.8
specular = 0.5
shininess = 32
reflect = 0.1
transmit = 0.2
ior = 1.5
checker = { color = [0, 0, 1], size = 1 }

[[sphere]]
center = [0, 1, 0]
radius = 1
material = "red"

[[plane]]
point = [0, 0, 0]
normal = [0, 1, 0]
material = "red"

[[light]]
position = [5, 5, -5]
color = [1, 1, 1]
"#;

    /// FULL with `key` in `section` set to `value`, and the line it is on.
    fn with(section: &str, key: &str, value: &str) -> (String, usize) {
        let mut lines: Vec<String> = FULL.lines().map(str::to_owned).collect();
        let head = lines.iter().position(|l| l == section).expect(section);
        let at = head
            + lines[head..]
                .iter()
                .position(|l| l.starts_with(&format!("{key} =")))
                .expect(key);
        lines[at] = format!("{key} = {value}");
        (lines.join("\n"), at + 1)
    }

    #[test]
    fn every_field_of_full_is_accepted_and_used() {
        let w = parse(FULL).unwrap().world(NumberFormat::F32).unwrap();
        assert_eq!((w.spheres.len(), w.planes.len(), w.lights.len()), (1, 1, 1));
        assert_eq!(w.background, [0.1, 0.2, 0.3]);
    }

    /// Each bad number is refused, naming the file, its line and its field,
    /// and saying what the field must be and what the file wrote.
    #[test]
    fn out_of_range_and_non_finite_numbers_are_refused() {
        let cases: &[(&str, &str, &str, &str, &str)] = &[
            // section, key, value, field named, message contains
            ("[image]", "width", "0", "image.width", "must be 1 to 8192, got 0"),
            (
                "[image]",
                "height",
                "8193",
                "image.height",
                "must be 1 to 8192, got 8193",
            ),
            ("[image]", "samples", "17", "image.samples", "must be 1 to 16, got 17"),
            ("[image]", "samples", "0", "image.samples", "got 0"),
            (
                "[image]",
                "adaptive",
                "nan",
                "image.adaptive",
                "must be 0 (off) to 1, got nan",
            ),
            ("[image]", "adaptive", "-0.5", "image.adaptive", "got -0.5"),
            (
                "[image]",
                "max_depth",
                "17",
                "image.max_depth",
                "must be 0 to 16, got 17",
            ),
            (
                "[image]",
                "background",
                "[1e30, 1e30, 1e30]",
                "image.background[0]",
                "must be 0 to 1, got 1e30",
            ),
            ("[image]", "ambient", "[0.1, nan, 0.1]", "image.ambient[1]", "got nan"),
            (
                "[camera]",
                "eye",
                "[0, inf, -5]",
                "camera.eye[1]",
                "must be a finite number within ±1e9, got inf",
            ),
            ("[camera]", "look_at", "[0, 1, 2e9]", "camera.look_at[2]", "got 2e9"),
            ("[camera]", "up", "[nan, 1, 0]", "camera.up[0]", "got nan"),
            ("[camera]", "up", "[0, 0, 0]", "camera.up", "must not be zero"),
            ("[camera]", "up", "[0, 0, 3]", "camera.up", "must not be parallel"),
            ("[camera]", "fov", "0", "camera.fov", "between 0 and 180 degrees, got 0"),
            ("[camera]", "fov", "180", "camera.fov", "got 180"),
            ("[camera]", "fov", "-inf", "camera.fov", "got -inf"),
            (
                "[materials.red]",
                "color",
                "[nan, nan, nan]",
                "materials.red.color[0]",
                "must be 0 to 1, got nan",
            ),
            (
                "[materials.red]",
                "color",
                "[1, 1.5, 0]",
                "materials.red.color[1]",
                "got 1.5",
            ),
            (
                "[materials.red]",
                "color",
                "[1, 0, -0.1]",
                "materials.red.color[2]",
                "got -0.1",
            ),
            (
                "[materials.red]",
                "diffuse",
                "2",
                "materials.red.diffuse",
                "must be 0 to 1, got 2",
            ),
            (
                "[materials.red]",
                "specular",
                "-0.5",
                "materials.red.specular",
                "got -0.5",
            ),
            (
                "[materials.red]",
                "shininess",
                "0",
                "materials.red.shininess",
                "must be 1 to 10000, got 0",
            ),
            (
                "[materials.red]",
                "shininess",
                "10001",
                "materials.red.shininess",
                "got 10001",
            ),
            ("[materials.red]", "reflect", "nan", "materials.red.reflect", "got nan"),
            (
                "[materials.red]",
                "transmit",
                "inf",
                "materials.red.transmit",
                "must be 0 to 1, got inf",
            ),
            (
                "[materials.red]",
                "ior",
                "-inf",
                "materials.red.ior",
                "must be 0.25 to 4, got -inf",
            ),
            ("[materials.red]", "ior", "0.2", "materials.red.ior", "got 0.2"),
            ("[materials.red]", "ior", "4.5", "materials.red.ior", "got 4.5"),
            (
                "[materials.red]",
                "checker",
                "{ color = [0, 0, 1], size = nan }",
                "materials.red.checker.size",
                "must be positive (1e-9 to 1e9), got nan",
            ),
            (
                "[materials.red]",
                "checker",
                "{ color = [0, 0, 1], size = 0 }",
                "materials.red.checker.size",
                "got 0",
            ),
            (
                "[materials.red]",
                "checker",
                "{ color = [0, 2, 1], size = 1 }",
                "materials.red.checker.color[1]",
                "got 2",
            ),
            (
                "[[sphere]]",
                "center",
                "[1e30, 1, 0]",
                "sphere[0].center[0]",
                "got 1e30",
            ),
            (
                "[[sphere]]",
                "radius",
                "-1.3",
                "sphere[0].radius",
                "must be positive (1e-9 to 1e9), got -1.3",
            ),
            ("[[sphere]]", "radius", "nan", "sphere[0].radius", "got nan"),
            ("[[sphere]]", "radius", "1e-10", "sphere[0].radius", "got 1e-10"),
            // Beyond f32: reported as written, not as the inf it became.
            ("[[sphere]]", "radius", "1e300", "sphere[0].radius", "got 1e300"),
            ("[[plane]]", "point", "[-inf, 0, 0]", "plane[0].point[0]", "got -inf"),
            ("[[plane]]", "normal", "[0, nan, 0]", "plane[0].normal[1]", "got nan"),
            (
                "[[plane]]",
                "normal",
                "[0, 0, 0]",
                "plane[0].normal",
                "must not be zero",
            ),
            (
                "[[light]]",
                "position",
                "[5, 5, -1e30]",
                "light[0].position[2]",
                "got -1e30",
            ),
            (
                "[[light]]",
                "color",
                "[17, 1, 1]",
                "light[0].color[0]",
                "must be 0 to 16, got 17",
            ),
            ("[[light]]", "color", "[1, -1, 1]", "light[0].color[1]", "got -1"),
            ("[[light]]", "color", "[1, 1, nan]", "light[0].color[2]", "got nan"),
            // Integer fields refuse what is not an integer in their range while parsing.
            ("[image]", "width", "inf", "image.width", "invalid type"),
            ("[image]", "samples", "99999999999", "image.samples", "invalid value"),
            ("[image]", "max_depth", "1e30", "image.max_depth", "invalid type"),
            (
                "[materials.red]",
                "shininess",
                "nan",
                "materials.red.shininess",
                "invalid type",
            ),
            (
                "[materials.red]",
                "shininess",
                "-1",
                "materials.red.shininess",
                "invalid value",
            ),
        ];
        for &(section, key, value, field, says) in cases {
            let (text, line) = with(section, key, value);
            let e = parse(&text)
                .err()
                .unwrap_or_else(|| panic!("{key} = {value} was accepted"));
            assert_eq!(
                (e.line, e.field.as_deref()),
                (Some(line), Some(field)),
                "{key} = {value}: {e}"
            );
            assert!(
                e.to_string().starts_with(&format!("t.toml:{line}: {field}: ")) && e.message.contains(says),
                "{key} = {value}: {e}"
            );
        }
    }

    /// TOML writes NaN and infinity six ways; all are refused.
    #[test]
    fn every_toml_spelling_of_nan_and_infinity_is_refused() {
        for v in ["nan", "+nan", "-nan", "inf", "+inf", "-inf"] {
            for (section, key, value) in [
                ("[materials.red]", "ior", v.to_owned()),
                ("[[sphere]]", "center", format!("[0, {v}, 0]")),
                ("[camera]", "fov", v.to_owned()),
                ("[camera]", "eye", format!("[{v}, 1, -5]")),
            ] {
                let (text, line) = with(section, key, &value);
                let e = parse(&text)
                    .err()
                    .unwrap_or_else(|| panic!("{key} = {value} was accepted"));
                assert_eq!(e.line, Some(line), "{e}");
                assert!(e.message.ends_with(&format!("got {v}")), "{e}");
            }
        }
    }

    #[test]
    fn the_ends_of_every_range_are_accepted() {
        for (section, key, value) in [
            ("[image]", "width", "8192"),
            ("[image]", "samples", "16"),
            ("[image]", "adaptive", "1"),
            ("[image]", "max_depth", "0"),
            ("[image]", "max_depth", "16"),
            ("[image]", "background", "[1, 1, 1]"),
            ("[image]", "ambient", "[0, 0, 0]"),
            ("[camera]", "eye", "[-1e9, 1, -1e9]"),
            ("[camera]", "up", "[0, 1e-30, 0]"),
            ("[camera]", "fov", "1e-7"),
            ("[camera]", "fov", "179.9"),
            ("[materials.red]", "shininess", "1"),
            ("[materials.red]", "shininess", "10000"),
            ("[materials.red]", "ior", "0.25"),
            ("[materials.red]", "ior", "4"),
            ("[materials.red]", "transmit", "1"),
            ("[materials.red]", "checker", "{ color = [1, 1, 1], size = 1e-9 }"),
            ("[[sphere]]", "radius", "1e9"),
            ("[[plane]]", "normal", "[0, 1e9, 0]"),
            ("[[light]]", "position", "[1e9, 1e9, -1e9]"),
            ("[[light]]", "color", "[16, 0, 16]"),
        ] {
            let (text, _) = with(section, key, value);
            if let Err(e) = parse(&text) {
                panic!("{key} = {value} refused: {e}");
            }
        }
    }

    #[test]
    fn looking_straight_down_along_the_default_up_names_a_written_line() {
        let e = parse(&GOOD.replace("eye = [0, 1, -5]", "eye = [0, 9, 0]"))
            .err()
            .unwrap();
        assert_eq!((e.line, e.field.as_deref()), (Some(4), Some("camera.look_at")), "{e}");
        assert!(e.message.contains("set camera.up"), "{e}");
    }

    #[test]
    fn a_number_on_a_later_line_of_an_array_is_found_there() {
        let text = FULL.replace("center = [0, 1, 0]", "center = [\n  0,\n  1,\n  nan,\n]");
        let e = parse(&text).err().unwrap();
        let line = text.lines().position(|l| l.trim() == "nan,").unwrap() + 1;
        assert_eq!(
            (e.line, e.field.as_deref()),
            (Some(line), Some("sphere[0].center[2]")),
            "{e}"
        );
    }
}
