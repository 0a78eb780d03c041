//! Where a command will write, checked before it does any work: a bad path
//! fails at once, not after a render, and no output can take the place of
//! a directory, a device, a FIFO or another output of the same command.

use anyhow::{bail, Result};
use std::path::{Path, PathBuf};

/// The files one command writes, and those it reads, which none of them
/// may replace.
#[derive(Default)]
pub struct Outputs {
    /// Each file, what it is, and the extension its name must have.
    files: Vec<(PathBuf, &'static str, Option<&'static str>)>,
    inputs: Vec<(PathBuf, &'static str)>,
}

impl Outputs {
    pub fn new() -> Outputs {
        Outputs::default()
    }

    /// A PNG picture: its name must end in `.png`.
    pub fn png(self, path: &Path, what: &'static str) -> Outputs {
        self.with(path, what, Some("png"))
    }

    /// An SVG chart and the PNG written beside it.
    pub fn chart(self, path: &Path, what: &'static str) -> Outputs {
        let png = path.with_extension("png");
        self.with(path, what, Some("svg")).with(&png, "the chart's PNG", None)
    }

    /// A JSON file, if one is asked for: its name must end in `.json`.
    pub fn json(self, path: Option<&Path>, what: &'static str) -> Outputs {
        match path {
            Some(p) => self.with(p, what, Some("json")),
            None => self,
        }
    }

    /// Files the command reads: an output that is one of them is refused.
    pub fn reads<'a>(mut self, paths: impl IntoIterator<Item = &'a Path>, what: &'static str) -> Outputs {
        self.inputs.extend(paths.into_iter().map(|p| (p.to_path_buf(), what)));
        self
    }

    fn with(mut self, path: &Path, what: &'static str, ext: Option<&'static str>) -> Outputs {
        self.files.push((path.to_path_buf(), what, ext));
        self
    }

    /// Every file's name, place and directory; then that no two are one.
    pub fn check(self) -> Result<()> {
        for (path, what, ext) in &self.files {
            if let Some(ext) = ext {
                if path.extension().is_none_or(|e| !e.eq_ignore_ascii_case(ext)) {
                    bail!("{what} {} must end in .{ext}", path.display());
                }
            }
            check_writable(path)?;
        }
        let mut seen: Vec<(PathBuf, &str)> = Vec::new();
        for (path, what, _) in &self.files {
            let at = resolved(path);
            if let Some((_, first)) = seen.iter().find(|(p, _)| *p == at) {
                bail!(
                    "{} is given as both {first} and {what}: each needs a file of its own",
                    path.display()
                );
            }
            seen.push((at, what));
        }
        for (input, read_as) in &self.inputs {
            // An input that cannot be resolved is not there: reading it fails on its own.
            let Ok(input_at) = std::fs::canonicalize(input) else {
                continue;
            };
            if let Some((path, what, _)) = self.files.iter().find(|(p, ..)| resolved(p) == input_at) {
                bail!(
                    "{} would be written as {what} over {read_as} {}, which this command reads",
                    path.display(),
                    input.display()
                );
            }
        }
        Ok(())
    }
}

/// Where writing `path` lands: through a symbolic link to its target, as
/// [`host_tool::output`] writes, with the directory made absolute.
fn resolved(path: &Path) -> PathBuf {
    let path = host_tool::output::write_target(path);
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    match (std::fs::canonicalize(dir), path.file_name()) {
        (Ok(dir), Some(name)) => dir.join(name),
        _ => path,
    }
}

/// Refuses an output path that is not a plain file or whose directory
/// cannot take a file (by making, and dropping, a temporary file there).
fn check_writable(path: &Path) -> Result<()> {
    let target = host_tool::output::write_target(path);
    if let Ok(meta) = std::fs::metadata(&target) {
        if meta.is_dir() {
            bail!("cannot write {}: it is a directory", path.display());
        }
        if !meta.is_file() {
            bail!(
                "cannot write {}: it is not a plain file (a device, FIFO or socket), and would be replaced",
                path.display()
            );
        }
    }
    let dir = match target.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    if !dir.is_dir() {
        bail!(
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
