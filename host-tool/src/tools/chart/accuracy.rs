//! Speed against accuracy: one point per method, scene and target, with
//! cost measured as instructions per pixel under QEMU `-icount` or cycles
//! per pixel on the emulated RP2040, and accuracy as PSNR and as FLIP (a
//! perceptual measure) against the f64 reference, a panel each.

use super::{drawing, legend, legend_height, place_labels, svg_and_png, Figure, Mark, PixelBox, PALETTE};
use anyhow::Result;
use plotters::coord::Shift;
use plotters::prelude::*;
use serde::Serialize;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Serialize)]
pub struct Point {
    pub scene: String,
    pub method: String,
    pub target: String,
    /// Instructions (QEMU) or cycles (RP2040) a pixel, as the target counts.
    pub cost_per_pixel: f64,
    /// `None` when the picture equals the reference.
    pub psnr_db: Option<f64>,
    /// Mean LDR-FLIP error; 0 when the picture equals the reference.
    pub flip_mean: f64,
}

/// Where an identical picture is drawn: above every finite PSNR.
const IDENTICAL_DB: f64 = 90.0;

/// Where a FLIP of 0 (an identical picture) is drawn on the log axis.
const IDENTICAL_FLIP: f64 = 1e-6;

/// Radius of a point's mark, in pixels.
const MARK: i32 = 6;

/// Marks of one scene closer than this (in pixels) share one label.
const SHARED_LABEL: i32 = 40;

fn series(p: &Point) -> String {
    format!("{} on {}", p.method, p.target)
}

/// Draws `points` as SVG at `svg` and as PNG beside it; returns the PNG's path.
pub fn draw(points: &[Point], svg: &Path) -> Result<PathBuf> {
    svg_and_png(&Accuracy { points }, svg)
}

struct Accuracy<'a> {
    points: &'a [Point],
}

impl Accuracy<'_> {
    /// Every series once, in drawing order.
    fn series(&self) -> Vec<String> {
        let mut names: Vec<String> = self.points.iter().map(series).collect();
        names.sort();
        names.dedup();
        names
    }

    fn legend(&self) -> Vec<(String, Mark)> {
        let mut entries: Vec<(String, Mark)> = self
            .series()
            .into_iter()
            .enumerate()
            .map(|(i, name)| (name, Mark::Dot(PALETTE[i % PALETTE.len()])))
            .collect();
        entries.push((
            format!("{IDENTICAL_DB} dB (and FLIP {IDENTICAL_FLIP:.0e}) line: identical to f64"),
            Mark::Line(BLACK.mix(0.3)),
        ));
        entries
    }
}

/// Marks of one scene close enough to share a name.
struct LabelGroup<'a> {
    scene: &'a str,
    /// The box around all its marks, and each mark's centre.
    marks: PixelBox,
    centres: Vec<(i32, i32)>,
}

/// 10000 as 10k, 1000000 as 1M: instruction counts as they are read.
fn count(v: f64) -> String {
    match v {
        v if v >= 1e6 => format!("{}M", v / 1e6),
        v if v >= 1e3 => format!("{}k", v / 1e3),
        v => format!("{v}"),
    }
}

impl Accuracy<'_> {
    /// The FLIP panel: the same points, mean FLIP on a log axis (lower is better).
    fn draw_flip<DB: DrawingBackend>(
        &self,
        area: &DrawingArea<DB, Shift>,
        x: std::ops::Range<f64>,
        x_desc: &str,
    ) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let mut chart = ChartBuilder::on(area)
            .caption("FLIP (lower is better)", ("sans-serif", 18))
            .margin(16)
            .x_label_area_size(48)
            .y_label_area_size(60)
            .build_cartesian_2d(x.clone().log_scale(), (IDENTICAL_FLIP / 2.0..1.0).log_scale())
            .map_err(drawing)?;
        chart
            .configure_mesh()
            .x_label_formatter(&|v| count(*v))
            .y_label_formatter(&|v| format!("{v:.0e}"))
            .x_desc(x_desc.split(':').next().unwrap_or(x_desc))
            .y_desc("mean FLIP against f64 (log)")
            .draw()
            .map_err(drawing)?;
        chart
            .draw_series(LineSeries::new(
                [(x.start, IDENTICAL_FLIP), (x.end, IDENTICAL_FLIP)],
                BLACK.mix(0.3),
            ))
            .map_err(drawing)?;
        for (i, name) in self.series().iter().enumerate() {
            let color = PALETTE[i % PALETTE.len()];
            let mine = self.points.iter().filter(|p| &series(p) == name);
            chart
                .draw_series(mine.map(|p| {
                    let y = p.flip_mean.max(IDENTICAL_FLIP);
                    Circle::new((p.cost_per_pixel.max(1.0), y), MARK as u32, color.filled())
                }))
                .map_err(drawing)?;
        }
        Ok(())
    }
}

