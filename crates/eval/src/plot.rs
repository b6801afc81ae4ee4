//! PNG plots of the evaluations: sweep heatmaps, and success rate and tracking
//! error against speed for the track (the paper's figures). Font handling is
//! loco-train's (one place).

use std::path::Path;

use loco_train::plot::ensure_font;
use plotters::prelude::*;

use crate::metrics::SpeedSummary;
use crate::sweep::SweepResult;

fn e(x: impl std::fmt::Display) -> String {
    x.to_string()
}

/// White (0 error) to dark red (>= `cap`).
fn heat(v: f64, cap: f64) -> RGBColor {
    let u = (v / cap).clamp(0.0, 1.0);
    let lerp = |a: f64, b: f64| (a + (b - a) * u) as u8;
    RGBColor(lerp(250.0, 140.0), lerp(250.0, 10.0), lerp(245.0, 20.0))
}

/// Heatmap of the mean tracking error (linear and angular averaged) over the
/// command grid, the commands tracked on both axes under the smaller delta outlined.
pub fn sweep_heatmap(r: &SweepResult, out: &Path) -> Result<(), String> {
    ensure_font()?;
    let root = BitMapBackend::new(out, (720, 640)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let grid = r.config.grid();
    let h = if grid.len() > 1 { 0.5 * (grid[1] - grid[0]) } else { 0.5 };
    let lim = r.config.limit + h;
    let s = &r.shares[0];
    let mut c = ChartBuilder::on(&root)
        .caption(
            format!(
                "{} on {}: mean |error|, white 0 to red 2+ (tracked < {}: {:.1}%, < {}: {:.1}%)",
                r.policy,
                r.config.terrain.name(),
                s.delta,
                100.0 * s.tracked,
                r.shares[1].delta,
                100.0 * r.shares[1].tracked
            ),
            ("sans-serif", 16),
        )
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(-lim..lim, -lim..lim)
        .map_err(e)?;
    c.configure_mesh().x_desc("vx command (m/s)").y_desc("wz command (rad/s)").disable_mesh().draw().map_err(e)?;
    c.draw_series(r.commands.iter().map(|cmd| {
        let v = 0.5 * (cmd.err_lin + cmd.err_ang);
        Rectangle::new([(cmd.vx - h, cmd.wz - h), (cmd.vx + h, cmd.wz + h)], heat(v, 2.0).filled())
    }))
    .map_err(e)?;
    c.draw_series(
        r.commands
            .iter()
            .filter(|cmd| cmd.err_lin < s.delta && cmd.err_ang < s.delta)
            .map(|cmd| Rectangle::new([(cmd.vx - h * 0.9, cmd.wz - h * 0.9), (cmd.vx + h * 0.9, cmd.wz + h * 0.9)], BLUE.stroke_width(1))),
    )
    .map_err(e)?;
    root.present().map_err(e)
}

/// One line per controller: `(label, per-speed summaries)`.
pub type Curves<'a> = [(&'a str, &'a [SpeedSummary])];

const PALETTE: [RGBColor; 4] = [RGBColor(30, 100, 200), RGBColor(220, 80, 30), RGBColor(40, 160, 70), RGBColor(120, 60, 160)];

fn speed_range(curves: &Curves) -> (f64, f64) {
    let vs = curves.iter().flat_map(|(_, s)| s.iter().map(|x| x.vx_cmd));
    let (lo, hi) = vs.fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v), b.max(v)));
    if lo > hi {
        (0.0, 1.0)
    } else {
        (lo - 0.25, hi + 0.25)
    }
}

/// Success rate (%) against commanded speed (the paper's success figure).
pub fn success_vs_speed(curves: &Curves, title: &str, out: &Path) -> Result<(), String> {
    ensure_font()?;
    let root = BitMapBackend::new(out, (720, 480)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let (x0, x1) = speed_range(curves);
    let mut c = ChartBuilder::on(&root)
        .caption(format!("{title}: success rate"), ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(x0..x1, 0.0..105.0)
        .map_err(e)?;
    c.configure_mesh().x_desc("commanded vx (m/s)").y_desc("success (%)").draw().map_err(e)?;
    for (i, (label, s)) in curves.iter().enumerate() {
        let col = PALETTE[i % PALETTE.len()];
        let pts: Vec<(f64, f64)> = s.iter().map(|x| (x.vx_cmd, 100.0 * x.success_rate)).collect();
        c.draw_series(LineSeries::new(pts.clone(), col.stroke_width(2)))
            .map_err(e)?
            .label(*label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], col.stroke_width(2)));
        c.draw_series(pts.into_iter().map(|p| Circle::new(p, 4, col.filled()))).map_err(e)?;
    }
    c.configure_series_labels().border_style(BLACK).background_style(WHITE).draw().map_err(e)?;
    root.present().map_err(e)
}

/// Mean tracking error with +- one standard deviation against commanded speed.
pub fn error_vs_speed(curves: &Curves, title: &str, out: &Path) -> Result<(), String> {
    ensure_font()?;
    let root = BitMapBackend::new(out, (720, 480)).into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let (x0, x1) = speed_range(curves);
    let ymax = curves.iter().flat_map(|(_, s)| s.iter().map(|x| x.tracking_error_mean + x.tracking_error_std)).fold(0.1, f64::max);
    let mut c = ChartBuilder::on(&root)
        .caption(format!("{title}: tracking error"), ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(x0..x1, 0.0..ymax * 1.1)
        .map_err(e)?;
    c.configure_mesh().x_desc("commanded vx (m/s)").y_desc("mean |vx error| (m/s)").draw().map_err(e)?;
    for (i, (label, s)) in curves.iter().enumerate() {
        let col = PALETTE[i % PALETTE.len()];
        // Offset the controllers a little so error bars do not overlap.
        let dx = 0.04 * i as f64;
        let pts: Vec<(f64, f64)> = s.iter().map(|x| (x.vx_cmd + dx, x.tracking_error_mean)).collect();
        c.draw_series(LineSeries::new(pts, col.stroke_width(2)))
            .map_err(e)?
            .label(*label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], col.stroke_width(2)));
        c.draw_series(s.iter().map(|x| {
            let m = x.tracking_error_mean;
            ErrorBar::new_vertical(x.vx_cmd + dx, (m - x.tracking_error_std).max(0.0), m, m + x.tracking_error_std, col.filled(), 8)
        }))
        .map_err(e)?;
    }
    c.configure_series_labels().border_style(BLACK).background_style(WHITE).draw().map_err(e)?;
    root.present().map_err(e)
}
