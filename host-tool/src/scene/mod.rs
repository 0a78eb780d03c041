//! Scene files: TOML written by hand, turned into the wire's [`World`].
//!
//! Errors name the file, the line and the field, like
//! `scenes/x.toml:14: sphere[2].radius: must be positive, got -1`.
//!
//! [`World`]: protocol::World

// By idea: `file` is the TOML format and its loading, `validate` the range
// of every number, `world` the checked scene as the nodes receive it.
mod file;
#[cfg(test)]
mod tests;
mod validate;
mod world;

pub use file::{CameraSpec, CheckerSpec, Image, LightSpec, MaterialSpec, PlaneSpec, SceneFile, SphereSpec, Vec3};
pub use validate::{
    MAX_COORDINATE, MAX_DEPTH, MAX_IOR, MAX_LENGTH, MAX_LIGHT, MAX_SHININESS, MAX_SIDE, MIN_IOR, MIN_LENGTH,
};

use std::fmt;
use std::path::PathBuf;
use toml::Spanned;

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

impl Scene {
    /// Checked to be 1 to 8192 when the file was read.
    pub fn width(&self) -> u16 {
        (*self.file.image.width.get_ref()).clamp(0, u16::MAX.into()) as u16
    }

    pub fn height(&self) -> u16 {
        (*self.file.image.height.get_ref()).clamp(0, u16::MAX.into()) as u16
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
        self.file.image.width = Spanned::new(0..0, width.into());
        self.file.image.height = Spanned::new(0..0, height.into());
    }
}

// Vector arithmetic in f64, here because both the checks and the world need it.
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
/// By `hypot`, so a vector of 1e-200 is not taken for zero.
pub(crate) fn norm(a: [f64; 3]) -> f64 {
    a[0].hypot(a[1]).hypot(a[2])
}
fn normalize(a: [f64; 3]) -> [f64; 3] {
    scale(a, 1.0 / norm(a))
}
