//! Plots of the report, each a PNG (and an SVG for `report.md`), written atomically: learning
//! curves (IQM over seeds with 95% bootstrap bands, x in k/M env steps), performance profiles
//! (run-score distributions with bands), state-visitation heat maps of every training step
//! (first vs last third of the budget, log colour scale with its bar), generated subgoals over
//! training, coverage maps (evaluated goals, solved or not), and one figure per claim. Every figure has a title, axis labels and a legend or
//! colour bar, so it reads without the text around it.

use std::path::Path;

use moc_api::Layout;
use moc_api::env::SnapshotRole;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::analysis::{AggregateGroup, CurveGroup};
use super::rliable::Estimate;
use crate::runlog::{GRID_PHASES, VisitGrid, VisitLine};

type PlotResult = Result<(), String>;

fn e<T, E: std::fmt::Debug>(r: Result<T, E>) -> Result<T, String> {
    r.map_err(|e| format!("{e:?}"))
}

// matplotlib's tab10, then six darker ones, so a sweep of up to 16 methods (the paper's
// has 11) never shows two methods in one colour.
const COLORS: [RGBColor; 16] = [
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
    RGBColor(0, 0, 0),
    RGBColor(0, 0, 128),
    RGBColor(128, 128, 0),
    RGBColor(0, 128, 128),
    RGBColor(128, 0, 0),
    RGBColor(230, 171, 2),
];

/// The colour of the `i`-th method of the sweep (the same in every figure).
pub fn method_color(i: usize) -> RGBColor {
    COLORS[i % COLORS.len()]
}

/// Where a plot goes: `dir/name.png`, and `dir/name.svg` with `svg`.
#[derive(Clone, Copy, Debug)]
pub struct PlotOut<'a> {
    /// Directory.
    pub dir: &'a Path,
    /// File stem.
    pub name: &'a str,
    /// Also an SVG.
    pub svg: bool,
}

/// Draws with `$draw(&root, args...)` into `out`'s files, each written atomically (a
/// temporary file in the same directory, synced, renamed).
macro_rules! save {
    ($out:expr, $size:expr, $draw:ident ( $($arg:expr),* )) => {{
        let out: PlotOut = $out;
        if out.svg {
            let mut text = String::new();
            {
                let root = SVGBackend::with_string(&mut text, $size).into_drawing_area();
                $draw(&root, $($arg),*)?;
                e(root.present())?;
            }
            let path = out.dir.join(format!("{}.svg", out.name));
            crate::fsutil::write_atomic(&path, text.as_bytes())
                .map_err(|err| format!("{}: {err}", path.display()))?;
        }
        let path = out.dir.join(format!("{}.png", out.name));
        let tmp = tempfile::Builder::new()
            .prefix(&format!(".{}.", out.name))
            .suffix(".png")
            .tempfile_in(out.dir)
            .map_err(|err| format!("{}: {err}", out.dir.display()))?;
        {
            let root = BitMapBackend::new(tmp.path(), $size).into_drawing_area();
            $draw(&root, $($arg),*)?;
            e(root.present())?;
        }
        std::fs::File::open(tmp.path())
            .and_then(|f| f.sync_all())
            .map_err(|err| format!("{}: {err}", path.display()))?;
        tmp.persist(&path)
            .map_err(|err| format!("{}: {}", path.display(), err.error))?;
        PlotResult::Ok(())
    }};
}

/// Env steps as an axis label: `0`, `500`, `5k`, `12.5k`, `1M`, `1.25M`.
pub fn fmt_steps(x: f64) -> String {
    let trim = |v: f64| {
        let s = format!("{v:.2}");
        let s = s.trim_end_matches('0').trim_end_matches('.');
        s.to_string()
    };
    let a = x.abs();
    if a >= 1e6 {
        format!("{}M", trim(x / 1e6))
    } else if a >= 1e3 {
        format!("{}k", trim(x / 1e3))
    } else {
        trim(x)
    }
}

/// A wrapped line of text at most `width` characters long per line.
fn wrap(text: &str, width: usize) -> Vec<String> {
    let mut lines = vec![];
    let mut line = String::new();
    for word in text.split_whitespace() {
        if !line.is_empty() && line.len() + 1 + word.len() > width {
            lines.push(std::mem::take(&mut line));
        }
        if !line.is_empty() {
            line.push(' ');
        }
        line.push_str(word);
    }
    if !line.is_empty() {
        lines.push(line);
    }
    lines
}

