//! PNG plots of an evaluation (plotters): the position-error CDF the paper plots, the
//! precision-recall curve, recovered against true reference distances, and a tracked trajectory.
//!
//! Text needs a TrueType font; plotters' ab_glyph backend has none built in, so one is read from
//! `$BEVPLACE_FONT` or the usual Debian paths (package fonts-dejavu-core).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::prelude::*;
use plotters::style::{register_font, FontStyle};

use super::localization::{PrPoint, QueryOutcome};

const FONT_CANDIDATES: [&str; 3] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
];
const SIZE: (u32, u32) = (800, 600);

/// Why the plots could not be drawn.
#[derive(Debug, thiserror::Error)]
pub(crate) enum PlotError {
    /// No usable font file.
    #[error("no TrueType font for plot text: set BEVPLACE_FONT or install fonts-dejavu-core")]
    NoFont,
    /// Drawing or writing a PNG failed.
    #[error("{path}: {reason}")]
    Draw {
        /// The PNG.
        path: PathBuf,
        /// What failed.
        reason: String,
    },
}

fn ensure_font() -> Result<(), PlotError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        let candidates =
            std::env::var("BEVPLACE_FONT").into_iter().chain(FONT_CANDIDATES.iter().map(|s| s.to_string()));
        for path in candidates {
            if let Ok(bytes) = std::fs::read(&path) {
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if register_font("sans-serif", FontStyle::Normal, bytes).is_ok() {
                    return true;
                }
            }
        }
        false
    });
    ok.then_some(()).ok_or(PlotError::NoFont)
}

/// A named line of (x, y) points.
struct Series<'a> {
    name: &'a str,
    points: Vec<(f64, f64)>,
    color: RGBColor,
}

fn line_chart(
    path: &Path,
    title: &str,
    axes: (&str, &str),
    range: (f64, f64, f64, f64),
    series: &[Series],
) -> Result<(), PlotError> {
    let fail = |e: &dyn std::fmt::Display| PlotError::Draw { path: path.to_path_buf(), reason: e.to_string() };
    let root = BitMapBackend::new(path, SIZE).into_drawing_area();
    root.fill(&WHITE).map_err(|e| fail(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 24))
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(64)
        .build_cartesian_2d(range.0..range.1, range.2..range.3)
        .map_err(|e| fail(&e))?;
    chart.configure_mesh().x_desc(axes.0).y_desc(axes.1).draw().map_err(|e| fail(&e))?;
    for s in series {
        let color = s.color;
        chart
            .draw_series(LineSeries::new(s.points.iter().copied(), color.stroke_width(2)))
            .map_err(|e| fail(&e))?
            .label(s.name)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color.stroke_width(2)));
    }
    chart.configure_series_labels().background_style(WHITE).border_style(BLACK).draw().map_err(|e| fail(&e))?;
    root.present().map_err(|e| fail(&e))
}

/// Share of `values` at or below each x of `xs`.
fn cdf(values: &[f64], xs: &[f64]) -> Vec<(f64, f64)> {
    xs.iter().map(|&x| (x, values.iter().filter(|&&v| v <= x).count() as f64 / values.len().max(1) as f64)).collect()
}

/// Write cdf.png, pr.png and distances.png into `dir`; returns the files written.
pub(crate) fn write_plots(dir: &Path, outcomes: &[QueryOutcome], curve: &[PrPoint]) -> Result<Vec<PathBuf>, PlotError> {
    ensure_font()?;
    let answerable: Vec<&QueryOutcome> = outcomes.iter().filter(|o| o.has_positive).collect();
    let top1: Vec<f64> = answerable.iter().map(|o| o.top1_error_m).collect();
    // A query without a fix counts as an infinite error: every curve is a share of all answerable queries.
    let estimate: Vec<f64> = answerable.iter().map(|o| o.estimate_error_m.unwrap_or(f64::INFINITY)).collect();
    let registered: Vec<f64> = answerable.iter().map(|o| o.pose_error.map_or(f64::INFINITY, |p| p.0)).collect();
    let xs: Vec<f64> = (0..=200).map(|i| i as f64 * 0.05).collect();
    let cdf_path = dir.join("cdf.png");
    line_chart(
        &cdf_path,
        "Position error, cumulative distribution",
        ("error (m)", "share of queries"),
        (0.0, 10.0, 0.0, 1.0),
        &[
            Series { name: "top-1 map entry", points: cdf(&top1, &xs), color: BLUE },
            Series { name: "paper estimator", points: cdf(&estimate, &xs), color: RED },
            Series { name: "registered pose", points: cdf(&registered, &xs), color: GREEN },
        ],
    )?;
    let pr_path = dir.join("pr.png");
    line_chart(
        &pr_path,
        "Precision-recall over the acceptance threshold",
        ("recall", "precision"),
        (0.0, 1.0, 0.0, 1.05),
        &[Series { name: "top-1", points: curve.iter().map(|p| (p.recall, p.precision)).collect(), color: BLUE }],
    )?;
    let distances_path = dir.join("distances.png");
    distance_scatter(&distances_path, &answerable)?;
    Ok(vec![cdf_path, pr_path, distances_path])
}

