//! Speed against accuracy: one point per method, scene and target, with
//! cost measured as instructions per pixel under QEMU `-icount` and
//! accuracy as PSNR against the f64 reference.

use super::bench::ScalingPoint;
use anyhow::{Context, Result};
use plotters::prelude::*;
use serde::Serialize;
use std::path::Path;

#[derive(Debug, Clone, Serialize)]
pub struct Point {
    pub scene: String,
    pub method: String,
    pub target: String,
    pub instructions_per_pixel: f64,
    /// `None` when the picture equals the reference.
    pub psnr_db: Option<f64>,
}

/// Where an identical picture is drawn: above every finite PSNR.
const IDENTICAL_DB: f64 = 90.0;

fn series(p: &Point) -> String {
    format!("{} on {}", p.method, p.target)
}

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

/// Runs a plotting function on an SVG at `$svg` and a PNG beside it;
/// evaluates to the PNG's path.
macro_rules! svg_and_png {
    ($svg:expr, $plot:ident ( $($arg:expr),* )) => {{
        load_font()?;
        let svg: &Path = $svg;
        {
            let root = SVGBackend::new(svg, (900, 560)).into_drawing_area();
            $plot(&root, $($arg),*)?;
            root.present().with_context(|| format!("writing {}", svg.display()))?;
        }
        let png = svg.with_extension("png");
        {
            let root = BitMapBackend::new(&png, (900, 560)).into_drawing_area();
            $plot(&root, $($arg),*)?;
            root.present().with_context(|| format!("writing {}", png.display()))?;
        }
        Ok(png)
    }};
}

/// Draws `points` as SVG at `svg` and as PNG beside it; returns the PNG's path.
pub fn draw(points: &[Point], svg: &Path) -> Result<std::path::PathBuf> {
    svg_and_png!(svg, plot(points))
}

/// Draws a scaling sweep: measured speedups against the ideal N·K, the
/// paper's unbuffered (N+1)·K/2 and the return link's bound.
pub fn draw_scaling(points: &[ScalingPoint], title: &str, svg: &Path) -> Result<std::path::PathBuf> {
    svg_and_png!(svg, plot_scaling(points, title))
}