/// The y range of a set of values: the metric's range if bounded, else the values' span with
/// a margin.
fn value_range(bounded: Option<(f64, f64)>, values: impl Iterator<Item = f64>) -> (f64, f64) {
    if let Some(r) = bounded {
        return r;
    }
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
        (a.min(v), b.max(v))
    });
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-6 * lo.abs().max(1.0));
    (lo - pad, hi + pad)
}

/// Learning curves of one task: a panel per metric group, IQM over seeds with its 95% band.
/// `colors` gives each method's colour.
pub fn curves(
    out: PlotOut,
    task: &str,
    groups: &[CurveGroup],
    colors: &dyn Fn(&str) -> RGBColor,
) -> PlotResult {
    let panels = groups.len().max(1) as u32;
    save!(out, (640 * panels, 500), draw_curves(task, groups, colors))
}

fn draw_curves<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    task: &str,
    groups: &[CurveGroup],
    colors: &dyn Fn(&str) -> RGBColor,
) -> PlotResult {
    e(root.fill(&WHITE))?;
    let root = e(root.titled(
        &format!("{task}: learning curves (IQM over seeds, 95% bootstrap CI)"),
        ("sans-serif", 20),
    ))?;
    let areas = root.split_evenly((1, groups.len().max(1)));
    for (area, g) in areas.iter().zip(groups) {
        let metric = g.metrics[0];
        let xmax = g
            .methods
            .iter()
            .flat_map(|m| m.points.iter().map(|p| p.env_steps as f64))
            .fold(1.0f64, f64::max);
        let (y0, y1) = value_range(
            metric.range(),
            g.methods.iter().flat_map(|m| {
                m.points
                    .iter()
                    .flat_map(|p| [p.estimate.low, p.estimate.high])
            }),
        );
        let mut chart = e(ChartBuilder::on(area)
            .caption(g.title(), ("sans-serif", 17))
            .margin(12)
            .x_label_area_size(42)
            .y_label_area_size(60)
            .build_cartesian_2d(0f64..xmax, y0..y1))?;
        e(chart
            .configure_mesh()
            .x_desc("env steps (all env copies)")
            .y_desc(metric.curve_name())
            .x_label_formatter(&|x| fmt_steps(*x))
            .draw())?;
        for m in &g.methods {
            if m.points.is_empty() {
                continue;
            }
            let c = colors(&m.method);
            let mut poly: Vec<(f64, f64)> = m
                .points
                .iter()
                .map(|p| (p.env_steps as f64, p.estimate.high))
                .collect();
            poly.extend(
                m.points
                    .iter()
                    .rev()
                    .map(|p| (p.env_steps as f64, p.estimate.low)),
            );
            e(chart.draw_series(std::iter::once(Polygon::new(poly, c.mix(0.18).filled()))))?;
            e(chart.draw_series(LineSeries::new(
                m.points
                    .iter()
                    .map(|p| (p.env_steps as f64, p.estimate.point)),
                c.stroke_width(2),
            )))?
            .label(format!("{} ({} seeds)", m.method, m.seeds))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
        }
        e(chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw())?;
    }
    Ok(())
}

/// Performance profiles over all tasks: a panel per metric group, the fraction of runs
/// scoring above each threshold, with its 95% band.
pub fn profiles(
    out: PlotOut,
    tasks: usize,
    groups: &[AggregateGroup],
    colors: &dyn Fn(&str) -> RGBColor,
) -> PlotResult {
    let panels = groups.len().max(1) as u32;
    save!(
        out,
        (560 * panels, 500),
        draw_profiles(tasks, groups, colors)
    )
}

