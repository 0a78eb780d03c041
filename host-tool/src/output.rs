//! What the user sees: PNG files (written whole or not at all), the live
//! terminal preview with its progress bar, the summary table and the JSON.

use anyhow::{Context, Result};
use serde::Serialize;
use std::io::Write;
use std::path::Path;
use std::time::{Duration, Instant};

/// Prints a line of a report to standard output, as `println!` does, but
/// when its reader has gone (`raychain … | head`) raychain stops there as
/// a filter killed by SIGPIPE would (status 141, its emulated boards
/// stopped) rather than panicking. Other write errors are reported the
/// same way with status 1.
#[macro_export]
macro_rules! out {
    ($($arg:tt)*) => {
        $crate::output::print_line(format_args!($($arg)*))
    };
}

/// What [`out!`] calls.
pub fn print_line(args: std::fmt::Arguments) {
    let mut stdout = std::io::stdout().lock();
    if let Err(e) = stdout.write_fmt(args).and_then(|_| stdout.write_all(b"\n")) {
        crate::processes::stop_all();
        if e.kind() == std::io::ErrorKind::BrokenPipe {
            std::process::exit(141);
        }
        eprintln!("raychain: writing to standard output: {e}");
        std::process::exit(1);
    }
}

/// Writes an RGB image as PNG via a temporary file and a rename, so a
/// reader never sees half a file, even while `--progressive-png` rewrites it.
pub fn write_png(path: &Path, width: u16, height: u16, rgb: &[u8]) -> Result<()> {
    write_image(path, width, height, rgb, png::ColorType::Rgb)
}

/// Writes one byte per pixel (object ids) as an 8-bit greyscale PNG, the same way.
pub fn write_gray_png(path: &Path, width: u16, height: u16, bytes: &[u8]) -> Result<()> {
    write_image(path, width, height, bytes, png::ColorType::Grayscale)
}

fn write_image(path: &Path, width: u16, height: u16, bytes: &[u8], color: png::ColorType) -> Result<()> {
    write_via_temp(path, |file| {
        let mut out = std::io::BufWriter::new(file);
        let mut enc = png::Encoder::new(&mut out, width as u32, height as u32);
        enc.set_color(color);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header()?;
        w.write_image_data(bytes)?;
        w.finish()?;
        Ok(out.flush()?)
    })
}

/// Writes `bytes` (JSON, say) whole or not at all, like the pictures.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    write_via_temp(path, |file| Ok(file.write_all(bytes)?))
}

/// The file writing `path` replaces: a symbolic link's target, even one
/// not made yet (the link stays a link), or `path` itself.
pub fn write_target(path: &Path) -> std::path::PathBuf {
    let mut at = path.to_path_buf();
    // As many links as the kernel follows (ELOOP beyond).
    for _ in 0..40 {
        match std::fs::read_link(&at) {
            Ok(to) => at = at.parent().unwrap_or(Path::new("")).join(to),
            Err(_) => break,
        }
    }
    at
}

/// Writes through a temporary file beside `path` and renames it into place.
/// The temporary file has a name of its own, so two writers never share
/// one, and it is removed if anything fails. Only a plain file is
/// replaced: a rename would put a file where a device or FIFO was.
fn write_via_temp(path: &Path, write: impl FnOnce(&mut std::fs::File) -> Result<()>) -> Result<()> {
    use std::os::unix::fs::PermissionsExt;
    let shown = path;
    let path = &write_target(path);
    if std::fs::metadata(path).is_ok_and(|m| !m.is_file()) {
        anyhow::bail!("cannot write {}: it is not a plain file", shown.display());
    }
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path.file_name().context("output path has no file name")?;
    let write_and_rename = || -> Result<()> {
        let mut tmp = tempfile::Builder::new()
            .prefix(&format!(".{}.", name.to_string_lossy()))
            .suffix(".partial")
            // What File::create gives (the umask applies), not tempfile's owner-only 0600.
            .permissions(std::fs::Permissions::from_mode(0o666))
            .tempfile_in(dir)?;
        write(tmp.as_file_mut())?;
        // The error alone: with it goes the temporary file, deleted, which
        // an exit before the error was dropped would leave behind.
        tmp.persist(path).map_err(|e| e.error)?;
        Ok(())
    };
    write_and_rename().with_context(|| format!("writing {}", shown.display()))
}

