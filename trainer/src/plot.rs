//! The trainer's pictures: training curves from the CSV logs, and the
//! paper's Figure 5 (value error with and without the dynamics model, mean
//! with a ±1 std band). Drawn without text when no font is found.

use std::path::Path;

use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use serde::Serialize;

use crate::error::{Result, TrainError};

/// Figure 5's numbers for one time step: mean and std over episodes of the
/// squared error of the victim's V(ŝ_{t+1}).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ValueErrorRow {
    pub step: usize,
    pub episodes: usize,
    pub with_model_mean: f64,
    pub with_model_std: f64,
    pub td_mean: f64,
    pub td_std: f64,
}

fn err(path: &Path) -> impl Fn(String) -> TrainError + '_ {
    move |e| TrainError::invalid(format!("drawing {}", path.display()), e)
}

const COLOURS: [RGBColor; 6] = [
    RGBColor(200, 30, 30),
    RGBColor(30, 80, 200),
    RGBColor(30, 150, 60),
    RGBColor(200, 120, 0),
    RGBColor(120, 40, 160),
    RGBColor(90, 90, 90),
];

/// A line chart of `series` (name, y values) over `x`; returns whether it has text.
pub fn lines(
    path: &Path,
    title: &str,
    x_label: &str,
    x: &[f64],
    series: &[(&str, Vec<f64>)],
) -> Result<bool> {
    let e = err(path);
    let text = dmat_plot::font();
    let finite = |v: &f64| v.is_finite();
    let (x0, x1) = bounds(x.iter().copied().filter(finite));
    let (y0, y1) = bounds(
        series
            .iter()
            .flat_map(|(_, v)| v.iter().copied())
            .filter(finite),
    );
    let root = BitMapBackend::new(path, (900, 520)).into_drawing_area();
    root.fill(&WHITE).map_err(|x| e(x.to_string()))?;
    let mut b = ChartBuilder::on(&root);
    b.margin(16);
    if text {
        b.caption(title, ("sans-serif", 20))
            .x_label_area_size(36)
            .y_label_area_size(64);
    }
    let mut c = b
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|x| e(x.to_string()))?;
    if text {
        c.configure_mesh()
            .x_desc(x_label)
            .draw()
            .map_err(|x| e(x.to_string()))?;
    }
    let pts = series
        .iter()
        .map(|(name, ys)| (*name, x.iter().copied().zip(ys.iter().copied())));
    draw_lines(&mut c, pts, text, SeriesLabelPosition::UpperRight, &e)?;
    root.present().map_err(|x| e(x.to_string()))?;
    Ok(text)
}

/// Each (name, points) as a line, in [`COLOURS`] order and without its
/// non-finite points; with text, a legend entry each and the legend at
/// `pos`.
fn draw_lines<'a, 'c, 'b: 'c, P: IntoIterator<Item = (f64, f64)>>(
    c: &mut ChartContext<'c, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    lines: impl Iterator<Item = (&'a str, P)>,
    text: bool,
    pos: SeriesLabelPosition,
    e: &impl Fn(String) -> TrainError,
) -> Result<()> {
    for (k, (name, pts)) in lines.enumerate() {
        let col = COLOURS[k % COLOURS.len()];
        let pts = pts
            .into_iter()
            .filter(|(a, b)| a.is_finite() && b.is_finite());
        let s = c
            .draw_series(LineSeries::new(pts, col.stroke_width(2)))
            .map_err(|x| e(x.to_string()))?;
        if text {
            s.label(name).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 16, y)], col.stroke_width(2))
            });
        }
    }
    if text {
        dmat_plot::legend(c, pos).map_err(|x| e(x.to_string()))?;
    }
    Ok(())
}

/// One panel of [`panels`]: its title and its lines, each a name and its
/// (x, y) points.
pub type Panel = (String, Vec<(String, Vec<(f64, f64)>)>);

