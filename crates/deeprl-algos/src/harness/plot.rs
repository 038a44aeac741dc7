//! Learning-curve plots (PNG, drawn with plotters and the bundled DejaVu Sans font, so no
//! system fonts are needed).
//!
//! - [`plot_learning_curve`]: one run's episode returns, their running mean and the
//!   evaluation returns against environment steps;
//! - [`plot_runs`]: several runs overlaid, grouped by (algorithm, env): the mean over seeds on a
//!   common step grid (linear interpolation), with the min–max range across seeds shaded;
//! - [`plot_visitation`]: a state-visitation heatmap over two observation coordinates.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::prelude::*;

use super::error::{HarnessError, Result};
use super::metrics::{MetricRow, keys, read_metrics, series};
use super::run_dir::RunDir;

/// DejaVu Sans (Bitstream Vera licence, see `assets/DejaVuSans-LICENSE.txt`).
static FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");

/// A series of `(step, value)` points.
type Curve = Vec<(f64, f64)>;

/// Plot size in pixels.
pub const PLOT_SIZE: (u32, u32) = (1024, 640);

/// Matplotlib's "tab10" colours, for telling series apart.
const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// Colour of series number `i`.
pub fn palette(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

fn ensure_font() -> Result<()> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| plotters::style::register_font("sans-serif", FontStyle::Normal, FONT).is_ok());
    if ok { Ok(()) } else { Err(HarnessError::InvalidArgument("the bundled font could not be loaded".into())) }
}

fn plot_err(path: &Path, e: impl std::fmt::Display) -> HarnessError {
    HarnessError::Plot { path: path.to_path_buf(), reason: e.to_string() }
}

/// A step count for an axis label: `950`, `2.5k`, `1M`.
pub fn format_steps(x: f64) -> String {
    let trim = |v: f64, unit: &str| {
        let s = format!("{v:.2}");
        let s = s.trim_end_matches('0').trim_end_matches('.');
        format!("{s}{unit}")
    };
    let a = x.abs();
    if a >= 1e6 {
        trim(x / 1e6, "M")
    } else if a >= 1e3 {
        trim(x / 1e3, "k")
    } else {
        trim(x, "")
    }
}

/// A y range covering `values` with a 5% margin (a unit range around a constant).
fn y_range(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    let (lo, hi) =
        values.filter(|v| v.is_finite()).fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if !lo.is_finite() {
        return None;
    }
    if hi - lo < 1e-12 {
        return Some((lo - 1.0, hi + 1.0));
    }
    let pad = 0.05 * (hi - lo);
    Some((lo - pad, hi + pad))
}

/// Draws to a temporary PNG beside `out` and renames it into place, so readers never see a
/// half-written image.
fn render_png(
    out: &Path,
    draw: impl FnOnce(&DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>) -> Result<()>,
) -> Result<()> {
    render_png_sized(out, PLOT_SIZE, draw)
}

/// [`render_png`] at `size` pixels.
fn render_png_sized(
    out: &Path,
    size: (u32, u32),
    draw: impl FnOnce(&DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>) -> Result<()>,
) -> Result<()> {
    ensure_font()?;
    let stem = out.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "plot".into());
    let tmp: PathBuf = out.with_file_name(format!(".{stem}.tmp{}.png", std::process::id()));
    {
        let root = BitMapBackend::new(&tmp, size).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err(out, e))?;
        draw(&root)?;
        root.present().map_err(|e| plot_err(out, e))?;
    }
    std::fs::rename(&tmp, out).map_err(|e| HarnessError::io(out, e))
}

