//! PNG plots in the style of the dissertation's figures: a metric against time, the mean over
//! runs per filter (solid) with the filters' own σ (dashed). Text is drawn with the DejaVu
//! font compiled into the binary, so no system font is needed.

use super::montecarlo::MonteCarlo;
use super::METRICS;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// What drawing or writing a plot fails with; plotters' error is the source.
type DrawError = Box<dyn std::error::Error + Send + Sync>;

/// A plot that could not be drawn or written.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("plot {}", path.display())]
    Draw {
        path: PathBuf,
        #[source]
        source: DrawError,
    },
}

fn failed(path: &Path) -> impl FnOnce(DrawError) -> PlotError + '_ {
    move |source| PlotError::Draw {
        path: path.to_path_buf(),
        source,
    }
}

const COLOURS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];

fn register_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // The embedded font is valid; if registration failed anyway, plots would lack text.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular());
    });
}

/// One figure: (file stem, title, y label, metric, σ metric).
const FIGURES: &[(&str, &str, &str, &str, Option<&str>)] = &[
    (
        "position_error",
        "Spherical position error (cf. Fig. 5.5)",
        "|dp| [m]",
        "pos_err_m",
        Some("sigma_pos_m"),
    ),
    (
        "velocity_error",
        "Spherical velocity error (cf. Fig. 5.8)",
        "|dv| [m/s]",
        "vel_err_mps",
        Some("sigma_vel_mps"),
    ),
    (
        "quaternion_error",
        "Quaternion error (cf. Fig. 5.11)",
        "|dq|",
        "quat_err",
        None,
    ),
    (
        "attitude_error",
        "Attitude error angle (cf. Fig. 5.14)",
        "angle [deg]",
        "att_err_deg",
        Some("sigma_att_deg"),
    ),
    (
        "accel_bias_error",
        "Accelerometer bias error (cf. Fig. 5.18)",
        "|dba| [m/s^2]",
        "ba_err_mps2",
        Some("sigma_ba_mps2"),
    ),
    (
        "gyro_bias_error",
        "Gyroscope bias error",
        "|dbw| [rad/s]",
        "bw_err_radps",
        Some("sigma_bw_radps"),
    ),
    (
        "nees_position",
        "Position NEES, mean over runs (3 ideal)",
        "NEES",
        "nees_pos",
        None,
    ),
    (
        "nees_velocity",
        "Velocity NEES, mean over runs (3 ideal)",
        "NEES",
        "nees_vel",
        None,
    ),
    (
        "nees_attitude",
        "Attitude NEES, mean over runs (3 ideal)",
        "NEES",
        "nees_att",
        None,
    ),
];

/// Figures drawn on a log₁₀ axis: the estimated parameters' errors fall by three decades.
const LOG_FIGURES: &[(&str, &str, &str, &str, Option<&str>)] = &[
    (
        "ct0_error",
        "Thrust coefficient C_T0 error (cf. Fig. 5.33)",
        "log10 of |dC_T0| / C_T0 [%]",
        "ct0_err_pct",
        Some("sigma_ct0_pct"),
    ),
    (
        "kt_error",
        "Torque coefficient k_T error (cf. Fig. 5.33)",
        "log10 of |dk_T| / k_T [%]",
        "kt_err_pct",
        Some("sigma_kt_pct"),
    ),
    (
        "mass_error",
        "Mass error",
        "log10 of |dm| / m [%]",
        "mass_err_pct",
        Some("sigma_mass_pct"),
    ),
];