impl Figure for Accuracy<'_> {
    fn size(&self) -> (u32, u32) {
        (1400, 560 + legend_height(self.legend().len(), 2))
    }

    fn draw_on<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE).map_err(drawing)?;
        let (plot, below) = root.split_vertically(560);
        let (plot, flip_plot) = plot.split_horizontally(800);
        let points = self.points;
        let xs = points.iter().map(|p| p.cost_per_pixel.max(1.0));
        let (lo, hi) = xs.fold((f64::MAX, 1.0f64), |(lo, hi), x| (lo.min(x), hi.max(x)));
        const COST: &str = "cost per pixel: QEMU instructions, RP2040 cycles (log scale)";
        self.draw_flip(&flip_plot, lo / 2.0..hi * 2.0, COST)?;
        let mut chart = ChartBuilder::on(&plot)
            .caption("raychain: accuracy against cost", ("sans-serif", 24))
            .margin(16)
            .x_label_area_size(48)
            .y_label_area_size(60)
            .build_cartesian_2d((lo / 2.0..hi * 2.0).log_scale(), 20.0..IDENTICAL_DB + 5.0)
            .map_err(drawing)?;
        chart
            .configure_mesh()
            .x_label_formatter(&|v| count(*v))
            .y_label_formatter(&|v| format!("{v:.0}"))
            .x_desc(COST)
            .y_desc("PSNR against f64 (dB)")
            .draw()
            .map_err(drawing)?;
        chart
            .draw_series(LineSeries::new(
                [(lo / 2.0, IDENTICAL_DB), (hi * 2.0, IDENTICAL_DB)],
                BLACK.mix(0.3),
            ))
            .map_err(drawing)?;
        let at = |p: &Point| {
            (
                p.cost_per_pixel.max(1.0),
                p.psnr_db.unwrap_or(IDENTICAL_DB).min(IDENTICAL_DB),
            )
        };
        for (i, name) in self.series().iter().enumerate() {
            let color = PALETTE[i % PALETTE.len()];
            let mine = points.iter().filter(|p| &series(p) == name);
            chart
                .draw_series(mine.map(|p| Circle::new(at(p), MARK as u32, color.filled())))
                .map_err(drawing)?;
        }
        // Scene names, one for each group of close marks of a scene, where
        // they cover no mark, no other name and not the identical line.
        let marks: Vec<PixelBox> = points
            .iter()
            .map(|p| PixelBox::around(chart.backend_coord(&at(p)), MARK))
            .collect();
        let mut groups: Vec<LabelGroup> = Vec::new();
        for (p, m) in points.iter().zip(&marks) {
            let centre = (m.x + MARK, m.y + MARK);
            let near = |c: &(i32, i32)| (c.0 - centre.0).abs().max((c.1 - centre.1).abs()) < SHARED_LABEL;
            match groups
                .iter_mut()
                .find(|g| g.scene == p.scene && g.centres.iter().any(near))
            {
                Some(g) => {
                    g.marks = g.marks.union(*m);
                    g.centres.push(centre);
                }
                None => groups.push(LabelGroup {
                    scene: &p.scene,
                    marks: *m,
                    centres: vec![centre],
                }),
            }
        }
        let font = ("sans-serif", 13).into_font().color(&BLACK);
        let sizes = groups
            .iter()
            .map(|g| {
                let (w, h) = root.estimate_text_size(g.scene, &font).map_err(drawing)?;
                Ok((w as i32, h as i32))
            })
            .collect::<Result<Vec<_>>>()?;
        let (xr, yr) = chart.plotting_area().get_pixel_range();
        let bounds = PixelBox {
            x: xr.start,
            y: yr.start,
            w: xr.end - xr.start,
            h: yr.end - yr.start,
        };
        let line_y = chart.backend_coord(&(lo, IDENTICAL_DB)).1;
        let mut obstacles = marks.clone();
        obstacles.push(PixelBox {
            x: bounds.x,
            y: line_y - 1,
            w: bounds.w,
            h: 2,
        });
        let anchors: Vec<PixelBox> = groups.iter().map(|g| g.marks).collect();
        for (g, corner) in groups.iter().zip(place_labels(&anchors, &sizes, &obstacles, bounds)) {
            root.draw(&Text::new(g.scene, corner, font.clone())).map_err(drawing)?;
        }
        legend(&below, &self.legend(), 2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tools::chart::load_font;

    #[test]
    fn chart_has_every_point_and_a_legend() {
        let p = |scene: &str, method: &str, target: &str, i: f64, db: Option<f64>| Point {
            scene: scene.into(),
            method: method.into(),
            target: target.into(),
            cost_per_pixel: i,
            psnr_db: db,
            flip_mean: db.map_or(0.0, |d| 10f64.powf(-d / 20.0)),
        };
        let points = [
            p("whitted", "fixed", "thumbv6m", 25_000.0, Some(42.8)),
            p("whitted", "f32", "thumbv6m", 85_000.0, None),
            p("uniform", "f32", "thumbv7em-hf", 550_000.0, Some(70.0)),
        ];
        if let Err(e) = load_font() {
            assert!(std::env::var_os("RAYCHAIN_REQUIRE_QEMU").is_none(), "{e}");
            eprintln!("skipping the chart test: {e}");
            return;
        }
        let dir = tempfile::tempdir().unwrap();
        let svg = dir.path().join("c.svg");
        let png = draw(&points, &svg).unwrap();
        assert!(std::fs::metadata(png).unwrap().len() > 1000);
        let text = std::fs::read_to_string(&svg).unwrap();
        for label in [
            "fixed on thumbv6m",
            "f32 on thumbv6m",
            "f32 on thumbv7em-hf",
            "whitted",
            "uniform",
            "PSNR",
            "FLIP",
        ] {
            assert!(text.contains(label), "no {label:?} in the chart");
        }
        assert_eq!(
            text.matches("<circle").count(),
            2 * 3 + 3,
            "three points on each panel and three legend marks"
        );
    }

    #[test]
    fn counts_read_as_thousands_and_millions() {
        assert_eq!(count(10_000.0), "10k");
        assert_eq!(count(1_000_000.0), "1M");
        assert_eq!(count(100.0), "100");
    }
}