/// One run's learning curve: each training episode's return (faint), the running mean of
/// recent episodes, and the evaluation mean returns (with markers), against environment steps.
/// Errors if `rows` hold none of these series.
pub fn plot_learning_curve(rows: &[MetricRow], title: &str, out: &Path) -> Result<()> {
    let to_f = |s: Vec<(u64, f64)>| s.into_iter().map(|(x, y)| (x as f64, y)).collect::<Vec<(f64, f64)>>();
    let episodes = to_f(series(rows, keys::EPISODE_RETURN));
    let running = to_f(series(rows, keys::RETURN_MEAN));
    let eval = to_f(series(rows, keys::EVAL_MEAN_RETURN));
    let all = || episodes.iter().chain(&running).chain(&eval);
    let (y_lo, y_hi) = y_range(all().map(|p| p.1)).ok_or_else(|| {
        plot_err(
            out,
            format!(
                "no `{}`, `{}` or `{}` values to plot",
                keys::EPISODE_RETURN,
                keys::RETURN_MEAN,
                keys::EVAL_MEAN_RETURN
            ),
        )
    })?;
    let x_hi = all().map(|p| p.0).fold(1.0, f64::max);
    render_png(out, |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(title, ("sans-serif", 28))
            .margin(16)
            .x_label_area_size(48)
            .y_label_area_size(72)
            .build_cartesian_2d(0.0..x_hi, y_lo..y_hi)
            .map_err(|e| plot_err(out, e))?;
        chart
            .configure_mesh()
            .x_desc("environment steps")
            .x_label_formatter(&|x| format_steps(*x))
            .y_desc("return")
            .label_style(("sans-serif", 15))
            .axis_desc_style(("sans-serif", 18))
            .draw()
            .map_err(|e| plot_err(out, e))?;
        if !episodes.is_empty() {
            let faint = palette(0).mix(0.25);
            chart
                .draw_series(LineSeries::new(episodes.iter().copied(), faint))
                .map_err(|e| plot_err(out, e))?
                .label("episode return")
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], faint));
        }
        if !running.is_empty() {
            let style = palette(0).stroke_width(2);
            chart
                .draw_series(LineSeries::new(running.iter().copied(), style))
                .map_err(|e| plot_err(out, e))?
                .label("mean of recent episodes")
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], style));
        }
        if !eval.is_empty() {
            let color = palette(3);
            chart
                .draw_series(LineSeries::new(eval.iter().copied(), color.stroke_width(2)))
                .map_err(|e| plot_err(out, e))?
                .label("evaluation mean return")
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color.stroke_width(2)));
            chart.draw_series(eval.iter().map(|p| Circle::new(*p, 4, color.filled()))).map_err(|e| plot_err(out, e))?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 15))
            .draw()
            .map_err(|e| plot_err(out, e))?;
        Ok(())
    })
}

/// Writes `learning_curve.png` of a run from its `metrics.csv`; `Ok(false)` (and no file) when
/// there is nothing to plot yet.
pub fn write_learning_curve(run: &RunDir) -> Result<bool> {
    let rows = read_metrics(&run.metrics_path())?;
    let has_data = rows.iter().any(|r| {
        r.value.is_finite()
            && [keys::EPISODE_RETURN, keys::RETURN_MEAN, keys::EVAL_MEAN_RETURN].contains(&r.key.as_str())
    });
    if !has_data {
        return Ok(false);
    }
    let title = match run.info() {
        Ok(info) => format!("{} on {} (seed {})", info.algo, info.env_id, info.seed),
        Err(_) => "learning curve".to_string(),
    };
    plot_learning_curve(&rows, &title, &run.learning_curve_path())?;
    Ok(true)
}

/// Linear interpolation of a curve (points sorted by x) at `x`, held constant beyond its ends;
/// `None` for an empty curve.
pub fn interpolate(points: &[(f64, f64)], x: f64) -> Option<f64> {
    let first = points.first()?;
    let last = points.last()?;
    if x <= first.0 {
        return Some(first.1);
    }
    if x >= last.0 {
        return Some(last.1);
    }
    // First point with abscissa > x; it exists and is not the first, since first.0 < x < last.0.
    let i = points.partition_point(|p| p.0 <= x);
    let (x0, y0) = points[i - 1];
    let (x1, y1) = points[i];
    if x1 <= x0 { Some(y1) } else { Some(y0 + (y1 - y0) * (x - x0) / (x1 - x0)) }
}

/// Several runs' curves on one step grid.
#[derive(Clone, Debug, PartialEq)]
pub struct AggregateCurve {
    /// The grid of steps.
    pub steps: Vec<f64>,
    /// Mean over runs at each grid step.
    pub mean: Vec<f64>,
    /// Population standard deviation over runs.
    pub std: Vec<f64>,
    /// Least value over runs.
    pub min: Vec<f64>,
    /// Largest value over runs.
    pub max: Vec<f64>,
}