fn distance_scatter(path: &Path, answerable: &[&QueryOutcome]) -> Result<(), PlotError> {
    let fail = |e: &dyn std::fmt::Display| PlotError::Draw { path: path.to_path_buf(), reason: e.to_string() };
    let pairs: Vec<(f64, f64)> = answerable.iter().flat_map(|o| o.reference_distances.iter().copied()).collect();
    let top = pairs.iter().map(|p| p.0.max(p.1)).fold(1.0, f64::max).min(20.0);
    let root = BitMapBackend::new(path, SIZE).into_drawing_area();
    root.fill(&WHITE).map_err(|e| fail(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption("Recovered vs true distance of each reference", ("sans-serif", 24))
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..top, 0.0..top)
        .map_err(|e| fail(&e))?;
    chart.configure_mesh().x_desc("true distance (m)").y_desc("recovered distance (m)").draw().map_err(|e| fail(&e))?;
    chart
        .draw_series(pairs.iter().map(|&(x, y)| Circle::new((x, y.min(top)), 2, BLUE.mix(0.3).filled())))
        .map_err(|e| fail(&e))?;
    chart.draw_series(LineSeries::new([(0.0, 0.0), (top, top)], BLACK.stroke_width(1))).map_err(|e| fail(&e))?;
    root.present().map_err(|e| fail(&e))
}

/// A drive seen from above: the true trajectory in grey, ours as dots coloured by position error
/// (green 0 m, through yellow, to red at `red_at_m` and beyond). `ours`: (x, y, error m).
pub(crate) fn write_trajectory(
    path: &Path,
    truth: &[(f64, f64)],
    ours: &[(f64, f64, f64)],
    red_at_m: f64,
) -> Result<(), PlotError> {
    ensure_font()?;
    let fail = |e: &dyn std::fmt::Display| PlotError::Draw { path: path.to_path_buf(), reason: e.to_string() };
    let all = truth.iter().copied().chain(ours.iter().map(|p| (p.0, p.1)));
    let (mut lo, mut hi) = ((f64::INFINITY, f64::INFINITY), (f64::NEG_INFINITY, f64::NEG_INFINITY));
    for (x, y) in all {
        lo = (lo.0.min(x), lo.1.min(y));
        hi = (hi.0.max(x), hi.1.max(y));
    }
    if !(lo.0.is_finite() && hi.0.is_finite()) {
        lo = (0.0, 0.0);
        hi = (1.0, 1.0);
    }
    // Equal scales on both axes, with a margin.
    let side = (hi.0 - lo.0).max(hi.1 - lo.1).max(1.0) * 1.05;
    let centre = ((lo.0 + hi.0) / 2.0, (lo.1 + hi.1) / 2.0);
    let root = BitMapBackend::new(path, (800, 800)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| fail(&e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("Trajectory: truth (grey), ours by error (green 0 m .. red {red_at_m} m)"), ("sans-serif", 20))
        .margin(16)
        .x_label_area_size(40)
        .y_label_area_size(56)
        .build_cartesian_2d(centre.0 - side / 2.0..centre.0 + side / 2.0, centre.1 - side / 2.0..centre.1 + side / 2.0)
        .map_err(|e| fail(&e))?;
    chart.configure_mesh().x_desc("x (m)").y_desc("y (m)").draw().map_err(|e| fail(&e))?;
    chart
        .draw_series(LineSeries::new(truth.iter().copied(), RGBColor(150, 150, 150).stroke_width(3)))
        .map_err(|e| fail(&e))?;
    let colour = |e: f64| {
        let t = (e / red_at_m).clamp(0.0, 1.0);
        if t < 0.5 {
            RGBColor((510.0 * t) as u8, 180, 0)
        } else {
            RGBColor(255, (180.0 * (2.0 - 2.0 * t)) as u8, 0)
        }
    };
    chart
        .draw_series(ours.iter().map(|&(x, y, e)| Circle::new((x, y), 2, colour(e).filled())))
        .map_err(|e| fail(&e))?;
    root.present().map_err(|e| fail(&e))
}
