//! The charts the README shows: [accuracy against cost](draw),
//! [scaling](draw_scaling) and a render's [timeline](draw_timeline), each
//! written as SVG and as PNG. Here what both
//! need: the font, a legend drawn below the data, and labels placed where
//! they collide with nothing.

mod accuracy;
mod scaling;
mod timeline;

pub use accuracy::{draw, Point};
pub use scaling::draw_scaling;
pub use timeline::draw_timeline;

use anyhow::{anyhow, Context, Result};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use std::path::{Path, PathBuf};

const FONTS: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
];

/// Makes a font known to plotters (text is laid out even for SVG).
pub fn load_font() -> Result<()> {
    static LOADED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *LOADED.get_or_init(|| {
        let Some(font) = FONTS.iter().find_map(|p| std::fs::read(p).ok()) else {
            return false;
        };
        // ab_glyph wants the font for the life of the program.
        let font: &'static [u8] = Box::leak(font.into_boxed_slice());
        plotters::style::register_font("sans-serif", FontStyle::Normal, font).is_ok()
    });
    if !ok {
        anyhow::bail!(
            "the chart needs the DejaVu Sans font (apt-get install fonts-dejavu-core); looked in {}",
            FONTS.join(", ")
        );
    }
    Ok(())
}

/// Colours of the measured series, in the order series are drawn.
const PALETTE: [RGBColor; 6] = [
    RGBColor(200, 40, 40),
    RGBColor(40, 90, 200),
    RGBColor(230, 140, 20),
    RGBColor(20, 150, 90),
    RGBColor(140, 60, 170),
    RGBColor(90, 90, 90),
];

/// A chart that can be drawn on any plotters backend.
trait Figure {
    /// Width and height in pixels.
    fn size(&self) -> (u32, u32);
    fn draw_on<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static;
}

/// Draws `figure` as SVG at `svg` and as PNG beside it; returns the PNG's path.
fn svg_and_png(figure: &impl Figure, svg: &Path) -> Result<PathBuf> {
    load_font()?;
    {
        let root = SVGBackend::new(svg, figure.size()).into_drawing_area();
        figure.draw_on(&root)?;
        root.present().with_context(|| format!("writing {}", svg.display()))?;
    }
    let png = svg.with_extension("png");
    {
        let root = BitMapBackend::new(&png, figure.size()).into_drawing_area();
        figure.draw_on(&root)?;
        root.present().with_context(|| format!("writing {}", png.display()))?;
    }
    Ok(png)
}

/// A plotters drawing error as an [`anyhow::Error`].
fn drawing<E: std::error::Error + Send + Sync>(e: DrawingAreaErrorKind<E>) -> anyhow::Error {
    anyhow!("{e:?}")
}

/// How a legend entry shows its series.
#[derive(Clone, Copy)]
enum Mark {
    Dot(RGBColor),
    Line(RGBAColor),
    Dashed(RGBAColor),
}

/// Draws `entries` in `columns` columns filling `area`, which lies outside
/// every plot, so the legend hides no data.
fn legend<DB: DrawingBackend>(area: &DrawingArea<DB, Shift>, entries: &[(String, Mark)], columns: usize) -> Result<()>
where
    DB::ErrorType: 'static,
{
    const ROW: i32 = 22;
    let (width, _) = area.dim_in_pixel();
    let column = width as i32 / columns.max(1) as i32;
    let font = ("sans-serif", 14)
        .into_font()
        .color(&BLACK)
        .pos(Pos::new(HPos::Left, VPos::Center));
    for (i, (label, mark)) in entries.iter().enumerate() {
        let (x, y) = ((i % columns) as i32 * column + 12, (i / columns) as i32 * ROW + ROW / 2);
        match *mark {
            Mark::Dot(c) => area.draw(&Circle::new((x + 10, y), 5, c.filled())),
            Mark::Line(c) => area.draw(&PathElement::new([(x, y), (x + 20, y)], c.stroke_width(2))),
            Mark::Dashed(c) => [(x, x + 6), (x + 10, x + 16)]
                .into_iter()
                .try_for_each(|(a, b)| area.draw(&PathElement::new([(a, y), (b, y)], c.stroke_width(1)))),
        }
        .map_err(drawing)?;
        area.draw(&Text::new(label.as_str(), (x + 28, y), font.clone()))
            .map_err(drawing)?;
    }
    Ok(())
}

/// The page of a two-panel chart: `title` on white, two panels side by side
/// `height` pixels high, and below them the legend of `entries` in
/// `columns` columns. Returns the panels, left and right.
fn two_panels<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    height: u32,
    entries: &[(String, Mark)],
    columns: usize,
) -> Result<(DrawingArea<DB, Shift>, DrawingArea<DB, Shift>)>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(drawing)?;
    let titled = root
        .margin(10, 0, 0, 0)
        .titled(title, ("sans-serif", 20))
        .map_err(drawing)?;
    let (plots, below) = titled.split_vertically(height);
    legend(&below.margin(0, 0, 40, 0), entries, columns)?;
    let (left, right) = plots.split_horizontally(plots.dim_in_pixel().0 / 2);
    Ok((left, right))
}

