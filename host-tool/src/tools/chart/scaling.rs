//! A scaling sweep drawn: speedup and efficiency against chain size, side
//! by side, each against the ideal, the paper's unbuffered law and the
//! return link's bound.

use super::{drawing, legend_height, svg_and_png, two_panels, Figure, Mark, PALETTE};
use crate::tools::bench::ScalingPoint;
use anyhow::Result;
use plotters::coord::ranged1d::ValueFormatter;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// Draws a scaling sweep: measured speedups against the ideal N·K, the
/// paper's unbuffered (N+1)·K/2 and the return link's bound, and beside it
/// the same as efficiency (speedup over N).
pub fn draw_scaling(points: &[ScalingPoint], title: &str, svg: &Path) -> Result<PathBuf> {
    svg_and_png(&Scaling { points, title }, svg)
}

struct Scaling<'a> {
    points: &'a [ScalingPoint],
    title: &'a str,
}

const IDEAL: RGBAColor = RGBAColor(0, 0, 0, 0.45);
const PAPER: RGBColor = RGBColor(150, 80, 170);
const LEGEND_COLUMNS: usize = 2;

/// What one panel plots for a run: its speedup, or its efficiency.
#[derive(Clone, Copy, PartialEq)]
enum Panel {
    Speedup,
    Efficiency,
}

impl Panel {
    /// A speedup of `s` on `n` boards, as this panel shows it.
    fn of(self, s: f64, n: f64) -> f64 {
        match self {
            Panel::Speedup => s,
            Panel::Efficiency => s / n,
        }
    }
}

impl Scaling<'_> {
    /// Each measured series once, in the order of the runs.
    fn series(&self) -> Vec<(bool, String)> {
        let mut series: Vec<(bool, String)> = self.points.iter().map(|p| (p.buffered, series_name(p))).collect();
        series.dedup();
        series
    }

    fn runs_of(&self, (buffered, name): &(bool, String)) -> Vec<&ScalingPoint> {
        self.points
            .iter()
            .filter(|p| p.buffered == *buffered && &series_name(p) == name)
            .collect()
    }

    /// The chain sizes run, in order.
    fn sizes(&self) -> Vec<f64> {
        let mut v: Vec<usize> = self.points.iter().map(|p| p.nodes).collect();
        v.sort();
        v.dedup();
        v.into_iter().map(|n| n as f64).collect()
    }

    /// The N axis ends at the power of two at or above the largest chain.
    fn max_n(&self) -> f64 {
        let n = self.points.iter().map(|p| p.nodes).max().unwrap_or(1);
        n.next_power_of_two() as f64
    }

    fn legend(&self) -> Vec<(String, Mark)> {
        let mut entries = vec![
            ("ideal N·K".to_string(), Mark::Line(IDEAL)),
            ("paper, unbuffered: (N+1)·K/2".to_string(), Mark::Line(PAPER.into())),
        ];
        for (i, (_, name)) in self.series().iter().enumerate() {
            let color = PALETTE[i % PALETTE.len()];
            entries.push((name.clone(), Mark::Dot(color)));
            entries.push((format!("link bound, {name}"), Mark::Dashed(color.mix(0.6))));
        }
        entries
    }

    fn plot<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>, panel: Panel) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let max_n = self.max_n();
        let ticks: Vec<f64> = (0..).map(|k| 2f64.powi(k)).take_while(|&v| v <= max_n).collect();
        let n_axis = (0.8..max_n * 1.25).log_scale().with_key_points(ticks.clone());
        let mut builder = ChartBuilder::on(area);
        builder
            .caption(
                match panel {
                    Panel::Speedup => "speedup",
                    Panel::Efficiency => "efficiency",
                },
                ("sans-serif", 17),
            )
            .margin(12)
            .x_label_area_size(44)
            .y_label_area_size(56);
        // Speedups up to the ideal at the largest chain; efficiencies up to 1.
        let top = match panel {
            Panel::Speedup => max_n * 1.3,
            Panel::Efficiency => 1.1,
        };
        match panel {
            Panel::Speedup => {
                let y = (0.4..top).log_scale().with_key_points(ticks);
                let mut chart = builder.build_cartesian_2d(n_axis, y).map_err(drawing)?;
                let y_label = |v: &f64| format!("{v:.0}");
                self.panel(&mut chart, panel, top, &y_label, "speedup over one board (log scale)")
            }
            Panel::Efficiency => {
                let mut chart = builder.build_cartesian_2d(n_axis, 0.0..top).map_err(drawing)?;
                let y_label = |v: &f64| format!("{:.0}%", v * 100.0);
                self.panel(&mut chart, panel, top, &y_label, "efficiency: speedup over boards")
            }
        }
    }

    /// Axes (N in powers of two) and [`Self::lines`].
    fn panel<DB: DrawingBackend, X, Y>(
        &self,
        chart: &mut ChartContext<'_, DB, Cartesian2d<X, Y>>,
        panel: Panel,
        top: f64,
        y_label: &dyn Fn(&f64) -> String,
        y_desc: &str,
    ) -> Result<()>
    where
        DB::ErrorType: 'static,
        X: Ranged<ValueType = f64> + ValueFormatter<f64>,
        Y: Ranged<ValueType = f64> + ValueFormatter<f64>,
    {
        chart
            .configure_mesh()
            .disable_mesh()
            .label_style(("sans-serif", 13))
            .x_label_formatter(&|v| format!("{v:.0}"))
            .y_label_formatter(y_label)
            .x_desc("boards in the chain (log scale)")
            .y_desc(y_desc)
            .draw()
            .map_err(drawing)?;
        self.lines(chart, panel, top)
    }

    /// The reference lines and every series, in `panel`'s terms, drawn no
    /// higher than `top`.
    fn lines<DB: DrawingBackend, X, Y>(
        &self,
        chart: &mut ChartContext<'_, DB, Cartesian2d<X, Y>>,
        panel: Panel,
        top: f64,
    ) -> Result<()>
    where
        DB::ErrorType: 'static,
        X: Ranged<ValueType = f64>,
        Y: Ranged<ValueType = f64>,
    {
        let ns = self.sizes();
        let curve =
            |f: &dyn Fn(f64) -> f64| -> Vec<(f64, f64)> { ns.iter().map(|&n| (n, panel.of(f(n), n))).collect() };
        chart
            .draw_series(LineSeries::new(curve(&|n| n), IDEAL.stroke_width(1)))
            .map_err(drawing)?;
        chart
            .draw_series(LineSeries::new(curve(&|n| (n + 1.0) / 2.0), PAPER.stroke_width(1)))
            .map_err(drawing)?;
        for (i, series) in self.series().iter().enumerate() {
            let color = PALETTE[i % PALETTE.len()];
            let runs = self.runs_of(series);
            let at = |p: &&ScalingPoint| (p.nodes as f64, panel.of(p.speedup, p.nodes as f64));
            chart
                .draw_series(LineSeries::new(runs.iter().map(at), color.stroke_width(2)))
                .map_err(drawing)?;
            chart
                .draw_series(runs.iter().map(|p| Circle::new(at(p), 4, color.filled())))
                .map_err(drawing)?;
            // The return link's bound for this series' bytes per pixel.
            let bound = runs.iter().map(|p| {
                let n = p.nodes as f64;
                (n, panel.of(p.link_bound, n).min(top))
            });
            chart
                .draw_series(DashedLineSeries::new(bound, 6, 4, color.mix(0.6).stroke_width(1)))
                .map_err(drawing)?;
        }
        Ok(())
    }
}