fn draw_profiles<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    tasks: usize,
    groups: &[AggregateGroup],
    colors: &dyn Fn(&str) -> RGBColor,
) -> PlotResult {
    e(root.fill(&WHITE))?;
    let root = e(root.titled(
        &format!(
            "Performance profiles over {tasks} task{} (run-score distributions, 95% bootstrap CI)",
            if tasks == 1 { "" } else { "s" }
        ),
        ("sans-serif", 22),
    ))?;
    let areas = root.split_evenly((1, groups.len().max(1)));
    for (area, g) in areas.iter().zip(groups) {
        let (x0, x1) = match (g.taus.first(), g.taus.last()) {
            (Some(&a), Some(&b)) if b > a => (a, b),
            (Some(&a), _) => (a - 0.5, a + 0.5),
            _ => (0.0, 1.0),
        };
        let mut chart = e(ChartBuilder::on(area)
            .caption(g.group.title(), ("sans-serif", 15))
            .margin(12)
            .x_label_area_size(42)
            .y_label_area_size(60)
            .build_cartesian_2d(x0..x1, 0f64..1.02f64))?;
        e(chart
            .configure_mesh()
            .x_desc(format!("threshold tau ({})", g.group.lead().curve_name()))
            .y_desc("fraction of runs with score > tau")
            .draw())?;
        for m in &g.methods {
            let c = colors(&m.method);
            let pts: Vec<(f64, &Estimate)> = g.taus.iter().copied().zip(&m.profile).collect();
            let mut poly: Vec<(f64, f64)> = pts.iter().map(|(t, e)| (*t, e.high)).collect();
            poly.extend(pts.iter().rev().map(|(t, e)| (*t, e.low)));
            e(chart.draw_series(std::iter::once(Polygon::new(poly, c.mix(0.15).filled()))))?;
            e(chart.draw_series(LineSeries::new(
                pts.iter().map(|(t, e)| (*t, e.point)),
                c.stroke_width(2),
            )))?
            .label(format!("{} ({} runs)", m.method, m.matrix.len() * tasks))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
        }
        e(chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw())?;
    }
    Ok(())
}

fn ranges(layout: &Layout) -> (std::ops::Range<f64>, std::ops::Range<f64>) {
    let [x0, x1] = layout.x_range;
    let [y0, y1] = layout.y_range;
    (x0 as f64..x1 as f64, y0 as f64..y1 as f64)
}

fn draw_layout<DB: DrawingBackend>(
    chart: &mut ChartContext<
        '_,
        DB,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
    layout: &Layout,
) -> PlotResult {
    e(chart.draw_series(layout.walls.iter().map(|w| {
        PathElement::new(
            vec![(w[0] as f64, w[1] as f64), (w[2] as f64, w[3] as f64)],
            BLACK.stroke_width(3),
        )
    })))?;
    if let Some(r) = layout.arena_radius {
        let r = r as f64;
        let circle: Vec<(f64, f64)> = (0..=128)
            .map(|i| {
                let a = i as f64 / 128.0 * std::f64::consts::TAU;
                (r * a.cos(), r * a.sin())
            })
            .collect();
        e(chart.draw_series(std::iter::once(PathElement::new(
            circle,
            BLACK.stroke_width(2),
        ))))?;
    }
    Ok(())
}

fn role_name(role: SnapshotRole) -> &'static str {
    match role {
        SnapshotRole::Agent => "agent",
        SnapshotRole::Fingertip => "fingertips",
        SnapshotRole::Block => "blocks",
        SnapshotRole::Goal => "goals",
        SnapshotRole::Obstacle => "obstacles",
    }
}

/// A heat map panel: each cell's share of the panel's points.
struct HeatPanel {
    label: String,
    shares: Vec<f64>,
}

/// The panels of a summed visit grid: per role, the first and the last third of training,
/// each cell as its share of that third's points.
fn heat_panels(grid: &VisitGrid) -> Vec<HeatPanel> {
    let mut panels = vec![];
    for layer in &grid.layers {
        for (phase, when) in [(0, "first third"), (GRID_PHASES - 1, "last third")] {
            let counts = layer.phase(phase, grid.bins);
            let total = counts.iter().sum::<u64>() + layer.outside[phase];
            let shares = counts
                .iter()
                .map(|&c| {
                    if total > 0 {
                        c as f64 / total as f64
                    } else {
                        0.0
                    }
                })
                .collect();
            panels.push(HeatPanel {
                label: format!("{}, {when} of training", role_name(layer.role)),
                shares,
            });
        }
    }
    panels
}

