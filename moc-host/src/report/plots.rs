//! Plots of the report, each written as SVG and PNG: learning curves with 95% bands,
//! state-visitation heat maps (early vs late training) and generated subgoals over training,
//! both drawn over the env's top-down layout.

use std::path::Path;

use moc_api::Layout;
use moc_api::env::SnapshotRole;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::{Row, stats};
use crate::runlog::VisitLine;

type PlotResult = Result<(), String>;

fn e<T, E: std::fmt::Debug>(r: Result<T, E>) -> Result<T, String> {
    r.map_err(|e| format!("{e:?}"))
}

const COLORS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

/// Writes `dir/name.svg` and `dir/name.png` with the same drawing.
macro_rules! both {
    ($dir:expr, $name:expr, $size:expr, $draw:ident ( $($arg:expr),* )) => {{
        let svg = $dir.join(format!("{}.svg", $name));
        let png = $dir.join(format!("{}.png", $name));
        {
            let root = SVGBackend::new(&svg, $size).into_drawing_area();
            $draw(&root, $($arg),*)?;
            e(root.present())?;
        }
        {
            let root = BitMapBackend::new(&png, $size).into_drawing_area();
            $draw(&root, $($arg),*)?;
            e(root.present())?;
        }
        Ok(())
    }};
}

/// Mean learning curve and 95% band per method (seeds aligned by evaluation index).
pub fn curves(
    dir: &Path,
    name: &str,
    title: &str,
    methods: &[(String, Vec<Vec<Row>>)],
) -> PlotResult {
    both!(dir, name, (900, 560), draw_curves(title, methods))
}

type Band = (String, Vec<(f64, f64, f64, f64)>);

fn bands(methods: &[(String, Vec<Vec<Row>>)]) -> Vec<Band> {
    methods
        .iter()
        .map(|(m, seeds)| {
            let n = seeds.iter().map(Vec::len).min().unwrap_or(0);
            let pts = (0..n)
                .map(|i| {
                    let ys: Vec<f64> = seeds.iter().map(|s| s[i].fractional_success).collect();
                    let x = seeds[0][i].env_steps as f64;
                    let mean = stats::mean(&ys);
                    let h = stats::ci95_half(&ys);
                    let h = if h.is_finite() { h } else { 0.0 };
                    (x, mean, (mean - h).max(0.0), (mean + h).min(1.0))
                })
                .collect();
            (m.clone(), pts)
        })
        .collect()
}