impl Figure for Scaling<'_> {
    fn size(&self) -> (u32, u32) {
        (1200, 560 + legend_height(self.legend().len(), LEGEND_COLUMNS))
    }

    fn draw_on<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let title = format!("raychain scaling: {}", self.title);
        let (left, right) = two_panels(root, &title, 520, &self.legend(), LEGEND_COLUMNS)?;
        self.plot(&left, Panel::Speedup)?;
        self.plot(&right, Panel::Efficiency)
    }
}

fn series_name(p: &ScalingPoint) -> String {
    if p.buffered {
        match p.slot_policy.as_str() {
            "2" => "buffered, 2 slots (the paper's)".into(),
            "round-trip" => "buffered, credits per node sized to its round trip".into(),
            k => format!("buffered, {k} slots"),
        }
    } else {
        "unbuffered, 1 slot".into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tools::chart::load_font;

    #[test]
    fn both_panels_tick_every_power_of_two_boards() {
        if let Err(e) = load_font() {
            assert!(std::env::var_os("RAYCHAIN_REQUIRE_QEMU").is_none(), "{e}");
            eprintln!("skipping the chart test: {e}");
            return;
        }
        let points: Vec<ScalingPoint> = [1, 2, 4, 8, 16, 32, 64, 128]
            .into_iter()
            .map(|nodes| {
                let speedup = (nodes as f64).powf(0.9);
                ScalingPoint {
                    nodes,
                    virtual_s: 1.0 / speedup,
                    speedup,
                    efficiency: speedup / nodes as f64,
                    buffered: true,
                    slots: 2,
                    slot_policy: "2".into(),
                    patch: 8,
                    encoding: "Rgb888".into(),
                    bytes_per_pixel: 3.3,
                    overhead: 0.1,
                    link_bound: 16.0,
                    of_bound: 0.9,
                    faults: Default::default(),
                    fault_free: None,
                    least_busy: 0.9,
                }
            })
            .collect();
        let dir = tempfile::tempdir().unwrap();
        let svg = dir.path().join("s.svg");
        draw_scaling(&points, "test", &svg).unwrap();
        let text = std::fs::read_to_string(&svg).unwrap();
        for label in ["speedup", "efficiency", "buffered, 2 slots", "100%"] {
            assert!(text.contains(label), "no {label:?} in the chart");
        }
        for n in [1, 2, 4, 8, 16, 32, 64, 128] {
            // Once on each panel's N axis (the speedup axis has them too, up to 128).
            assert!(text.matches(&format!(">\n{n}\n</text>")).count() >= 2, "no tick at {n}");
        }
    }
}