/// State-visitation heat maps from a run's (or runs' summed) visit grid: every training step
/// of every env copy, first vs last third of the budget, one row per drawn role.
pub fn heatmap(out: PlotOut, title: &str, layout: &Layout, grid: &VisitGrid) -> PlotResult {
    let panels = heat_panels(grid);
    let rows = panels.len().div_ceil(2).max(1) as u32;
    save!(
        out,
        (1080, 60 + 470 * rows),
        draw_heat(title, layout, grid.bins, &panels)
    )
}

fn format_share(v: f64) -> String {
    let pct = v * 100.0;
    if pct >= 1.0 {
        format!("{pct:.0}%")
    } else if pct >= 0.1 {
        format!("{pct:.1}%")
    } else if pct >= 0.01 {
        format!("{pct:.2}%")
    } else {
        format!("{pct:.0e}%")
    }
}

fn draw_heat<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    layout: &Layout,
    bins: usize,
    panels: &[HeatPanel],
) -> PlotResult {
    e(root.fill(&WHITE))?;
    let root = e(root.titled(title, ("sans-serif", 20)))?;
    let (maps, bar) = root.split_horizontally(root.dim_in_pixel().0 as i32 - 110);
    let rows = panels.len().div_ceil(2).max(1);
    let areas = maps.split_evenly((rows, 2));
    let (xr, yr) = ranges(layout);
    // One log colour scale for every panel, so they compare.
    let positive = panels
        .iter()
        .flat_map(|p| p.shares.iter().copied())
        .filter(|&v| v > 0.0);
    let (lo, hi) = positive.fold((f64::INFINITY, 0.0f64), |(a, b), v| (a.min(v), b.max(v)));
    let (llo, lhi) = if lo.is_finite() && hi > lo {
        (lo.log10(), hi.log10())
    } else if lo.is_finite() {
        (lo.log10() - 1.0, lo.log10())
    } else {
        (-4.0, 0.0)
    };
    let scale = |v: f64| ((v.log10() - llo) / (lhi - llo)).clamp(0.0, 1.0);
    for (area, panel) in areas.iter().zip(panels) {
        let mut chart = e(ChartBuilder::on(area)
            .caption(&panel.label, ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(36)
            .y_label_area_size(48)
            .build_cartesian_2d(xr.clone(), yr.clone()))?;
        e(chart
            .configure_mesh()
            .disable_mesh()
            .x_desc("x (env coordinates)")
            .y_desc("y (env coordinates)")
            .draw())?;
        let (dx, dy) = (
            (xr.end - xr.start) / bins as f64,
            (yr.end - yr.start) / bins as f64,
        );
        e(chart.draw_series(
            (0..bins * bins)
                .filter(|&i| panel.shares[i] > 0.0)
                .map(|i| {
                    let (ix, iy) = (i % bins, i / bins);
                    let c = heat_color(scale(panel.shares[i]));
                    let (x, y) = (xr.start + ix as f64 * dx, yr.start + iy as f64 * dy);
                    Rectangle::new([(x, y), (x + dx, y + dy)], c.filled())
                }),
        ))?;
        draw_layout(&mut chart, layout)?;
    }
    // The colour bar: share of the panel's points in a cell, log scale.
    let mut chart = e(ChartBuilder::on(&bar)
        .caption("share of steps", ("sans-serif", 13))
        .margin_top(40)
        .margin_bottom(40)
        .margin_right(8)
        .y_label_area_size(55)
        .build_cartesian_2d(0f64..1f64, llo..lhi))?;
    e(chart
        .configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_labels(6)
        .y_label_style(("sans-serif", 13))
        .y_label_formatter(&|v| format_share(10f64.powf(*v)))
        .draw())?;
    let steps = 64;
    e(chart.draw_series((0..steps).map(|i| {
        let a = llo + (lhi - llo) * i as f64 / steps as f64;
        let b = llo + (lhi - llo) * (i + 1) as f64 / steps as f64;
        Rectangle::new(
            [(0.0, a), (1.0, b)],
            heat_color(i as f64 / (steps - 1) as f64).filled(),
        )
    })))?;
    Ok(())
}

/// White -> yellow -> red -> dark red.
fn heat_color(v: f64) -> RGBColor {
    let lerp = |a: u8, b: u8, t: f64| (a as f64 + (b as f64 - a as f64) * t).round() as u8;
    let stops = [(255, 237, 160), (254, 178, 76), (240, 59, 32), (128, 0, 38)];
    let s = v.clamp(0.0, 1.0) * (stops.len() - 1) as f64;
    let i = (s.floor() as usize).min(stops.len() - 2);
    let t = s - i as f64;
    let (a, b) = (stops[i], stops[i + 1]);
    RGBColor(lerp(a.0, b.0, t), lerp(a.1, b.1, t), lerp(a.2, b.2, t))
}

/// Dark blue (early) -> bright yellow (late).
fn time_color(v: f64) -> RGBColor {
    let lerp = |a: f64, b: f64| (a + (b - a) * v.clamp(0.0, 1.0)).round() as u8;
    RGBColor(lerp(68.0, 253.0), lerp(1.0, 231.0), lerp(84.0, 37.0))
}

/// The planned goals (first two coordinates) of the sampled episodes, coloured by env steps.
pub fn subgoals(out: PlotOut, title: &str, layout: &Layout, visits: &[&VisitLine]) -> PlotResult {
    let t_max = visits.iter().map(|v| v.t).max().unwrap_or(1).max(1) as f64;
    let pts: Vec<(f64, f64, f64)> = visits
        .iter()
        .filter_map(|v| {
            let g = v.goal.as_ref()?;
            (g.len() >= 2).then(|| (g[0] as f64, g[1] as f64, v.t as f64 / t_max))
        })
        .collect();
    save!(out, (720, 600), draw_subgoals(title, layout, &pts, t_max))
}

fn draw_subgoals<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    layout: &Layout,
    pts: &[(f64, f64, f64)],
    t_max: f64,
) -> PlotResult {
    e(root.fill(&WHITE))?;
    let root = e(root.titled(title, ("sans-serif", 18)))?;
    let (main, bar) = root.split_horizontally(root.dim_in_pixel().0 as i32 - 100);
    let (xr, yr) = ranges(layout);
    let mut chart = e(ChartBuilder::on(&main)
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(48)
        .build_cartesian_2d(xr, yr))?;
    e(chart
        .configure_mesh()
        .disable_mesh()
        .x_desc("goal x (env coordinates)")
        .y_desc("goal y (env coordinates)")
        .draw())?;
    e(chart.draw_series(
        pts.iter()
            .map(|&(x, y, t)| Circle::new((x, y), 3, time_color(t).mix(0.8).filled())),
    ))?;
    draw_layout(&mut chart, layout)?;
    let mut chart = e(ChartBuilder::on(&bar)
        .caption("env steps", ("sans-serif", 13))
        .margin_top(40)
        .margin_bottom(40)
        .margin_right(8)
        .y_label_area_size(50)
        .build_cartesian_2d(0f64..1f64, 0f64..t_max))?;
    e(chart
        .configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_labels(6)
        .y_label_formatter(&|v| fmt_steps(*v))
        .draw())?;
    let steps = 64;
    e(chart.draw_series((0..steps).map(|i| {
        let a = t_max * i as f64 / steps as f64;
        let b = t_max * (i + 1) as f64 / steps as f64;
        Rectangle::new(
            [(0.0, a), (1.0, b)],
            time_color(i as f64 / (steps - 1) as f64).filled(),
        )
    })))?;
    Ok(())
}

