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

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Image {
    pub width: Spanned<u16>,
    pub height: Spanned<u16>,
    pub samples: Spanned<u8>,
    /// Supersample only where the grid's corners differ by more than this.
    pub adaptive: Spanned<f32>,
    pub max_depth: u8,
    pub background: [f32; 3],
    pub ambient: [f32; 3],
}

impl Default for Image {
    fn default() -> Self {
        Image {
            width: Spanned::new(0..0, 320),
            height: Spanned::new(0..0, 240),
            samples: Spanned::new(0..0, 1),
            adaptive: Spanned::new(0..0, 0.0),
            max_depth: protocol::DEFAULT_MAX_DEPTH,
            background: [0.0, 0.0, 0.0],
            ambient: [0.1, 0.1, 0.1],
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    pub eye: [f64; 3],
    pub look_at: Spanned<[f64; 3]>,
    #[serde(default = "default_up")]
    pub up: Spanned<[f64; 3]>,
    /// Vertical field of view, degrees.
    #[serde(default = "default_fov")]
    pub fov: Spanned<f64>,
}

fn default_up() -> Spanned<[f64; 3]> {
    Spanned::new(0..0, [0.0, 1.0, 0.0])
}
fn default_fov() -> Spanned<f64> {
    Spanned::new(0..0, 45.0)
}

#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields, default)]
pub struct MaterialSpec {
    pub color: [f32; 3],
    pub diffuse: f32,
    pub specular: f32,
    pub shininess: u16,
    pub reflect: f32,
    pub transmit: f32,
    pub ior: f32,
    pub checker: Option<CheckerSpec>,
}

impl Default for MaterialSpec {
    fn default() -> Self {
        MaterialSpec {
            color: [1.0; 3],
            diffuse: 0.8,
            specular: 0.0,
            shininess: 32,
            reflect: 0.0,
            transmit: 0.0,
            ior: 1.5,
            checker: None,
        }
    }
}

#[derive(Debug, Deserialize, Clone)]
#[serde(deny_unknown_fields)]
pub struct CheckerSpec {
    pub color: [f32; 3],
    pub size: Spanned<f32>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SphereSpec {
    pub center: [f32; 3],
    pub radius: Spanned<f32>,
    pub material: Spanned<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlaneSpec {
    pub point: [f32; 3],
    pub normal: Spanned<[f32; 3]>,
    pub material: Spanned<String>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LightSpec {
    pub position: [f32; 3],
    #[serde(default = "white")]
    pub color: [f32; 3],
}

fn white() -> [f32; 3] {
    [1.0; 3]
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

    fn validate(&self) -> Result<(), SceneError> {
        let f = &self.file;
        for (name, v) in [("image.width", &f.image.width), ("image.height", &f.image.height)] {
            if *v.get_ref() == 0 {
                return Err(self.err(&v.span(), name.into(), "must be at least 1".into()));
            }
        }
        if !(1..=16).contains(f.image.samples.get_ref()) {
            return Err(self.err(
                &f.image.samples.span(),
                "image.samples".into(),
                format!("must be 1 to 16, got {}", f.image.samples.get_ref()),
            ));
        }
        let adaptive = *f.image.adaptive.get_ref();
        if !(0.0..=1.0).contains(&adaptive) {
            return Err(self.err(
                &f.image.adaptive.span(),
                "image.adaptive".into(),
                format!("must be 0 (off) to 1, got {adaptive}"),
            ));
        }
        let fov = *f.camera.fov.get_ref();
        if !(fov > 0.0 && fov < 180.0) {
            return Err(self.err(
                &f.camera.fov.span(),
                "camera.fov".into(),
                format!("must be between 0 and 180 degrees, got {fov}"),
            ));
        }
        let forward = sub(*f.camera.look_at.get_ref(), f.camera.eye);
        if norm(forward) == 0.0 {
            return Err(self.err(
                &f.camera.look_at.span(),
                "camera.look_at".into(),
                "must differ from camera.eye".into(),
            ));
        }
        if norm(cross(*f.camera.up.get_ref(), forward)) < 1e-9 * norm(forward) {
            return Err(self.err(
                &f.camera.up.span(),
                "camera.up".into(),
                "must not be parallel to the view direction".into(),
            ));
        }
        for (name, m) in &f.materials {
            if let Some(c) = &m.checker {
                if !c.size.get_ref().is_finite() || *c.size.get_ref() <= 0.0 {
                    return Err(self.err(
                        &c.size.span(),
                        format!("materials.{name}.checker.size"),
                        format!("must be positive, got {}", c.size.get_ref()),
                    ));
                }
            }
        }
        for (i, s) in f.sphere.iter().enumerate() {
            if !s.radius.get_ref().is_finite() || *s.radius.get_ref() <= 0.0 {
                return Err(self.err(
                    &s.radius.span(),
                    format!("sphere[{i}].radius"),
                    format!("must be positive, got {}", s.radius.get_ref()),
                ));
            }
            self.check_material(&s.material, format!("sphere[{i}].material"))?;
        }
        for (i, p) in f.plane.iter().enumerate() {
            let n = p.normal.get_ref();
            if n.iter().all(|&c| c == 0.0) {
                return Err(self.err(
                    &p.normal.span(),
                    format!("plane[{i}].normal"),
                    "must not be zero".into(),
                ));
            }
            self.check_material(&p.material, format!("plane[{i}].material"))?;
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
        let s3 = |v: &mut [f32; 3]| v.iter_mut().for_each(|c| *c = (*c as f64 * k) as f32);
        f.camera.eye = f.camera.eye.map(|c| c * k);
        let look = f.camera.look_at.get_ref().map(|c| c * k);
        f.camera.look_at = Spanned::new(0..0, look);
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
        let mut b = crate::fit::Bounds::new(f.camera.eye);
        for s in &f.sphere {
            let r = *s.radius.get_ref() as f64;
            b.add(s.center.map(|c| c as f64 - r));
            b.add(s.center.map(|c| c as f64 + r));
        }
        for l in &f.light {
            b.add(l.position.map(f64::from));
        }
        for p in &f.plane {
            b.add(p.point.map(f64::from));
        }
        b
    }

    /// What the error prediction needs: the box, the smallest feature and
    /// how far away features are for their size.
    pub fn metrics(&self) -> crate::fit::Metrics {
        let f = &self.file;
        let mut angular = 0.0f64;
        for s in &f.sphere {
            angular = angular.max(norm(sub(f.camera.eye, s.center.map(f64::from))) / *s.radius.get_ref() as f64);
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
            let n = p.normal.get_ref().map(f64::from);
            let h = sub(f.camera.eye, p.point.map(f64::from));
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
        let mut m = f64::INFINITY;
        for s in &f.sphere {
            let r = *s.radius.get_ref() as f64;
            m = m.min(r);
            let d = norm(sub(f.camera.eye, s.center.map(f64::from)));
            m = m.min((d - r).abs().max(1e-12));
        }
        for c in f.materials.values().filter_map(|m| m.checker.as_ref()) {
            m = m.min(*c.size.get_ref() as f64);
        }
        for p in &f.plane {
            let n = p.normal.get_ref().map(f64::from);
            let h = sub(f.camera.eye, p.point.map(f64::from));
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
                    color: m.color,
                    diffuse: m.diffuse,
                    specular: m.specular,
                    shininess: m.shininess,
                    reflect: m.reflect,
                    transmit: m.transmit,
                    ior: m.ior,
                    checker: m.checker.as_ref().map(|c| Checker {
                        color: c.color,
                        size: *c.size.get_ref(),
                    }),
                })
                .map_err(|_| full("materials"))?;
        }
        let mut spheres = HVec::new();
        for s in &f.sphere {
            spheres
                .push(Sphere {
                    center: s.center,
                    radius: *s.radius.get_ref(),
                    material: index(s.material.get_ref()),
                })
                .map_err(|_| full("spheres"))?;
        }
        let mut planes = HVec::new();
        for p in &f.plane {
            let n = p.normal.get_ref().map(f64::from);
            let n = scale(n, 1.0 / norm(n)).map(|c| c as f32);
            planes
                .push(Plane {
                    point: p.point,
                    normal: n,
                    material: index(p.material.get_ref()),
                })
                .map_err(|_| full("planes"))?;
        }
        let mut lights = HVec::new();
        for l in &f.light {
            lights
                .push(Light {
                    position: l.position,
                    color: l.color,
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
            max_depth: f.image.max_depth,
            epsilon: (self.fit_box().half_extent() * 1e-4) as f32,
            epsilon_rel: 0.0,
            background: f.image.background,
            ambient: f.image.ambient,
            materials,
            spheres,
            planes,
            lights,
        })
    }

    /// The camera as basis vectors, computed in f64 once, here.
    fn camera(&self) -> Camera {
        let c = &self.file.camera;
        let forward = normalize(sub(*c.look_at.get_ref(), c.eye));
        let right = normalize(cross(*c.up.get_ref(), forward));
        let up = cross(forward, right);
        let half_h = (c.fov.get_ref().to_radians() / 2.0).tan();
        let half_w = half_h * self.width() as f64 / self.height() as f64;
        let f32s = |v: [f64; 3]| v.map(|x| x as f32);
        Camera {
            eye: f32s(c.eye),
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
}