/// Interpolates each curve (sorted by step) onto `n_points` evenly spaced steps spanning the
/// range all curves cover (from the latest first step to the earliest last step) and
/// aggregates across curves. `None` if there is no curve or an empty one.
pub fn aggregate_curves(curves: &[Vec<(f64, f64)>], n_points: usize) -> Option<AggregateCurve> {
    if curves.is_empty() || curves.iter().any(Vec::is_empty) {
        return None;
    }
    let lo = curves.iter().filter_map(|c| c.first()).map(|p| p.0).fold(f64::NEG_INFINITY, f64::max);
    let hi = curves.iter().filter_map(|c| c.last()).map(|p| p.0).fold(f64::INFINITY, f64::min);
    let (lo, hi) = if hi > lo { (lo, hi) } else { (lo, lo) };
    let n = if hi > lo { n_points.max(2) } else { 1 };
    let mut out =
        AggregateCurve { steps: Vec::new(), mean: Vec::new(), std: Vec::new(), min: Vec::new(), max: Vec::new() };
    let mut values = Vec::with_capacity(curves.len());
    for k in 0..n {
        let x = if n == 1 { lo } else { lo + (hi - lo) * k as f64 / (n - 1) as f64 };
        values.clear();
        values.extend(curves.iter().filter_map(|c| interpolate(c, x)));
        let m = values.iter().sum::<f64>() / values.len() as f64;
        let var = values.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / values.len() as f64;
        out.steps.push(x);
        out.mean.push(m);
        out.std.push(var.sqrt());
        out.min.push(values.iter().copied().fold(f64::INFINITY, f64::min));
        out.max.push(values.iter().copied().fold(f64::NEG_INFINITY, f64::max));
    }
    Some(out)
}

/// Overlays several runs in one PNG: runs are grouped by (algorithm, env id); each group is
/// drawn as the mean over its seeds with the min–max range shaded. The series plotted is
/// `eval/mean_return` when every run has at least two evaluations, else the running mean of
/// training returns, else the raw episode returns.
pub fn plot_runs(run_dirs: &[PathBuf], out: &Path) -> Result<()> {
    if run_dirs.is_empty() {
        return Err(HarnessError::InvalidArgument("plot_runs needs at least one run folder".into()));
    }
    let mut runs = Vec::new();
    for dir in run_dirs {
        let run = RunDir::open(dir)?;
        let info = run.info()?;
        let rows = read_metrics(&run.metrics_path())?;
        runs.push((info, rows));
    }
    let key = [keys::EVAL_MEAN_RETURN, keys::RETURN_MEAN, keys::EPISODE_RETURN]
        .into_iter()
        .find(|k| {
            let needed = if *k == keys::EVAL_MEAN_RETURN { 2 } else { 1 };
            runs.iter().all(|(_, rows)| rows.iter().filter(|r| r.key == *k).count() >= needed)
        })
        .ok_or_else(|| plot_err(out, "some runs have no return series to plot"))?;
    plot_runs_metric(run_dirs, key, out)
}

/// A run's resolved config (`config.toml`) without its step budget, or an empty table.
fn run_config(run: &RunDir) -> toml::Table {
    let mut table: toml::Table =
        std::fs::read_to_string(run.config_path()).ok().and_then(|t| t.parse().ok()).unwrap_or_default();
    table.remove("total_steps");
    table
}

/// Keys whose values differ between `configs` (runs of one algorithm on one env), as `k=v`.
fn differing_keys(configs: &[&toml::Table]) -> Vec<Vec<String>> {
    let keys: std::collections::BTreeSet<&String> = configs.iter().flat_map(|c| c.keys()).collect();
    let differing: Vec<&String> =
        keys.into_iter().filter(|k| configs.iter().any(|c| c.get(*k) != configs[0].get(*k))).collect();
    configs.iter().map(|c| differing.iter().filter_map(|k| c.get(*k).map(|v| format!("{k}={v}"))).collect()).collect()
}