/// A mapped point of an evaluation episode (its goal's or start's first two coordinates) and whether it was solved.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CoveragePoint {
    /// First coordinate.
    pub x: f64,
    /// Second coordinate.
    pub y: f64,
    /// Solved at the episode's last step.
    pub success: bool,
}

/// A coverage map: evaluated goals (or starts: `axis` names them on the axes), green discs
/// where solved and red crosses where not, over the env's layout (or the points' bounding
/// box, padded, when the env has none).
pub fn coverage(
    out: PlotOut,
    title: &str,
    axis: &str,
    layout: Option<&Layout>,
    points: &[CoveragePoint],
) -> PlotResult {
    let (xr, yr) = match layout {
        Some(l) => ranges(l),
        None => {
            let span = |v: &dyn Fn(&CoveragePoint) -> f64| {
                let (lo, hi) = value_range(None, points.iter().map(v));
                let pad = ((hi - lo) * 0.05).max(1e-3);
                lo - pad..hi + pad
            };
            (span(&|p| p.x), span(&|p| p.y))
        }
    };
    save!(
        out,
        (640, 600),
        draw_coverage(title, axis, layout, xr.clone(), yr.clone(), points)
    )
}

fn draw_coverage<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    axis: &str,
    layout: Option<&Layout>,
    xr: std::ops::Range<f64>,
    yr: std::ops::Range<f64>,
    points: &[CoveragePoint],
) -> PlotResult {
    e(root.fill(&WHITE))?;
    let root = e(root.titled(title, ("sans-serif", 16)))?;
    let mut chart = e(ChartBuilder::on(&root)
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(48)
        .build_cartesian_2d(xr, yr))?;
    e(chart
        .configure_mesh()
        .disable_mesh()
        .x_desc(format!("{axis} coordinate 1"))
        .y_desc(format!("{axis} coordinate 2"))
        .draw())?;
    let solved = RGBColor(44, 160, 44);
    let failed = RGBColor(214, 39, 40);
    e(chart.draw_series(
        points
            .iter()
            .filter(|p| p.success)
            .map(|p| Circle::new((p.x, p.y), 4, solved.mix(0.8).filled())),
    ))?
    .label("solved")
    .legend(move |(x, y)| Circle::new((x, y), 4, solved.filled()));
    e(chart.draw_series(
        points
            .iter()
            .filter(|p| !p.success)
            .map(|p| Cross::new((p.x, p.y), 4, failed.stroke_width(2))),
    ))?
    .label("not solved")
    .legend(move |(x, y)| Cross::new((x, y), 4, failed.stroke_width(2)));
    if let Some(l) = layout {
        draw_layout(&mut chart, l)?;
    }
    e(chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw())?;
    Ok(())
}