/// Small multiples, `columns` panels to a row, on the same axes (so panels
/// compare by eye): each panel's lines in the same colour order.
pub fn panels(
    path: &Path,
    x_label: &str,
    y_label: &str,
    panels: &[Panel],
    columns: usize,
) -> Result<bool> {
    let e = err(path);
    let text = dmat_plot::font();
    let points = || {
        panels
            .iter()
            .flat_map(|(_, l)| l.iter().flat_map(|(_, p)| p.iter()))
    };
    let finite = |v: &f64| v.is_finite();
    let (x0, x1) = bounds(points().map(|p| p.0).filter(finite));
    let (y0, y1) = bounds(points().map(|p| p.1).filter(finite));
    let columns = columns.clamp(1, panels.len().max(1));
    let rows = panels.len().div_ceil(columns).max(1);
    let root =
        BitMapBackend::new(path, (360 * columns as u32, 300 * rows as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(|x| e(x.to_string()))?;
    for (area, (title, lines)) in root.split_evenly((rows, columns)).iter().zip(panels) {
        let mut b = ChartBuilder::on(area);
        b.margin(10);
        if text {
            b.caption(title, ("sans-serif", 18))
                .x_label_area_size(32)
                .y_label_area_size(44);
        }
        let mut c = b
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(|x| e(x.to_string()))?;
        if text {
            c.configure_mesh()
                .x_desc(x_label)
                .y_desc(y_label)
                .draw()
                .map_err(|x| e(x.to_string()))?;
        }
        let pts = lines
            .iter()
            .map(|(name, p)| (name.as_str(), p.iter().copied()));
        draw_lines(&mut c, pts, text, SeriesLabelPosition::LowerRight, &e)?;
    }
    root.present().map_err(|x| e(x.to_string()))?;
    Ok(text)
}

/// Figure 5: per step, the mean squared value error with the model and
/// with the one-step TD estimate, each with a ±1 std band.
pub fn value_error_chart(path: &Path, rows: &[ValueErrorRow]) -> Result<()> {
    let e = err(path);
    let text = dmat_plot::font();
    let steps: Vec<f64> = rows.iter().map(|r| r.step as f64).collect();
    let (x0, x1) = bounds(steps.iter().copied());
    let hi = rows
        .iter()
        .flat_map(|r| [r.with_model_mean + r.with_model_std, r.td_mean + r.td_std])
        .filter(|v| v.is_finite());
    let (_, y1) = bounds(hi.chain([0.0]));
    let root = BitMapBackend::new(path, (900, 520)).into_drawing_area();
    root.fill(&WHITE).map_err(|x| e(x.to_string()))?;
    let mut b = ChartBuilder::on(&root);
    b.margin(16);
    if text {
        b.caption(
            "victim: error of V(ŝ_{t+1}), with the dynamics model vs one-step TD",
            ("sans-serif", 18),
        )
        .x_label_area_size(36)
        .y_label_area_size(64);
    }
    let mut c = b
        .build_cartesian_2d(x0..x1, 0.0..y1)
        .map_err(|x| e(x.to_string()))?;
    if text {
        c.configure_mesh()
            .x_desc("time step t")
            .y_desc("squared error")
            .draw()
            .map_err(|x| e(x.to_string()))?;
    }
    type Curve = (&'static str, fn(&ValueErrorRow) -> (f64, f64), RGBColor);
    let curves: [Curve; 2] = [
        (
            "with dynamics model",
            |r| (r.with_model_mean, r.with_model_std),
            COLOURS[1],
        ),
        (
            "without (one-step TD)",
            |r| (r.td_mean, r.td_std),
            COLOURS[0],
        ),
    ];
    for (name, get, col) in curves {
        let upper: Vec<(f64, f64)> = rows
            .iter()
            .map(|r| (r.step as f64, get(r).0 + get(r).1))
            .collect();
        let lower: Vec<(f64, f64)> = rows
            .iter()
            .rev()
            .map(|r| (r.step as f64, (get(r).0 - get(r).1).max(0.0)))
            .collect();
        let band: Vec<(f64, f64)> = upper.into_iter().chain(lower).collect();
        c.draw_series(std::iter::once(Polygon::new(band, col.mix(0.2).filled())))
            .map_err(|x| e(x.to_string()))?;
        let pts: Vec<(f64, f64)> = rows.iter().map(|r| (r.step as f64, get(r).0)).collect();
        let s = c
            .draw_series(LineSeries::new(pts, col.stroke_width(2)))
            .map_err(|x| e(x.to_string()))?;
        if text {
            s.label(name).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 16, y)], col.stroke_width(2))
            });
        }
    }
    if text {
        dmat_plot::legend(&mut c, SeriesLabelPosition::UpperRight).map_err(|x| e(x.to_string()))?;
    }
    root.present().map_err(|x| e(x.to_string()))
}

/// A range holding every value, never empty.
fn bounds(v: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::MAX, f64::MIN);
    for x in v {
        lo = lo.min(x);
        hi = hi.max(x);
    }
    if lo > hi {
        return (0.0, 1.0);
    }
    if hi - lo < 1e-9 {
        return (lo - 0.5, hi + 0.5);
    }
    let pad = 0.05 * (hi - lo);
    (lo - pad, hi + pad)
}

/// `curves.png` in the run folder `out`, from its `log.csv`: each series is
/// (legend, column, factor), plotted against the column `x`.
pub fn log_curves(out: &Path, title: &str, x: &str, series: &[(&str, &str, f64)]) -> Result<()> {
    let cols = read_columns(&out.join("log.csv"))?;
    let get = |k: &str| cols.get(k).cloned().unwrap_or_default();
    let ys: Vec<(&str, Vec<f64>)> = series
        .iter()
        .map(|&(name, col, factor)| (name, get(col).iter().map(|v| v * factor).collect()))
        .collect();
    lines(&out.join("curves.png"), title, x, &get(x), &ys)?;
    Ok(())
}