/// Reads an 8-bit RGB or RGBA PNG into RGB bytes.
pub fn read_png(path: &Path) -> Result<(u32, u32, Vec<u8>)> {
    let file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut dec = png::Decoder::new(std::io::BufReader::new(file));
    dec.set_transformations(png::Transformations::EXPAND);
    let mut reader = dec
        .read_info()
        .with_context(|| format!("{}: not a PNG", path.display()))?;
    let mut buf = vec![0; reader.output_buffer_size().context("image too large")?];
    let info = reader
        .next_frame(&mut buf)
        .with_context(|| format!("{}: damaged PNG", path.display()))?;
    let channels = match info.color_type {
        png::ColorType::Rgb => 3,
        png::ColorType::Rgba => 4,
        other => anyhow::bail!("{}: expected an RGB image, found {other:?}", path.display()),
    };
    let rgb = buf[..info.buffer_size()]
        .chunks_exact(channels)
        .flat_map(|p| [p[0], p[1], p[2]])
        .collect();
    Ok((info.width, info.height, rgb))
}

/// The picture drawn in the terminal as it fills in, with half-block
/// characters in 24-bit colour, and a progress line under it.
pub struct Preview {
    width: usize,
    height: usize,
    cols: usize,
    lines_drawn: usize,
    last: Option<Instant>,
    started: Instant,
    picture: bool,
}

impl Preview {
    /// `picture` off draws just the progress line.
    pub fn new(width: u16, height: u16, picture: bool) -> Preview {
        let term_cols = terminal_size::terminal_size().map_or(80, |(w, _)| w.0 as usize);
        let term_rows = terminal_size::terminal_size().map_or(24, |(_, h)| h.0 as usize);
        let (width, height) = (width as usize, height as usize);
        // Fit both ways; each character cell shows two pixel rows.
        let by_rows = (term_rows.saturating_sub(3) * 2 * width) / height.max(1);
        let cols = width.min(term_cols.saturating_sub(1)).min(by_rows).max(1);
        Preview {
            width,
            height,
            cols,
            lines_drawn: 0,
            last: None,
            started: Instant::now(),
            picture,
        }
    }

    pub fn update(&mut self, rgb: &[u8], done: usize, total: usize) {
        let now = Instant::now();
        if done < total && self.last.is_some_and(|t| now - t < Duration::from_millis(100)) {
            return;
        }
        self.last = Some(now);
        let mut out = String::new();
        if self.lines_drawn > 0 {
            out.push_str(&format!("\x1b[{}F", self.lines_drawn));
        }
        let mut lines = 0;
        if self.picture {
            let rows = (self.height * self.cols / self.width).max(1);
            for r in (0..rows).step_by(2) {
                for c in 0..self.cols {
                    let at = |row: usize| {
                        let y = (row * self.height / rows).min(self.height - 1);
                        let x = c * self.width / self.cols;
                        let i = (y * self.width + x) * 3;
                        (rgb[i], rgb[i + 1], rgb[i + 2])
                    };
                    let (t, b) = (at(r), at((r + 1).min(rows - 1)));
                    out.push_str(&format!(
                        "\x1b[38;2;{};{};{}m\x1b[48;2;{};{};{}m▀",
                        t.0, t.1, t.2, b.0, b.1, b.2
                    ));
                }
                out.push_str("\x1b[0m\n");
                lines += 1;
            }
        }
        let secs = self.started.elapsed().as_secs_f64().max(1e-9);
        // Patches differ in size once costly ones are cut: a rate by share done.
        let pixels = (self.width * self.height) as f64 * done as f64 / total.max(1) as f64;
        let bar = 30;
        let filled = done * bar / total.max(1);
        out.push_str(&format!(
            "\x1b[2K[{}{}] {done}/{total} patches  {:.0} pixels/s\n",
            "#".repeat(filled),
            "-".repeat(bar - filled),
            pixels / secs
        ));
        lines += 1;
        self.lines_drawn = lines;
        let mut stderr = std::io::stderr().lock();
        let _ = stderr.write_all(out.as_bytes());
        let _ = stderr.flush();
    }
}