fn draw_curves<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    methods: &[(String, Vec<Vec<Row>>)],
) -> PlotResult {
    e(root.fill(&WHITE))?;
    let bands = bands(methods);
    let xmax = bands
        .iter()
        .flat_map(|(_, p)| p.iter().map(|q| q.0))
        .fold(1.0f64, f64::max);
    let mut chart = e(ChartBuilder::on(root)
        .caption(
            format!("{title}: fractional success (mean, 95% CI over seeds)"),
            ("sans-serif", 20),
        )
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(55)
        .build_cartesian_2d(0f64..xmax, 0f64..1f64))?;
    e(chart
        .configure_mesh()
        .x_desc("env steps")
        .y_desc("fractional success")
        .draw())?;
    for (i, (m, pts)) in bands.iter().enumerate() {
        if pts.is_empty() {
            continue;
        }
        let c = COLORS[i % COLORS.len()];
        let mut poly: Vec<(f64, f64)> = pts.iter().map(|p| (p.0, p.3)).collect();
        poly.extend(pts.iter().rev().map(|p| (p.0, p.2)));
        e(chart.draw_series(std::iter::once(Polygon::new(poly, c.mix(0.18).filled()))))?;
        e(chart.draw_series(LineSeries::new(
            pts.iter().map(|p| (p.0, p.1)),
            c.stroke_width(2),
        )))?
        .label(m.clone())
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    e(chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw())?;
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

const BINS: usize = 48;

fn visits_hist(layout: &Layout, visits: &[&VisitLine]) -> Vec<f64> {
    let [x0, x1] = layout.x_range;
    let [y0, y1] = layout.y_range;
    let mut h = vec![0.0; BINS * BINS];
    for v in visits {
        for (role, p) in &v.points {
            if *role == SnapshotRole::Goal || *role == SnapshotRole::Obstacle {
                continue;
            }
            let fx = (p[0] - x0) / (x1 - x0);
            let fy = (p[1] - y0) / (y1 - y0);
            if !(0.0..=1.0).contains(&fx) || !(0.0..=1.0).contains(&fy) {
                continue;
            }
            let ix = ((fx * BINS as f32) as usize).min(BINS - 1);
            let iy = ((fy * BINS as f32) as usize).min(BINS - 1);
            h[iy * BINS + ix] += 1.0;
        }
    }
    h
}

/// Heat maps of end-of-episode positions, early (first third of training) vs late (last third).
pub fn heatmap(
    dir: &Path,
    name: &str,
    title: &str,
    layout: &Layout,
    visits: &[&VisitLine],
) -> PlotResult {
    let t_max = visits.iter().map(|v| v.t).max().unwrap_or(0);
    let early: Vec<&VisitLine> = visits
        .iter()
        .copied()
        .filter(|v| v.t * 3 <= t_max)
        .collect();
    let late: Vec<&VisitLine> = visits
        .iter()
        .copied()
        .filter(|v| v.t * 3 >= 2 * t_max)
        .collect();
    let panels = [
        ("early", visits_hist(layout, &early)),
        ("late", visits_hist(layout, &late)),
    ];
    both!(dir, name, (1000, 520), draw_heat(title, layout, &panels))
}

fn draw_heat<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    layout: &Layout,
    panels: &[(&str, Vec<f64>); 2],
) -> PlotResult {
    e(root.fill(&WHITE))?;
    let root = e(root.titled(&format!("{title}: state visitation"), ("sans-serif", 20)))?;
    let areas = root.split_evenly((1, 2));
    let (xr, yr) = ranges(layout);
    for (area, (label, hist)) in areas.iter().zip(panels.iter()) {
        let mut chart = e(ChartBuilder::on(area)
            .caption(*label, ("sans-serif", 16))
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(40)
            .build_cartesian_2d(xr.clone(), yr.clone()))?;
        e(chart.configure_mesh().disable_mesh().draw())?;
        let max = hist.iter().copied().fold(0.0f64, f64::max);
        let (dx, dy) = (
            (xr.end - xr.start) / BINS as f64,
            (yr.end - yr.start) / BINS as f64,
        );
        e(
            chart.draw_series((0..BINS * BINS).filter(|&i| hist[i] > 0.0).map(|i| {
                let (ix, iy) = (i % BINS, i / BINS);
                let v = (hist[i].ln_1p() / max.ln_1p()).clamp(0.0, 1.0);
                let c = heat_color(v);
                let (x, y) = (xr.start + ix as f64 * dx, yr.start + iy as f64 * dy);
                Rectangle::new([(x, y), (x + dx, y + dy)], c.filled())
            })),
        )?;
        draw_layout(&mut chart, layout)?;
    }
    Ok(())
}

/// White -> yellow -> red -> dark red.
fn heat_color(v: f64) -> RGBColor {
    let lerp = |a: u8, b: u8, t: f64| (a as f64 + (b as f64 - a as f64) * t).round() as u8;
    let stops = [(255, 255, 204), (254, 178, 76), (240, 59, 32), (128, 0, 38)];
    let s = v * (stops.len() - 1) as f64;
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

/// The planned goals (first two coordinates) of the sampled episodes, coloured by time.
pub fn subgoals(
    dir: &Path,
    name: &str,
    title: &str,
    layout: &Layout,
    visits: &[&VisitLine],
) -> PlotResult {
    let t_max = visits.iter().map(|v| v.t).max().unwrap_or(1).max(1) as f64;
    let pts: Vec<(f64, f64, f64)> = visits
        .iter()
        .filter_map(|v| {
            let g = v.goal.as_ref()?;
            (g.len() >= 2).then(|| (g[0] as f64, g[1] as f64, v.t as f64 / t_max))
        })
        .collect();
    both!(dir, name, (620, 600), draw_subgoals(title, layout, &pts))
}

fn draw_subgoals<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    title: &str,
    layout: &Layout,
    pts: &[(f64, f64, f64)],
) -> PlotResult {
    e(root.fill(&WHITE))?;
    let (xr, yr) = ranges(layout);
    let mut chart = e(ChartBuilder::on(root)
        .caption(format!("{title}: generated goals"), ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(30)
        .y_label_area_size(40)
        .build_cartesian_2d(xr, yr))?;
    e(chart.configure_mesh().disable_mesh().draw())?;
    e(chart.draw_series(
        pts.iter()
            .map(|&(x, y, t)| Circle::new((x, y), 3, time_color(t).mix(0.8).filled())),
    ))?;
    draw_layout(&mut chart, layout)?;
    Ok(())
}