fn plot_scaling<DB: DrawingBackend>(
    root: &DrawingArea<DB, plotters::coord::Shift>,
    points: &[ScalingPoint],
    title: &str,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("{e:?}");
    root.fill(&WHITE).map_err(e)?;
    let max_n = points.iter().map(|p| p.nodes).max().unwrap_or(1) as f64;
    let mut chart = ChartBuilder::on(root)
        .caption(format!("raychain scaling: {title}"), ("sans-serif", 20))
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(60)
        .build_cartesian_2d((0.9..max_n * 1.15).log_scale(), (0.4..max_n * 1.3).log_scale())
        .map_err(e)?;
    let ticks: Vec<f64> = (0..).map(|k| 2f64.powi(k)).take_while(|&v| v <= max_n * 1.3).collect();
    chart
        .configure_mesh()
        .disable_mesh()
        .x_labels(ticks.len())
        .y_labels(ticks.len())
        .x_label_formatter(&|v| format!("{v:.0}"))
        .y_label_formatter(&|v| format!("{v:.0}"))
        .x_desc("boards in the chain (log scale)")
        .y_desc("speedup over one board (log scale)")
        .draw()
        .map_err(e)?;
    let ns: Vec<f64> = {
        let mut v: Vec<usize> = points.iter().map(|p| p.nodes).collect();
        v.sort();
        v.dedup();
        v.into_iter().map(|n| n as f64).collect()
    };
    let grey = BLACK.mix(0.45);
    chart
        .draw_series(LineSeries::new(ns.iter().map(|&n| (n, n)), grey.stroke_width(1)))
        .map_err(e)?
        .label("ideal N·K")
        .legend(move |(x, y)| PathElement::new([(x - 8, y), (x + 8, y)], grey));
    let paper = RGBColor(150, 80, 170);
    chart
        .draw_series(LineSeries::new(
            ns.iter().map(|&n| (n, (n + 1.0) / 2.0)),
            paper.stroke_width(1),
        ))
        .map_err(e)?
        .label("paper, unbuffered: (N+1)·K/2")
        .legend(move |(x, y)| PathElement::new([(x - 8, y), (x + 8, y)], paper));
    let palette = [
        RGBColor(200, 40, 40),
        RGBColor(40, 90, 200),
        RGBColor(20, 150, 90),
        RGBColor(230, 140, 20),
    ];
    let mut series: Vec<(bool, String)> = points.iter().map(|p| (p.buffered, series_name(p))).collect();
    series.dedup();
    for (i, (buffered, name)) in series.iter().enumerate() {
        let color = palette[i % palette.len()];
        let mine: Vec<&ScalingPoint> = points
            .iter()
            .filter(|p| p.buffered == *buffered && &series_name(p) == name)
            .collect();
        chart
            .draw_series(LineSeries::new(
                mine.iter().map(|p| (p.nodes as f64, p.speedup)),
                color.stroke_width(2),
            ))
            .map_err(e)?
            .label(name.as_str())
            .legend(move |(x, y)| Circle::new((x, y), 5, color.filled()));
        chart
            .draw_series(
                mine.iter()
                    .map(|p| Circle::new((p.nodes as f64, p.speedup), 4, color.filled())),
            )
            .map_err(e)?;
        // The return link's bound for this series' bytes per pixel.
        let bound: Vec<(f64, f64)> = mine
            .iter()
            .map(|p| (p.nodes as f64, p.link_bound.min(max_n * 1.3)))
            .collect();
        chart
            .draw_series(DashedLineSeries::new(bound, 6, 4, color.mix(0.6).stroke_width(1)))
            .map_err(e)?
            .label(format!("link bound, {}", name))
            .legend(move |(x, y)| PathElement::new([(x - 8, y), (x + 8, y)], color.mix(0.6)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(e)?;
    Ok(())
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

fn plot<DB: DrawingBackend>(root: &DrawingArea<DB, plotters::coord::Shift>, points: &[Point]) -> Result<()>
where
    DB::ErrorType: 'static,
{
    root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let xs = points.iter().map(|p| p.instructions_per_pixel.max(1.0));
    let (lo, hi) = xs.fold((f64::MAX, 1.0f64), |(lo, hi), x| (lo.min(x), hi.max(x)));
    let mut chart = ChartBuilder::on(root)
        .caption("raychain: accuracy against cost", ("sans-serif", 24))
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(60)
        .build_cartesian_2d((lo / 2.0..hi * 2.0).log_scale(), 20.0..IDENTICAL_DB + 5.0)
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    chart
        .configure_mesh()
        .x_desc("instructions per pixel (QEMU -icount, log scale)")
        .y_desc("PSNR against f64 (dB)")
        .draw()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let mut names: Vec<String> = points.iter().map(series).collect();
    names.sort();
    names.dedup();
    let palette = [
        RGBColor(200, 40, 40),
        RGBColor(40, 90, 200),
        RGBColor(230, 140, 20),
        RGBColor(20, 150, 90),
    ];
    for (i, name) in names.iter().enumerate() {
        let color = palette[i % palette.len()];
        let mine: Vec<&Point> = points.iter().filter(|p| &series(p) == name).collect();
        let at = |p: &Point| {
            (
                p.instructions_per_pixel.max(1.0),
                p.psnr_db.unwrap_or(IDENTICAL_DB).min(IDENTICAL_DB),
            )
        };
        chart
            .draw_series(mine.iter().map(|p| Circle::new(at(p), 6, color.filled())))
            .map_err(|e| anyhow::anyhow!("{e:?}"))?
            .label(name.as_str())
            .legend(move |(x, y)| Circle::new((x, y), 5, color.filled()));
        chart
            .draw_series(mine.iter().map(|p| {
                Text::new(
                    format!(" {}", p.scene),
                    at(p),
                    ("sans-serif", 13).into_font().color(&BLACK),
                )
            }))
            .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    }
    chart
        .draw_series(LineSeries::new(
            [(lo / 2.0, IDENTICAL_DB), (hi * 2.0, IDENTICAL_DB)],
            BLACK.mix(0.3),
        ))
        .map_err(|e| anyhow::anyhow!("{e:?}"))?
        .label(format!("{IDENTICAL_DB} dB line: identical to f64"))
        .legend(|(x, y)| PathElement::new([(x - 8, y), (x + 8, y)], BLACK.mix(0.3)));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .position(SeriesLabelPosition::LowerLeft)
        .draw()
        .map_err(|e| anyhow::anyhow!("{e:?}"))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chart_has_every_point_and_a_legend() {
        let p = |scene: &str, method: &str, target: &str, i: f64, db: Option<f64>| Point {
            scene: scene.into(),
            method: method.into(),
            target: target.into(),
            instructions_per_pixel: i,
            psnr_db: db,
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
        ] {
            assert!(text.contains(label), "no {label:?} in the chart");
        }
        assert_eq!(
            text.matches("<circle").count(),
            3 + 3,
            "three points and three legend marks"
        );
    }
}