/// As [`plot_runs`] for a chosen metric key. Runs of one algorithm and env with different
/// configs are separate curves, labelled by the keys where their configs differ.
pub fn plot_runs_metric(run_dirs: &[PathBuf], key: &str, out: &Path) -> Result<()> {
    let mut by_config: BTreeMap<(String, String, String), (toml::Table, Vec<Curve>)> = BTreeMap::new();
    for dir in run_dirs {
        let run = RunDir::open(dir)?;
        let info = run.info()?;
        let config = run_config(&run);
        let rows = read_metrics(&run.metrics_path())?;
        let mut curve: Vec<(f64, f64)> =
            series(&rows, key).into_iter().filter(|p| p.1.is_finite()).map(|(x, y)| (x as f64, y)).collect();
        if curve.is_empty() {
            return Err(plot_err(out, format!("{} has no `{key}` values", dir.display())));
        }
        curve.sort_by(|a, b| a.0.total_cmp(&b.0));
        let entry =
            by_config.entry((info.algo, info.env_id, config.to_string())).or_insert_with(|| (config, Vec::new()));
        entry.1.push(curve);
    }
    // Label each config group by what sets it apart from the others of its algorithm and env.
    let mut groups: BTreeMap<(String, String), Vec<Curve>> = BTreeMap::new();
    let pairs: std::collections::BTreeSet<(String, String)> =
        by_config.keys().map(|(a, e, _)| (a.clone(), e.clone())).collect();
    for (algo, env) in pairs {
        let members: Vec<&(toml::Table, Vec<Curve>)> =
            by_config.iter().filter(|((a, e, _), _)| *a == algo && *e == env).map(|(_, v)| v).collect();
        let labels = differing_keys(&members.iter().map(|(c, _)| c).collect::<Vec<_>>());
        for ((_, curves), label) in members.iter().zip(labels) {
            let name = if label.is_empty() { algo.clone() } else { format!("{algo} [{}]", label.join(", ")) };
            groups.insert((name, env.clone()), curves.clone());
        }
    }
    let aggregates: Vec<((String, String), usize, AggregateCurve)> = groups
        .into_iter()
        .filter_map(|(name, curves)| aggregate_curves(&curves, 200).map(|a| (name, curves.len(), a)))
        .collect();
    let (y_lo, y_hi) = y_range(aggregates.iter().flat_map(|(_, _, a)| a.min.iter().chain(&a.max).copied()))
        .ok_or_else(|| plot_err(out, format!("no finite `{key}` values")))?;
    let x_hi = aggregates.iter().flat_map(|(_, _, a)| a.steps.iter().copied()).fold(1.0, f64::max);
    // Wide enough for the longest legend label (config differences can be long).
    let longest = aggregates.iter().map(|((a, e), _, _)| a.len() + e.len() + 16).max().unwrap_or(0);
    let width = PLOT_SIZE.0.max(8 * longest as u32 + 320);
    render_png_sized(out, (width, PLOT_SIZE.1), |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(format!("{key}: mean over seeds, min-max shaded"), ("sans-serif", 26))
            .margin(16)
            .x_label_area_size(48)
            .y_label_area_size(72)
            .build_cartesian_2d(0.0..x_hi, y_lo..y_hi)
            .map_err(|e| plot_err(out, e))?;
        chart
            .configure_mesh()
            .x_desc("environment steps")
            .x_label_formatter(&|x| format_steps(*x))
            .y_desc(key)
            .label_style(("sans-serif", 15))
            .axis_desc_style(("sans-serif", 18))
            .draw()
            .map_err(|e| plot_err(out, e))?;
        for (i, ((algo, env), n_seeds, agg)) in aggregates.iter().enumerate() {
            let color = palette(i);
            let band: Vec<(f64, f64)> = agg
                .steps
                .iter()
                .zip(&agg.max)
                .map(|(x, y)| (*x, *y))
                .chain(agg.steps.iter().zip(&agg.min).rev().map(|(x, y)| (*x, *y)))
                .collect();
            chart.draw_series(std::iter::once(Polygon::new(band, color.mix(0.2)))).map_err(|e| plot_err(out, e))?;
            let line: Vec<(f64, f64)> = agg.steps.iter().copied().zip(agg.mean.iter().copied()).collect();
            let style = color.stroke_width(2);
            let seeds = if *n_seeds == 1 { "1 seed".to_string() } else { format!("{n_seeds} seeds") };
            chart
                .draw_series(LineSeries::new(line, style))
                .map_err(|e| plot_err(out, e))?
                .label(format!("{algo} / {env} ({seeds})"))
                .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], style));
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .draw()
            .map_err(|e| plot_err(out, e))?;
        Ok(())
    })
}

/// Named `(x, y)` series as lines with point markers, labelled axes and a legend: results
/// against a swept setting (returns across a physical parameter, errors across adaptation
/// steps). A series stops at its first non-finite point. Writes `out` (PNG) atomically; errors
/// without a finite point.
pub fn plot_lines(series: &[(String, Vec<(f64, f64)>)], title: &str, axes: (&str, &str), out: &Path) -> Result<()> {
    plot_xy(series, title, axes, out, XyStyle::Lines)
}