/// Writes every figure as `<dir>/<stem>.png`; returns the files written.
pub fn write_plots(mc: &MonteCarlo, dir: &Path, subtitle: &str) -> Result<Vec<PathBuf>, PlotError> {
    register_font();
    let metric = |name: &str| METRICS.iter().position(|(n, _)| *n == name);
    let mut files = Vec::new();
    let linear = FIGURES.iter().map(|f| (f, false));
    let logarithmic = LOG_FIGURES.iter().map(|f| (f, true));
    for ((stem, title, ylabel, name, sigma), log) in linear.chain(logarithmic) {
        let Some(m) = metric(name) else { continue };
        let scale = |curve: Vec<f64>| {
            if log {
                curve.into_iter().map(f64::log10).collect()
            } else {
                curve
            }
        };
        let path = dir.join(format!("{stem}.png"));
        // A filter without the metric at all (the parameter errors of a filter that does not
        // estimate them) is left out, and a figure no filter has is not drawn.
        let curves: Vec<(String, Vec<f64>, Option<Vec<f64>>)> = mc
            .filters
            .iter()
            .map(|f| {
                (
                    f.name.clone(),
                    scale(f.mean_curve(m)),
                    sigma.and_then(metric).map(|s| scale(f.mean_curve(s))),
                )
            })
            .filter(|(_, curve, _)| curve.iter().any(|v| v.is_finite()))
            .collect();
        if curves.is_empty() {
            continue;
        }
        let nees_band = name
            .starts_with("nees")
            .then(|| super::stats::nees_band(3.0, mc.runs.max(1)));
        draw(
            &path,
            &format!("{title} — {subtitle}"),
            ylabel,
            &mc.t_s,
            &curves,
            nees_band,
            mc.window_s,
        )
        .map_err(failed(&path))?;
        files.push(path);
    }
    Ok(files)
}

type Curve = (String, Vec<f64>, Option<Vec<f64>>);

fn draw(
    path: &Path,
    title: &str,
    ylabel: &str,
    t: &[f64],
    curves: &[Curve],
    band: Option<(f64, f64)>,
    window: [f64; 2],
) -> Result<(), DrawError> {
    let root = BitMapBackend::new(path, (1000, 560)).into_drawing_area();
    root.fill(&WHITE)?;
    // Scale to what the window shows, so the take-off transient does not flatten the curves.
    let in_window = |k: usize| t[k] >= window[0];
    // From zero, or from below the lowest value where there are negative ones (a log axis).
    let (mut y_min, mut y_max): (f64, f64) = (0.0, 0.0);
    for (_, mean, sigma) in curves {
        for curve in std::iter::once(mean).chain(sigma) {
            for (k, v) in curve.iter().enumerate() {
                if in_window(k) && v.is_finite() {
                    y_max = y_max.max(*v);
                    y_min = y_min.min(*v);
                }
            }
        }
    }
    if let Some((_, hi)) = band {
        y_max = y_max.max(hi);
    }
    let y_max = if y_max > 0.0 {
        y_max * 1.15
    } else if y_min < 0.0 {
        0.0
    } else {
        1.0
    };
    let y_min = if y_min < 0.0 { y_min.floor() } else { 0.0 };
    let t_end = t.last().copied().unwrap_or(1.0);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..t_end, y_min..y_max)?;
    chart
        .configure_mesh()
        .x_desc("time [s]")
        .y_desc(ylabel)
        .label_style(("sans-serif", 14))
        .draw()?;
    if let Some((lo, hi)) = band {
        for level in [lo, hi] {
            chart.draw_series(LineSeries::new([(0.0, level), (t_end, level)], BLACK.mix(0.4)))?;
        }
    }
    for (i, (name, mean, sigma)) in curves.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        let points = t
            .iter()
            .zip(mean)
            .filter(|(_, v)| v.is_finite())
            .map(|(t, v)| (*t, v.clamp(y_min, y_max)));
        chart
            .draw_series(LineSeries::new(points, colour.stroke_width(2)))?
            .label(name.clone())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], colour.stroke_width(2)));
        if let Some(s) = sigma {
            let points: Vec<(f64, f64)> = t
                .iter()
                .zip(s)
                .filter(|(_, v)| v.is_finite())
                .map(|(t, v)| (*t, v.clamp(y_min, y_max)))
                .collect();
            // Dashed: every other 0.5 s segment.
            for seg in points.chunks(50).step_by(2) {
                chart.draw_series(LineSeries::new(seg.iter().copied(), colour.mix(0.7)))?;
            }
            chart
                .draw_series(std::iter::once(PathElement::new(Vec::<(f64, f64)>::new(), colour)))?
                .label(format!("{name} own σ (dashed)"))
                .legend(move |(x, y)| {
                    PathElement::new([(x, y), (x + 8, y), (x + 12, y), (x + 20, y)], colour.mix(0.7))
                });
        }
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()?;
    root.present()?;
    Ok(())
}

