//! The command line: a module a command, and the arguments several share.

pub mod bench;
pub mod chain;
pub mod chart;
pub mod compare;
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

/// `WxH`, as `--size` takes it.
pub fn parse_size(s: &str) -> Result<(u16, u16), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("expected WxH, like 64x64, got {s:?}"))?;
    let w: u16 = w.parse().map_err(|_| format!("bad width in {s:?}"))?;
    let h: u16 = h.parse().map_err(|_| format!("bad height in {s:?}"))?;
    if w == 0 || h == 0 {
        return Err(format!("size must be at least 1x1, got {s:?}"));
    }
    Ok((w, h))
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

/// Refuses an output path whose directory cannot take a file, by making
/// (and dropping) a temporary file beside where it will go.
pub fn check_writable(path: &Path) -> Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    if !dir.is_dir() {
        anyhow::bail!(
            "cannot write {}: there is no directory {}",
            path.display(),
            dir.display()
        );
    }
    tempfile::NamedTempFile::new_in(dir).map(drop).map_err(|e| {
        anyhow::anyhow!(
            "cannot write {}: {} refuses new files ({})",
            path.display(),
            dir.display(),
            e.kind()
        )
    })
}

pub fn write_json(path: &Path, json: String) -> Result<()> {
    host_tool::output::write_atomic(path, (json + "\n").as_bytes())
}
