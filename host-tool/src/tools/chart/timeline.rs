//! One render's timeline drawn: the host link's use over the span, and
//! beside it where each stretch of the chain spent the span.

use super::{drawing, legend_height, svg_and_png, two_panels, Figure, Mark};
use crate::tools::timeline::Timeline;
use anyhow::Result;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// Draws `t`: the host link's use, bucket by bucket, against the line rate
/// and the span's floors; and each stretch's busy, held and idle shares.
pub fn draw_timeline(t: &Timeline, title: &str, svg: &Path) -> Result<PathBuf> {
    svg_and_png(&Chart { t, title }, svg)
}

struct Chart<'a> {
    t: &'a Timeline,
    title: &'a str,
}

const LINK: RGBColor = RGBColor(40, 90, 200);
const BUSY: RGBColor = RGBColor(20, 150, 90);
const HELD: RGBColor = RGBColor(230, 140, 20);
const IDLE: RGBColor = RGBColor(200, 40, 40);
const REST: RGBColor = RGBColor(200, 200, 200);
const FLOOR: RGBAColor = RGBAColor(0, 0, 0, 0.55);
const LEGEND_COLUMNS: usize = 3;

impl Chart<'_> {
    fn legend(&self) -> Vec<(String, Mark)> {
        vec![
            ("host link carrying results".into(), Mark::Dot(LINK)),
            (
                "the compute spread evenly (no schedule is faster)".into(),
                Mark::Dashed(FLOOR),
            ),
            ("computing".into(), Mark::Dot(BUSY)),
            ("held: routing, or waiting for room".into(), Mark::Dot(HELD)),
            ("waiting for a patch".into(), Mark::Dot(IDLE)),
            (
                "none of these: before the first patch, after the last".into(),
                Mark::Dot(REST),
            ),
        ]
    }

    fn link<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let t = self.t;
        let top = t.link_use.iter().copied().fold(1.0, f64::max) * 1.1;
        let end = t.span_s.max(t.compute_s) * 1.02;
        let mut chart = ChartBuilder::on(area)
            .caption("the host link", ("sans-serif", 17))
            .margin(12)
            .x_label_area_size(44)
            .y_label_area_size(56)
            .build_cartesian_2d(0.0..end, 0.0..top)
            .map_err(drawing)?;
        chart
            .configure_mesh()
            .disable_mesh()
            .label_style(("sans-serif", 13))
            .x_desc("virtual seconds since the first request")
            .y_desc("share of the line rate")
            .y_label_formatter(&|v| format!("{:.0}%", v * 100.0))
            .draw()
            .map_err(drawing)?;
        let bars = t.link_use.iter().enumerate().map(|(i, &u)| {
            let x = i as f64 * t.bucket_s;
            Rectangle::new([(x, 0.0), ((x + t.bucket_s).min(t.span_s), u)], LINK.mix(0.7).filled())
        });
        chart.draw_series(bars).map_err(drawing)?;
        chart
            .draw_series(DashedLineSeries::new(
                [(0.0, 1.0), (end, 1.0)],
                6,
                4,
                FLOOR.stroke_width(1),
            ))
            .map_err(drawing)?;
        chart
            .draw_series(DashedLineSeries::new(
                [(t.compute_s, 0.0), (t.compute_s, top)],
                6,
                4,
                FLOOR.stroke_width(2),
            ))
            .map_err(drawing)?;
        Ok(())
    }

    fn nodes<DB: DrawingBackend>(&self, area: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let groups = &self.t.groups;
        let n = groups.len().max(1) as f64;
        let mut chart = ChartBuilder::on(area)
            .caption("the boards", ("sans-serif", 17))
            .margin(12)
            .x_label_area_size(44)
            .y_label_area_size(56)
            .build_cartesian_2d(0.0..n, 0.0..1.0)
            .map_err(drawing)?;
        let names: Vec<String> = groups.iter().map(|g| format!("{}-{}", g.from, g.to)).collect();
        chart
            .configure_mesh()
            .disable_mesh()
            .label_style(("sans-serif", 13))
            .x_labels(0)
            .x_desc("boards, nearest the host first")
            .y_desc("share of the span")
            .y_label_formatter(&|v| format!("{:.0}%", v * 100.0))
            .draw()
            .map_err(drawing)?;
        for (i, g) in groups.iter().enumerate() {
            let x = i as f64;
            let mut y = 0.0;
            let rest = 1.0 - g.busy - g.held - g.idle;
            for (share, color) in [(g.busy, BUSY), (g.held, HELD), (g.idle, IDLE), (rest, REST)] {
                let share = share.clamp(0.0, 1.0 - y);
                chart
                    .draw_series([Rectangle::new([(x + 0.1, y), (x + 0.9, y + share)], color.filled())])
                    .map_err(drawing)?;
                y += share;
            }
        }
        let font = ("sans-serif", 12).into_font();
        chart
            .draw_series(
                names
                    .iter()
                    .enumerate()
                    .map(|(i, name)| Text::new(name.clone(), (i as f64 + 0.15, 0.02), font.clone().color(&WHITE))),
            )
            .map_err(drawing)?;
        Ok(())
    }
}

impl Figure for Chart<'_> {
    fn size(&self) -> (u32, u32) {
        (1200, 520 + legend_height(self.legend().len(), LEGEND_COLUMNS))
    }

    fn draw_on<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        let title = format!("raychain timeline: {}", self.title);
        let (left, right) = two_panels(root, &title, 480, &self.legend(), LEGEND_COLUMNS)?;
        self.link(&left)?;
        self.nodes(&right)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tools::chart::load_font;
    use crate::tools::timeline::NodeGroup;

    #[test]
    fn both_panels_name_what_they_show() {
        if let Err(e) = load_font() {
            assert!(std::env::var_os("RAYCHAIN_REQUIRE_QEMU").is_none(), "{e}");
            eprintln!("skipping the chart test: {e}");
            return;
        }
        let group = |from, to, busy| NodeGroup {
            from,
            to,
            patches: 3,
            busy,
            idle: 0.1,
            held: 0.05,
            first_s: Some(0.1),
            last_s: Some(0.9),
        };
        let t = Timeline {
            nodes: 8,
            span_s: 1.0,
            compute_s: 0.7,
            link_s: 0.5,
            free_links_s: 0.75,
            bucket_s: 0.1,
            link_use: vec![0.0, 0.3, 1.0, 0.6, 0.2, 0.9, 1.0, 1.0, 0.4, 0.1],
            groups: vec![group(0, 3, 0.8), group(4, 7, 0.6)],
        };
        let dir = tempfile::tempdir().unwrap();
        let svg = dir.path().join("t.svg");
        let png = draw_timeline(&t, "test", &svg).unwrap();
        let text = std::fs::read_to_string(&svg).unwrap();
        for label in [
            "the host link",
            "the boards",
            "0-3",
            "4-7",
            "waiting for a patch",
            "100%",
        ] {
            assert!(text.contains(label), "no {label:?} in the chart");
        }
        assert!(std::fs::metadata(png).unwrap().len() > 1000);
    }
}