/// Named point clouds `(x, y)` with labelled axes and a legend (data against a generative
/// model's reconstructions and samples). Non-finite points are left out. Writes `out` (PNG)
/// atomically; errors without a finite point.
pub fn plot_scatter(series: &[(String, Vec<(f64, f64)>)], title: &str, axes: (&str, &str), out: &Path) -> Result<()> {
    plot_xy(series, title, axes, out, XyStyle::Points)
}

/// How [`plot_xy`] draws each series.
#[derive(Clone, Copy, PartialEq, Eq)]
enum XyStyle {
    /// Lines with point markers, each ending at its first non-finite point.
    Lines,
    /// Small translucent points, non-finite ones left out.
    Points,
}

/// [`plot_lines`] and [`plot_scatter`].
fn plot_xy(
    series: &[(String, Vec<(f64, f64)>)],
    title: &str,
    axes: (&str, &str),
    out: &Path,
    style: XyStyle,
) -> Result<()> {
    let finite = |p: &(f64, f64)| p.0.is_finite() && p.1.is_finite();
    // A diverged value (inf, NaN) ends a line rather than wrecking the axes.
    let clean: Vec<(&str, Vec<(f64, f64)>)> = series
        .iter()
        .map(|(name, s)| {
            let kept = match style {
                XyStyle::Lines => s.iter().copied().take_while(finite).collect(),
                XyStyle::Points => s.iter().copied().filter(finite).collect(),
            };
            (name.as_str(), kept)
        })
        .collect();
    let points = || clean.iter().flat_map(|(_, s)| s.iter().copied());
    let (y_lo, y_hi) = y_range(points().map(|p| p.1)).ok_or_else(|| plot_err(out, "no finite points"))?;
    let (x_lo, x_hi) = y_range(points().map(|p| p.0)).ok_or_else(|| plot_err(out, "no finite points"))?;
    render_png(out, |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(title, ("sans-serif", 24))
            .margin(16)
            .x_label_area_size(48)
            .y_label_area_size(72)
            .build_cartesian_2d(x_lo..x_hi, y_lo..y_hi)
            .map_err(|e| plot_err(out, e))?;
        chart
            .configure_mesh()
            .x_desc(axes.0)
            .y_desc(axes.1)
            .label_style(("sans-serif", 15))
            .axis_desc_style(("sans-serif", 18))
            .draw()
            .map_err(|e| plot_err(out, e))?;
        for (i, (name, pts)) in clean.iter().enumerate() {
            let color = palette(i);
            match style {
                XyStyle::Lines => {
                    let line = color.stroke_width(2);
                    chart
                        .draw_series(LineSeries::new(pts.iter().copied(), line))
                        .map_err(|e| plot_err(out, e))?
                        .label(*name)
                        .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], line));
                    chart
                        .draw_series(pts.iter().map(|&p| Circle::new(p, 4, color.filled())))
                        .map_err(|e| plot_err(out, e))?;
                }
                XyStyle::Points => {
                    chart
                        .draw_series(pts.iter().map(|&p| Circle::new(p, 2, color.mix(0.6).filled())))
                        .map_err(|e| plot_err(out, e))?
                        .label(*name)
                        .legend(move |(x, y)| Circle::new((x + 10, y), 4, color.filled()));
                }
            }
        }
        let position =
            if style == XyStyle::Lines { SeriesLabelPosition::LowerLeft } else { SeriesLabelPosition::UpperRight };
        chart
            .configure_series_labels()
            .position(position)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 15))
            .draw()
            .map_err(|e| plot_err(out, e))?;
        Ok(())
    })
}