/// One row of an interval chart: a label, an estimate, and whether to highlight it.
#[derive(Clone, Debug)]
pub struct IntervalRow {
    /// Label (a method, or `X vs Y`).
    pub label: String,
    /// The estimate with its interval.
    pub estimate: Estimate,
    /// Colour of the marker.
    pub color: RGBColor,
}

/// A panel of an interval chart: rows of point estimates with their intervals, and a dashed
/// line at `line` (the level a claim is judged against).
#[derive(Clone, Debug)]
pub struct IntervalPanel {
    /// Caption.
    pub caption: String,
    /// The x axis: what the numbers are.
    pub x_desc: String,
    /// The x range.
    pub x_range: (f64, f64),
    /// Rows, top to bottom.
    pub rows: Vec<IntervalRow>,
    /// A vertical reference line and its label.
    pub line: Option<(f64, String)>,
}

/// A claim's figure: its verdict as the title, its text under it, then the panels side by
/// side.
pub fn claim_figure(out: PlotOut, title: &str, text: &str, panels: &[IntervalPanel]) -> PlotResult {
    let rows = panels
        .iter()
        .map(|p| p.rows.len())
        .max()
        .unwrap_or(1)
        .max(1) as u32;
    let lines = wrap(text, 110).len() as u32;
    save!(
        out,
        (
            520 * panels.len().max(1) as u32,
            150 + 22 * lines + 46 * rows
        ),
        draw_claim(title, text, panels)
    )
}