/// Rows the legend of `entries` in `columns` columns takes, in pixels.
fn legend_height(entries: usize, columns: usize) -> u32 {
    entries.div_ceil(columns.max(1)) as u32 * 22 + 8
}

/// A box in pixels: left, top, width, height.
#[derive(Debug, Clone, Copy, PartialEq)]
struct PixelBox {
    x: i32,
    y: i32,
    w: i32,
    h: i32,
}

impl PixelBox {
    fn around((x, y): (i32, i32), r: i32) -> PixelBox {
        PixelBox {
            x: x - r,
            y: y - r,
            w: 2 * r,
            h: 2 * r,
        }
    }

    fn union(self, o: PixelBox) -> PixelBox {
        let (x, y) = (self.x.min(o.x), self.y.min(o.y));
        PixelBox {
            x,
            y,
            w: (self.x + self.w).max(o.x + o.w) - x,
            h: (self.y + self.h).max(o.y + o.h) - y,
        }
    }

    /// Pixels the two boxes share.
    fn overlap(self, o: PixelBox) -> i64 {
        let w = (self.x + self.w).min(o.x + o.w) - self.x.max(o.x);
        let h = (self.y + self.h).min(o.y + o.h) - self.y.max(o.y);
        if w > 0 && h > 0 {
            w as i64 * h as i64
        } else {
            0
        }
    }

    /// Pixels of this box outside `bounds`.
    fn outside(self, bounds: PixelBox) -> i64 {
        (self.w * self.h) as i64 - self.overlap(bounds)
    }
}

/// Places a label of each `size` beside its `anchor` (the marks it names):
/// right of it if that collides with nothing, else left, above, below or
/// at a corner, whichever first touches no other label, no `obstacle` and
/// stays in `bounds`; failing all, where it overlaps least. Returns each
/// label's top-left corner.
fn place_labels(
    anchors: &[PixelBox],
    sizes: &[(i32, i32)],
    obstacles: &[PixelBox],
    bounds: PixelBox,
) -> Vec<(i32, i32)> {
    const GAP: i32 = 3;
    let mut placed: Vec<PixelBox> = Vec::new();
    for (a, &(w, h)) in anchors.iter().zip(sizes) {
        let (left, right) = (a.x - GAP - w, a.x + a.w + GAP);
        let (above, below) = (a.y - GAP - h, a.y + a.h + GAP);
        let (middle, centre) = (a.y + (a.h - h) / 2, a.x + (a.w - w) / 2);
        let candidates = [
            (right, middle),
            (left, middle),
            (centre, above),
            (centre, below),
            (right, above),
            (right, below),
            (left, above),
            (left, below),
        ]
        .map(|(x, y)| PixelBox { x, y, w, h });
        let cost = |c: PixelBox| {
            let hits: i64 = placed.iter().chain(obstacles).map(|&o| c.overlap(o)).sum();
            hits + c.outside(bounds)
        };
        let best = candidates
            .iter()
            .copied()
            .find(|&c| cost(c) == 0)
            .or_else(|| candidates.iter().copied().min_by_key(|&c| cost(c)))
            .unwrap_or(candidates[0]);
        placed.push(best);
    }
    placed.iter().map(|b| (b.x, b.y)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn labels_of_crowded_marks_collide_with_nothing() {
        // Two marks 20 pixels apart (as "whitted" on two targets were),
        // a third just above, and labels as wide as a scene name.
        let marks = [(100, 100), (120, 100), (110, 80)];
        let anchors: Vec<PixelBox> = marks.iter().map(|&m| PixelBox::around(m, 6)).collect();
        let sizes = [(60, 14); 3];
        let bounds = PixelBox {
            x: 0,
            y: 0,
            w: 400,
            h: 300,
        };
        let at = place_labels(&anchors, &sizes, &anchors, bounds);
        let labels: Vec<PixelBox> = at
            .iter()
            .zip(sizes)
            .map(|(&(x, y), (w, h))| PixelBox { x, y, w, h })
            .collect();
        for (i, l) in labels.iter().enumerate() {
            assert_eq!(l.outside(bounds), 0, "label {i} leaves the plot");
            for m in &anchors {
                assert_eq!(l.overlap(*m), 0, "label {i} covers a mark");
            }
            for (j, o) in labels.iter().enumerate().filter(|&(j, _)| j != i) {
                assert_eq!(l.overlap(*o), 0, "labels {i} and {j} collide");
            }
        }
    }
}