/// The columns `names` of the run log `log`, refused with what is wrong
/// unless each is there and every row has a number in each: a log of
/// another kind (`kind`, "a hardening run"), or a damaged one.
pub fn log_columns<const N: usize>(
    log: &Path,
    names: [&str; N],
    kind: &str,
) -> Result<[Vec<f64>; N]> {
    let mut cols = read_columns(log)?;
    let invalid = |why: String| TrainError::invalid(log.display().to_string(), why);
    let out = names
        .iter()
        .map(|k| {
            cols.remove(*k)
                .ok_or_else(|| invalid(format!("no column `{k}`: not the log of {kind}")))
        })
        .collect::<Result<Vec<Vec<f64>>>>()?;
    let n = out.first().map_or(0, Vec::len);
    if n == 0 || out.iter().any(|c| c.len() != n) {
        return Err(invalid(
            "no rows, or a row with a missing or unreadable number".into(),
        ));
    }
    Ok(out.try_into().expect("one column per name"))
}

/// A CSV log's numeric columns by header name (rows that do not parse are skipped).
pub fn read_columns(path: &Path) -> Result<std::collections::HashMap<String, Vec<f64>>> {
    let text = std::fs::read_to_string(path).map_err(|e| TrainError::io(path, e))?;
    let mut lines = text.lines();
    let head: Vec<String> = lines
        .next()
        .unwrap_or_default()
        .split(',')
        .map(String::from)
        .collect();
    let mut cols: std::collections::HashMap<String, Vec<f64>> =
        head.iter().map(|h| (h.clone(), Vec::new())).collect();
    for l in lines {
        for (h, v) in head.iter().zip(l.split(',')) {
            if let (Ok(x), Some(c)) = (v.parse::<f64>(), cols.get_mut(h)) {
                c.push(x);
            }
        }
    }
    Ok(cols)
}

/// Each learner's outcome shares in windows of `window` iterations of a
/// self-play log, `(last iteration of the window, [attacker wins,
/// attacker losses, victim wins, victim losses] in % of the window's
/// episodes)`. One iteration's batch is a few dozen episodes, too few to
/// read a win rate from; a window of them is not.
pub fn selfplay_windows(log: &Path, window: usize) -> Result<Vec<(f64, [f64; 4])>> {
    if window == 0 {
        return Err(TrainError::invalid("window", "must be at least 1"));
    }
    let cols = log_columns(
        log,
        [
            "iteration",
            "att_wins",
            "att_losses",
            "att_ties",
            "vic_wins",
            "vic_losses",
            "vic_ties",
        ],
        "a self-play run",
    )?;
    let [it, aw, al, at, vw, vl, vt] = &cols;
    Ok((0..it.len())
        .step_by(window)
        .map(|s| {
            let e = (s + window).min(it.len());
            let sum = |c: &[f64]| c[s..e].iter().sum::<f64>();
            let pct = |k: f64, n: f64| if n > 0.0 { 100.0 * k / n } else { f64::NAN };
            let (na, nv) = (sum(aw) + sum(al) + sum(at), sum(vw) + sum(vl) + sum(vt));
            (
                it[e - 1],
                [
                    pct(sum(aw), na),
                    pct(sum(al), na),
                    pct(sum(vw), nv),
                    pct(sum(vl), nv),
                ],
            )
        })
        .collect())
}

/// `wins.png` in a self-play run folder: each learner's win and loss
/// share per window of [`SELFPLAY_WINDOW`] iterations (ties are the rest),
/// the curve that says whether a recipe is learning to decide episodes.
pub fn selfplay_wins(out: &Path) -> Result<()> {
    let log = out.join("log.csv");
    // A run given no iterations (a start for another) has no rows to draw.
    if !log.exists()
        || read_columns(&log)?
            .get("iteration")
            .is_none_or(|c| c.is_empty())
    {
        return Ok(());
    }
    let w = selfplay_windows(&log, SELFPLAY_WINDOW)?;
    let x: Vec<f64> = w.iter().map(|r| r.0).collect();
    let names = [
        "attacker wins %",
        "attacker losses %",
        "victim wins %",
        "victim losses %",
    ];
    let ys: Vec<(&str, Vec<f64>)> = names
        .iter()
        .enumerate()
        .map(|(k, n)| (*n, w.iter().map(|r| r.1[k]).collect()))
        .collect();
    let title = format!("self-play: each learner's outcomes per {SELFPLAY_WINDOW} iterations");
    lines(&out.join("wins.png"), &title, "iteration", &x, &ys)?;
    Ok(())
}

/// Iterations per window of [`selfplay_wins`].
pub const SELFPLAY_WINDOW: usize = 25;