fn draw_claim<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    text: &str,
    panels: &[IntervalPanel],
) -> PlotResult {
    e(root.fill(&WHITE))?;
    let root = e(root.titled(title, ("sans-serif", 21)))?;
    let lines = wrap(text, 110);
    let (head, body) = root.split_vertically(22 * lines.len() as u32 + 8);
    for (i, l) in lines.iter().enumerate() {
        e(head.draw(&Text::new(
            l.clone(),
            (12, 4 + 22 * i as i32),
            ("sans-serif", 15).into_font().color(&BLACK.mix(0.8)),
        )))?;
    }
    let areas = body.split_evenly((1, panels.len().max(1)));
    for (area, p) in areas.iter().zip(panels) {
        let n = p.rows.len().max(1);
        let labels: Vec<String> = p.rows.iter().map(|r| r.label.clone()).collect();
        let mut chart = e(ChartBuilder::on(area)
            .caption(&p.caption, ("sans-serif", 15))
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(150)
            .build_cartesian_2d(p.x_range.0..p.x_range.1, -0.5f64..n as f64 - 0.5))?;
        e(chart
            .configure_mesh()
            .disable_y_mesh()
            .x_desc(p.x_desc.clone())
            .y_labels(n)
            .y_label_formatter(&|y| {
                let i = y.round();
                if (y - i).abs() > 1e-6 || i < 0.0 {
                    return String::new();
                }
                // Row 0 at the top.
                labels.get(n - 1 - i as usize).cloned().unwrap_or_default()
            })
            .draw())?;
        if let Some((x, label)) = &p.line {
            let x = *x;
            e(chart.draw_series(DashedLineSeries::new(
                [(x, -0.5), (x, n as f64 - 0.5)],
                6,
                4,
                BLACK.stroke_width(1),
            )))?
            .label(label.clone())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
        }
        for (i, r) in p.rows.iter().enumerate() {
            let y = (n - 1 - i) as f64;
            let c = r.color;
            let est = r.estimate;
            e(chart.draw_series(std::iter::once(PathElement::new(
                vec![(est.low, y), (est.high, y)],
                c.stroke_width(3),
            ))))?;
            for x in [est.low, est.high] {
                e(chart.draw_series(std::iter::once(PathElement::new(
                    vec![(x, y - 0.15), (x, y + 0.15)],
                    c.stroke_width(2),
                ))))?;
            }
            e(chart.draw_series(std::iter::once(Circle::new((est.point, y), 5, c.filled()))))?;
        }
        if p.line.is_some() {
            e(chart
                .configure_series_labels()
                .position(SeriesLabelPosition::LowerRight)
                .background_style(WHITE.mix(0.85))
                .border_style(BLACK)
                .draw())?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_are_labelled_in_k_and_m() {
        let labels: Vec<String> = [0.0, 500.0, 5000.0, 12_500.0, 1e6, 1_250_000.0, 2.5e7]
            .iter()
            .map(|&x| fmt_steps(x))
            .collect();
        assert_eq!(labels, ["0", "500", "5k", "12.5k", "1M", "1.25M", "25M"]);
    }

    #[test]
    fn long_claims_wrap_at_word_boundaries() {
        let lines = wrap("aaa bbb ccc ddd", 7);
        assert_eq!(lines, ["aaa bbb", "ccc ddd"]);
        assert!(wrap("", 10).is_empty());
    }

    #[test]
    fn coverage_axes_name_what_is_mapped() {
        let dir = tempfile::tempdir().unwrap();
        let points = [
            CoveragePoint {
                x: 0.0,
                y: 1.0,
                success: true,
            },
            CoveragePoint {
                x: 2.0,
                y: -1.0,
                success: false,
            },
        ];
        for axis in ["goal", "start"] {
            let out = PlotOut {
                dir: dir.path(),
                name: axis,
                svg: true,
            };
            coverage(out, "t", axis, None, &points).unwrap();
            let svg = std::fs::read_to_string(dir.path().join(format!("{axis}.svg"))).unwrap();
            assert!(
                svg.contains(&format!("{axis} coordinate 1")),
                "{axis}: {svg}"
            );
            assert!(svg.contains(&format!("{axis} coordinate 2")), "{axis}");
        }
    }

    #[test]
    fn a_plot_is_written_whole_and_leaves_no_temporary_file() {
        let dir = tempfile::tempdir().unwrap();
        let out = PlotOut {
            dir: dir.path(),
            name: "claim",
            svg: true,
        };
        let panel = IntervalPanel {
            caption: "P".into(),
            x_desc: "probability".into(),
            x_range: (0.0, 1.0),
            rows: vec![IntervalRow {
                label: "a vs b".into(),
                estimate: Estimate {
                    point: 0.7,
                    low: 0.5,
                    high: 0.9,
                },
                color: method_color(0),
            }],
            line: Some((0.5, "0.5".into())),
        };
        claim_figure(out, "Claim 1: holds", "a beats b", &[panel]).unwrap();
        let mut names: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        assert_eq!(names, ["claim.png", "claim.svg"]);
        let png = std::fs::read(dir.path().join("claim.png")).unwrap();
        assert_eq!(&png[1..4], b"PNG");
    }
}