/// A named series of (x, y) points.
pub type Series = (String, Vec<(f64, f64)>);

/// The horizontal track: east on x, north on y, one line per series (truth or reference
/// first, drawn black).
pub fn write_track(path: &Path, title: &str, tracks: &[Series]) -> Result<(), PlotError> {
    register_font();
    draw_xy(path, title, "east [m]", "north [m]", tracks, Style::Track).map_err(failed(path))
}

/// Values against time, as points (`scatter`) or lines, with an optional horizontal limit.
pub fn write_series(
    path: &Path,
    title: &str,
    ylabel: &str,
    series: &[Series],
    scatter: bool,
    limit: Option<f64>,
) -> Result<(), PlotError> {
    register_font();
    let style = if scatter {
        Style::Points(limit)
    } else {
        Style::Lines(limit)
    };
    draw_xy(path, title, "time [s]", ylabel, series, style).map_err(failed(path))
}

/// How `draw_xy` draws: a track in metres (lines, one scale on both axes, so that a turn looks
/// like one), or values against time as points or lines with an optional horizontal limit.
#[derive(Clone, Copy)]
enum Style {
    Track,
    Points(Option<f64>),
    Lines(Option<f64>),
}

/// Plot area of the 1000 × 560 bitmap, width over height (labels and caption taken off).
const PLOT_ASPECT: f64 = 906.0 / 466.0;

fn draw_xy(
    path: &Path,
    title: &str,
    xlabel: &str,
    ylabel: &str,
    series: &[Series],
    style: Style,
) -> Result<(), DrawError> {
    let (scatter, limit) = match style {
        Style::Track => (false, None),
        Style::Points(limit) => (true, limit),
        Style::Lines(limit) => (false, limit),
    };
    let root = BitMapBackend::new(path, (1000, 560)).into_drawing_area();
    root.fill(&WHITE)?;
    let finite = series
        .iter()
        .flat_map(|(_, p)| p.iter())
        .filter(|(x, y)| x.is_finite() && y.is_finite());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    for &(x, y) in finite {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if let Some(l) = limit {
        y0 = y0.min(0.0);
        y1 = y1.max(l);
    }
    // No finite point, or all at one x: a unit range keeps the axes drawable.
    if x0.partial_cmp(&x1) != Some(std::cmp::Ordering::Less) {
        (x0, x1) = (x0.min(0.0), x0.max(0.0) + 1.0);
    }
    if y0.partial_cmp(&y1) != Some(std::cmp::Ordering::Less) {
        (y0, y1) = (y0.min(0.0), y0.max(0.0) + 1.0);
    }
    if matches!(style, Style::Track) {
        // Widen the narrower span about its centre until a metre is as long on both axes.
        let (w, h) = (x1 - x0, y1 - y0);
        if w < h * PLOT_ASPECT {
            let c = 0.5 * (x0 + x1);
            (x0, x1) = (c - 0.5 * h * PLOT_ASPECT, c + 0.5 * h * PLOT_ASPECT);
        } else {
            let c = 0.5 * (y0 + y1);
            (y0, y1) = (c - 0.5 * w / PLOT_ASPECT, c + 0.5 * w / PLOT_ASPECT);
        }
    }
    let pad = 0.05 * (y1 - y0);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, (y0 - pad)..(y1 + pad))?;
    chart
        .configure_mesh()
        .x_desc(xlabel)
        .y_desc(ylabel)
        .label_style(("sans-serif", 14))
        .draw()?;
    if let Some(l) = limit {
        chart.draw_series(LineSeries::new([(x0, l), (x1, l)], BLACK.mix(0.5)))?;
    }
    for (i, (name, points)) in series.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        let pts = points.iter().copied().filter(|(x, y)| x.is_finite() && y.is_finite());
        if scatter {
            chart
                .draw_series(pts.map(|p| Circle::new(p, 1, colour.filled())))?
                .label(name.clone())
                .legend(move |(x, y)| Circle::new((x + 10, y), 3, colour.filled()));
        } else {
            chart
                .draw_series(LineSeries::new(pts, colour.stroke_width(2)))?
                .label(name.clone())
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], colour.stroke_width(2)));
        }
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()?;
    root.present()?;
    Ok(())
}
