//! The command line: a module a command, and the arguments several share.

pub mod bench;
pub mod chain;
pub mod chart;
pub mod compare;
pub mod outputs;
pub mod reference;
pub mod render;
pub mod scan;
pub mod schedule;
pub mod serve;
pub mod timeline;

use anyhow::{Context, Result};
use host_tool::scene::Scene;
use protocol::NumberFormat;
use std::path::{Path, PathBuf};

pub use outputs::Outputs;

/// `--number`: the arithmetic the nodes render with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Number {
    F32,
    /// Q16.16 fixed point.
    Fixed,
    /// The cheapest format whose predicted error meets the target.
    Auto,
}

impl Number {
    /// The format asked for; `None` for the cheapest that meets the target.
    pub fn format(self) -> Option<NumberFormat> {
        match self {
            Number::F32 => Some(NumberFormat::F32),
            Number::Fixed => Some(NumberFormat::Fixed16),
            Number::Auto => None,
        }
    }

    /// The format asked for, or for `auto` the cheapest that meets the
    /// default error target on `scene`.
    pub fn for_scene(self, scene: &Scene) -> Result<NumberFormat> {
        match self.format() {
            Some(number) => Ok(number),
            None => Ok(scene.number_format(None, host_tool::fit::DEFAULT_TARGET, false)?),
        }
    }
}

/// `WxH`, as `--size` takes it: each side within what a scene file may
/// give ([`host_tool::scene::MAX_SIDE`]), since it replaces the file's.
pub fn parse_size(s: &str) -> Result<(u16, u16), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("expected WxH, like 64x64, got {s:?}"))?;
    let max = host_tool::scene::MAX_SIDE as u32;
    let side = |v: &str, what: &str| match v.parse::<u32>() {
        Ok(n) if (1..=max).contains(&n) => Ok(n as u16),
        _ => Err(format!("{what} must be 1 to {max}, got {v:?} in {s:?}")),
    };
    Ok((side(w, "width")?, side(h, "height")?))
}

/// A number within `lo..=hi`: clap's own `f64` parser takes `inf` and `NaN`.
fn number_in(s: &str, lo: f64, hi: f64) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if (lo..=hi).contains(&v) => Ok(v),
        _ => Err(format!("expected a number from {lo} to {hi}, got {s:?}")),
    }
}

/// `--stall-timeout`: seconds, a tenth to a day.
pub fn parse_stall_timeout(s: &str) -> Result<f64, String> {
    number_in(s, 0.1, 86_400.0)
}

/// `--sim-slowdown`: 1 (host speed) to 1000 times slower.
pub fn parse_slowdown(s: &str) -> Result<f64, String> {
    number_in(s, 1.0, 1000.0)
}

/// `--target`: a share of the smallest feature, above 0 and at most 1.
pub fn parse_target(s: &str) -> Result<f64, String> {
    match number_in(s, 0.0, 1.0) {
        Ok(v) if v > 0.0 => Ok(v),
        _ => Err(format!("expected a share above 0 and at most 1, got {s:?}")),
    }
}

/// A patch's edge, 1 to [`protocol::MAX_PATCH_EDGE`] pixels.
pub fn patch_edge() -> clap::builder::RangedI64ValueParser<u8> {
    clap::value_parser!(u8).range(1..=protocol::MAX_PATCH_EDGE as i64)
}

/// A scene file, at `size` if one is given.
pub fn load_sized(path: &Path, size: Option<(u16, u16)>) -> Result<Scene> {
    let mut scene = Scene::load(path)?;
    if let Some((w, h)) = size {
        scene.set_size(w, h);
    }
    Ok(scene)
}

/// The scenes asked for, or every bundled one.
pub fn scenes_or_bundled(asked: &[PathBuf]) -> Result<Vec<PathBuf>> {
    if !asked.is_empty() {
        return Ok(asked.to_vec());
    }
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenes");
    let mut found: Vec<PathBuf> = std::fs::read_dir(&dir)
        .with_context(|| format!("listing the bundled scenes in {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    found.sort();
    Ok(found)
}

pub fn write_json(path: &Path, json: String) -> Result<()> {
    host_tool::output::write_atomic(path, (json + "\n").as_bytes())
}
