//! The world model: what nodes need to trace rays, and nothing more.
//!
//! The host derives it from a scene file: the camera is sent as ready-made
//! basis vectors, materials are deduplicated and shininess is an integer, so
//! a node needs no trigonometry and no `powf`.

use heapless::Vec;
use serde::{Deserialize, Serialize};

pub const MAX_MATERIALS: usize = 16;
pub const MAX_SPHERES: usize = 32;
pub const MAX_PLANES: usize = 8;
pub const MAX_LIGHTS: usize = 8;
/// Upper bound on a postcard-encoded [`World`]; the node's store is this big.
pub const MAX_WORLD_BYTES: usize = 2048;
/// Whitted's tracer, like INMOS's, stops after this many bounces by default.
pub const DEFAULT_MAX_DEPTH: u8 = 6;
/// Deepest recursion a node traces: each level is another frame of the
/// tracer on its stack, and glass spawns two rays a level.
pub const MAX_DEPTH: u8 = 16;
/// Most samples a pixel edge (256 rays a pixel), as INMOS's tracer.
pub const MAX_SAMPLES: u8 = 16;

pub type Vec3 = [f32; 3];

/// The arithmetic a node renders with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[repr(u8)]
pub enum NumberFormat {
    /// IEEE single precision: soft float on an M0+, hardware on an M4F.
    F32 = 0,
    /// Q16.16 fixed point: integer arithmetic, for boards without an FPU.
    Fixed16 = 1,
}

impl NumberFormat {
    pub const fn bit(self) -> u8 {
        1 << self as u8
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct World {
    pub number: NumberFormat,
    pub width: u16,
    pub height: u16,
    pub camera: Camera,
    /// Supersampling: `samples × samples` rays a pixel.
    pub samples: u8,
    /// Adaptive supersampling (INMOS's m.adaptive): trace the grid's four
    /// corner samples first and the rest only where their colours differ
    /// by more than this in some channel. 0 always traces the whole grid.
    pub adaptive: f32,
    pub max_depth: u8,
    /// Offset along the normal for secondary rays, in world units, and the
    /// part of it that grows with the hit point's magnitude (scale-aware,
    /// after Wächter and Binder, Ray Tracing Gems ch. 6): the offset is
    /// `epsilon + epsilon_rel * max(|p.x|, |p.y|, |p.z|)`.
    pub epsilon: f32,
    pub epsilon_rel: f32,
    pub background: Vec3,
    pub ambient: Vec3,
    pub materials: Vec<Material, MAX_MATERIALS>,
    pub spheres: Vec<Sphere, MAX_SPHERES>,
    pub planes: Vec<Plane, MAX_PLANES>,
    pub lights: Vec<Light, MAX_LIGHTS>,
}

/// A pinhole camera. The ray through image point (u, v) in [-1, 1]² is
/// `forward + u·right + v·up`, so `right` and `up` already carry the field of
/// view and the aspect ratio.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    pub eye: Vec3,
    pub forward: Vec3,
    pub right: Vec3,
    pub up: Vec3,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Material {
    pub color: Vec3,
    pub diffuse: f32,
    pub specular: f32,
    /// Phong exponent, an integer so every number format can afford it.
    pub shininess: u16,
    pub reflect: f32,
    pub transmit: f32,
    /// Index of refraction, used when `transmit > 0`.
    pub ior: f32,
    pub checker: Option<Checker>,
}

/// Checkerboard on a plane: squares of edge `size` alternating `color` with
/// the material's own colour.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Checker {
    pub color: Vec3,
    pub size: f32,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sphere {
    pub center: Vec3,
    pub radius: f32,
    pub material: u8,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Plane {
    pub point: Vec3,
    /// Unit normal.
    pub normal: Vec3,
    pub material: u8,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Light {
    /// Where a point light is; for a sun, the unit direction towards it.
    pub position: Vec3,
    pub color: Vec3,
    /// A sun: so far away that only its direction counts, the same at
    /// every point, and nothing beyond a surface can be behind it.
    pub directional: bool,
}

impl World {
    /// Encodes the world model into `buf`; the slice returned is what is sent.
    pub fn to_bytes<'a>(&self, buf: &'a mut [u8]) -> Result<&'a mut [u8], postcard::Error> {
        postcard::to_slice(self, buf)
    }

    pub fn from_bytes(bytes: &[u8]) -> Result<World, postcard::Error> {
        postcard::from_bytes(bytes)
    }
}