/// Work per pixel, in what the nodes' clocks count: instructions under
/// QEMU `-icount`, the chip's cycles on an emulated RP2040, neither on wall time.
#[derive(Debug, Serialize, Clone, Copy, Default, PartialEq)]
pub struct PerPixel {
    #[serde(skip_serializing_if = "Option::is_none")]
    pub instructions_per_pixel: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cycles_per_pixel: Option<f64>,
}

impl PerPixel {
    /// `seconds` of node time over `pixels`, at `ticks`' rate of work.
    pub fn of(ticks: crate::Ticks, seconds: f64, pixels: u64) -> PerPixel {
        let per_pixel = |per_s: f64| (pixels > 0).then(|| seconds * per_s / pixels as f64);
        match ticks {
            crate::Ticks::Time => PerPixel::default(),
            crate::Ticks::Instructions { per_second } => PerPixel {
                instructions_per_pixel: per_pixel(per_second),
                cycles_per_pixel: None,
            },
            crate::Ticks::Cycles { hz } => PerPixel {
                instructions_per_pixel: None,
                cycles_per_pixel: per_pixel(hz),
            },
        }
    }

    /// Whichever of the two was counted.
    pub fn either(self) -> Option<f64> {
        self.instructions_per_pixel.or(self.cycles_per_pixel)
    }
}

#[derive(Debug, Serialize, Clone)]
pub struct NodeFigures {
    pub id: u16,
    pub board: String,
    pub patches: u32,
    pub pixels: u64,
    /// Share of the render, in the node's own clock, spent computing pixels.
    pub busy: f64,
    /// Share of the node's own span (first patch start to last result)
    /// in which it had no patch to work on.
    pub idle: f64,
    /// What a pixel cost this node, where its clock counts work.
    #[serde(flatten)]
    pub cost: PerPixel,
    /// Found failed, or cut off, during the render.
    pub lost: bool,
    /// When its results came back, in seconds since the render started:
    /// first and last, one span per stretch in the chain (two for a board
    /// that rebooted and rejoined).
    pub spans: Vec<(f64, f64)>,
}

#[derive(Debug, Serialize, Clone)]
pub struct LinkFigures {
    pub from: String,
    pub to: String,
    pub bytes_down: u64,
    pub bytes_up: u64,
    pub frames_dropped: u64,
}

#[derive(Debug, Serialize, Clone)]
pub struct Stats {
    pub wall_s: f64,
    /// What a pixel cost over the whole image, where nodes count work:
    /// the same whichever node rendered which patch.
    #[serde(flatten)]
    pub cost: PerPixel,
    pub pixels: u64,
    pub pixels_per_s: f64,
    pub patches: usize,
    /// What `wall_s` was measured on: "wall", or "emulated" where the
    /// host ran in lockstep with an emulated chain.
    pub clock: &'static str,
    pub nodes: Vec<NodeFigures>,
    pub links: Vec<LinkFigures>,
    pub faults: crate::control::FaultFigures,
}