/// Rows of grey `size × size` frames (values in `[0, 1]`, `size²` per frame, row-major), each
/// pixel drawn 4 × 4 with a 1-pixel gap between frames: data above reconstructions above
/// samples. Writes `out` (PNG) atomically.
pub fn plot_grey_frames(rows: &[&[f32]], size: usize, out: &Path) -> Result<()> {
    const SCALE: usize = 4;
    let cell = size.max(1) + 2;
    let n = rows.iter().map(|r| r.len() / (size * size).max(1)).max().unwrap_or(0);
    if n == 0 {
        return Err(plot_err(out, "no frames"));
    }
    let dims = ((n * cell * SCALE) as u32, (rows.len() * cell * SCALE) as u32);
    render_png_sized(out, dims, |root| {
        for (row, frames) in rows.iter().enumerate() {
            for (k, frame) in frames.chunks_exact(size * size).enumerate() {
                for (i, &v) in frame.iter().enumerate() {
                    let grey = (v.clamp(0.0, 1.0) * 255.0) as u8;
                    let (x0, y0) = ((k * cell + 1 + i % size) * SCALE, (row * cell + 1 + i / size) * SCALE);
                    for d in 0..SCALE * SCALE {
                        let (x, y) = ((x0 + d % SCALE) as i32, (y0 + d / SCALE) as i32);
                        root.draw_pixel((x, y), &RGBColor(grey, grey, grey)).map_err(|e| plot_err(out, e))?;
                    }
                }
            }
        }
        Ok(())
    })
}

/// A state-visitation heatmap (notes §17): the cells of `grid` shaded by `log(1 + visits)`
/// from dark (never) to yellow (most), the vertical axis drawn downwards as image rows are, so
/// a maze looks as `render` draws it. Writes `out` (PNG) atomically.
pub fn plot_visitation(grid: &deeprl_core::wrappers::VisitGrid, title: &str, out: &Path) -> Result<()> {
    let [(x_lo, x_hi), (y_lo, y_hi)] = grid.bounds.map(|(l, h)| (f64::from(l), f64::from(h)));
    let (cw, ch) = ((x_hi - x_lo) / grid.width as f64, (y_hi - y_lo) / grid.height as f64);
    let top = grid.counts.iter().copied().max().unwrap_or(0).max(1) as f64;
    // Dark blue → teal → yellow, by log(1 + count) / log(1 + max).
    let shade = |count: u64| {
        let t = ((count as f64).ln_1p() / top.ln_1p()).clamp(0.0, 1.0);
        let stops = [(20.0, 20.0, 50.0), (30.0, 140.0, 140.0), (250.0, 230.0, 60.0)];
        let (a, b, u) = if t < 0.5 { (stops[0], stops[1], t * 2.0) } else { (stops[1], stops[2], t * 2.0 - 1.0) };
        let mix = |p: f64, q: f64| (p + (q - p) * u).round() as u8;
        if count == 0 { RGBColor(0, 0, 0) } else { RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2)) }
    };
    let caption = format!("{title}: {} visits, {} of {} cells", grid.total(), grid.covered(), grid.counts.len());
    render_png_sized(out, (760, 720), |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(caption, ("sans-serif", 24))
            .margin(16)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .build_cartesian_2d(x_lo..x_hi, y_lo..y_hi)
            .map_err(|e| plot_err(out, e))?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc(format!("observation[{}]", grid.axes.0))
            .y_desc(format!("observation[{}] (downwards)", grid.axes.1))
            .y_label_formatter(&|y| format!("{:.1}", y_hi + y_lo - *y))
            .label_style(("sans-serif", 15))
            .axis_desc_style(("sans-serif", 18))
            .draw()
            .map_err(|e| plot_err(out, e))?;
        let cells = (0..grid.height).flat_map(|row| (0..grid.width).map(move |col| (row, col)));
        chart
            .draw_series(cells.map(|(row, col)| {
                let x = x_lo + col as f64 * cw;
                let y = y_hi - (row + 1) as f64 * ch;
                Rectangle::new([(x, y), (x + cw, y + ch)], shade(grid.counts[row * grid.width + col]).filled())
            }))
            .map_err(|e| plot_err(out, e))?;
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::differing_keys;

    #[test]
    fn config_groups_are_labelled_by_the_keys_that_differ() {
        let parse = |s: &str| -> toml::Table { s.parse().unwrap() };
        let (a, b, c) =
            (parse("lr = 1.0\nrefit = true"), parse("lr = 1.0\nrefit = false"), parse("lr = 2.0\nrefit = true"));
        let labels = differing_keys(&[&a, &b, &c]);
        assert_eq!(
            labels,
            vec![vec!["lr=1.0", "refit=true"], vec!["lr=1.0", "refit=false"], vec!["lr=2.0", "refit=true"]]
        );
        // One config alone (or identical ones): no label.
        assert_eq!(differing_keys(&[&a, &a]), vec![Vec::<String>::new(), Vec::new()]);
    }
}