impl Stats {
    pub fn print_table(&self, out: &mut impl Write) -> std::io::Result<()> {
        let of = if self.clock == "wall" { "" } else { " of emulated time" };
        writeln!(
            out,
            "rendered {} pixels in {:.2} s{of} ({:.0} pixels/s)",
            self.pixels, self.wall_s, self.pixels_per_s
        )?;
        if let Some(i) = self.cost.instructions_per_pixel {
            writeln!(out, "{i:.0} instructions per pixel over the image")?;
        }
        if let Some(c) = self.cost.cycles_per_pixel {
            writeln!(out, "{c:.0} cycles per pixel over the image")?;
        }
        let cost = |n: &NodeFigures| n.cost.either();
        let with_instr = self.nodes.iter().any(|n| cost(n).is_some());
        let cost_label = if self.cost.cycles_per_pixel.is_some() {
            "cycles/pixel"
        } else {
            "instr/pixel"
        };
        write!(
            out,
            "{:>5} {:>12} {:>8} {:>9} {:>6} {:>6}",
            "node", "board", "patches", "pixels", "busy", "idle"
        )?;
        writeln!(
            out,
            "{}",
            if with_instr {
                format!(" {cost_label:>12}")
            } else {
                String::new()
            }
        )?;
        for n in &self.nodes {
            write!(
                out,
                "{:>5} {:>12} {:>8} {:>9} {:>5.1}% {:>5.1}%",
                format!("{}{}", n.id, if n.lost { "x" } else { "" }),
                n.board,
                n.patches,
                n.pixels,
                n.busy * 100.0,
                n.idle * 100.0
            )?;
            writeln!(out, "{}", cost(n).map_or(String::new(), |i| format!(" {i:>12.0}")))?;
        }
        writeln!(
            out,
            "{:>6} {:>6} {:>12} {:>12} {:>8}",
            "from", "to", "bytes down", "bytes up", "dropped"
        )?;
        for l in &self.links {
            writeln!(
                out,
                "{:>6} {:>6} {:>12} {:>12} {:>8}",
                l.from, l.to, l.bytes_down, l.bytes_up, l.frames_dropped
            )?;
        }
        let f = &self.faults;
        if f.detected + f.patches_reissued + f.duplicates_dropped + f.bad_results + f.rendered_by_host > 0
            || f.frames_dropped > 0
        {
            write!(
                out,
                "faults: {} node(s) lost {:?}, {} patch(es) reissued, {} duplicate(s) dropped, {} frame(s) dropped",
                f.detected, f.lost, f.patches_reissued, f.duplicates_dropped, f.frames_dropped
            )?;
            if let Some(ms) = f.detect_ms {
                write!(out, ", detected within {ms:.0} ms")?;
            }
            if f.bad_results > 0 {
                write!(out, ", {} result(s) for no patch or undecodable", f.bad_results)?;
            }
            if f.rendered_by_host > 0 {
                write!(out, ", {} patch(es) rendered by the host", f.rendered_by_host)?;
            }
            writeln!(out)?;
        }
        for n in self.nodes.iter().filter(|n| n.spans.len() > 1) {
            let spans: Vec<String> = n.spans.iter().map(|(a, b)| format!("{a:.2}-{b:.2} s")).collect();
            writeln!(
                out,
                "node {} rebooted and rejoined: results {}",
                n.id,
                spans.join(" and ")
            )?;
        }
        Ok(())
    }
}

/// Reads an 8-bit greyscale PNG (object ids).
pub fn read_gray_png(path: &Path) -> Result<Vec<u8>> {
    let file = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    let mut reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .with_context(|| format!("{}: not a PNG", path.display()))?;
    let mut buf = vec![0; reader.output_buffer_size().context("image too large")?];
    let info = reader.next_frame(&mut buf)?;
    if info.color_type != png::ColorType::Grayscale {
        anyhow::bail!("{}: expected a greyscale object-id image", path.display());
    }
    buf.truncate(info.buffer_size());
    Ok(buf)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn a_write_is_whole_or_not_at_all_and_leaves_nothing_behind() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("p.png");
        write_png(&path, 2, 1, &[1, 2, 3, 4, 5, 6]).unwrap();
        assert_eq!(read_png(&path).unwrap(), (2, 1, vec![1, 2, 3, 4, 5, 6]));
        let first = std::fs::read(&path).unwrap();
        // Too few pixel bytes: the encoder fails, the old picture stays.
        assert!(write_png(&path, 2, 1, &[0; 5]).is_err());
        assert_eq!(std::fs::read(&path).unwrap(), first);
        write_atomic(&dir.path().join("p.json"), b"{}\n").unwrap();
        let mut names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        names.sort();
        assert_eq!(names, ["p.json", "p.png"], "no temporary file is left");
        // Readable as a plainly created file would be, not owner-only.
        let plain = dir.path().join("plain");
        std::fs::File::create(&plain).unwrap();
        let mode = |p: &Path| std::fs::metadata(p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode(&path), mode(&plain));
    }
}
