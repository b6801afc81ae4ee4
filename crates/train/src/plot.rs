//! PNG plots of a training run: the return curve and the unlocked curriculum grid.
//! Text is drawn with a system TrueType font (DejaVu Sans, present on Debian);
//! without one the plots are skipped with a warning, never the training.

use std::path::Path;
use std::sync::OnceLock;

use plotters::prelude::*;

use crate::curriculum::GridCurriculum;

const FONT_PATHS: &[&str] =
    &["/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf", "/usr/share/fonts/TTF/DejaVuSans.ttf", "/usr/share/fonts/dejavu/DejaVuSans.ttf"];

static FONT: OnceLock<bool> = OnceLock::new();

/// Register the plot font once per process (loco-eval draws with it too).
pub fn ensure_font() -> Result<(), String> {
    let ok = *FONT.get_or_init(|| {
        FONT_PATHS.iter().any(|p| match std::fs::read(p) {
            // register_font wants 'static bytes: the font is loaded once per process.
            Ok(bytes) => plotters::style::register_font("sans-serif", FontStyle::Normal, Box::leak(bytes.into_boxed_slice())).is_ok(),
            Err(_) => false,
        })
    });
    if ok {
        Ok(())
    } else {
        Err(format!("no TrueType font found (looked in {FONT_PATHS:?})"))
    }
}

/// One point of the return curve.
pub struct ReturnPoint {
    pub iteration: f64,
    pub mean_return: f64,
    pub mean_episode_s: f64,
}

/// Read (iteration, mean_return, mean_episode_s) from a `train_log.csv`.
pub fn read_return_curve(csv: &Path) -> Result<Vec<ReturnPoint>, String> {
    let text = std::fs::read_to_string(csv).map_err(|e| format!("{}: {e}", csv.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().ok_or("empty log")?.split(',').collect();
    let col = |n: &str| header.iter().position(|h| *h == n).ok_or(format!("log has no column {n}"));
    let (ci, cr, ce) = (col("iteration")?, col("mean_return")?, col("mean_episode_s")?);
    Ok(lines
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            Some(ReturnPoint {
                iteration: f.get(ci)?.parse().ok()?,
                mean_return: f.get(cr)?.parse().ok()?,
                mean_episode_s: f.get(ce)?.parse().ok()?,
            })
        })
        .collect())
}

pub fn plot_return_curve(points: &[ReturnPoint], title: &str, out: &Path) -> Result<(), String> {
    ensure_font()?;
    let e = |e: &dyn std::fmt::Display| e.to_string();
    let root = BitMapBackend::new(out, (900, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|x| e(&x))?;
    let (top, bottom) = root.split_vertically(330);
    let max_it = points.iter().map(|p| p.iteration).fold(1.0, f64::max);
    let (rmin, rmax) = points.iter().fold((0.0f64, 0.1f64), |(a, b), p| (a.min(p.mean_return), b.max(p.mean_return)));
    let mut c = ChartBuilder::on(&top)
        .caption(format!("{title}: mean episode return"), ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..max_it, rmin..rmax * 1.05)
        .map_err(|x| e(&x))?;
    c.configure_mesh().y_desc("return").draw().map_err(|x| e(&x))?;
    c.draw_series(LineSeries::new(points.iter().map(|p| (p.iteration, p.mean_return)), &BLUE)).map_err(|x| e(&x))?;
    let lmax = points.iter().map(|p| p.mean_episode_s).fold(1.0, f64::max);
    let mut c = ChartBuilder::on(&bottom)
        .caption("mean episode length (s)", ("sans-serif", 16))
        .margin(10)
        .x_label_area_size(35)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..max_it, 0.0..lmax * 1.05)
        .map_err(|x| e(&x))?;
    c.configure_mesh().x_desc("iteration").y_desc("s").draw().map_err(|x| e(&x))?;
    c.draw_series(LineSeries::new(points.iter().map(|p| (p.iteration, p.mean_episode_s)), &RED)).map_err(|x| e(&x))?;
    root.present().map_err(|x| e(&x))
}

pub fn plot_curriculum(grid: &GridCurriculum, title: &str, out: &Path) -> Result<(), String> {
    ensure_font()?;
    let e = |e: &dyn std::fmt::Display| e.to_string();
    let root = BitMapBackend::new(out, (640, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|x| e(&x))?;
    let h = grid.spacing() / 2.0;
    let lim = grid.limit + h;
    let mut c = ChartBuilder::on(&root)
        .caption(format!("{title}: unlocked commands ({} of {} cells)", grid.unlocked_count(), grid.unlocked.len()), ("sans-serif", 18))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(-lim..lim, -lim..lim)
        .map_err(|x| e(&x))?;
    c.configure_mesh().x_desc("vx command (m/s)").y_desc("wz command (rad/s)").disable_mesh().draw().map_err(|x| e(&x))?;
    let cells = (0..grid.cells).flat_map(|i| (0..grid.cells).map(move |j| (i, j)));
    c.draw_series(cells.map(|(i, j)| {
        let (x, y) = (grid.centre(i), grid.centre(j));
        let color = if grid.is_unlocked(i, j) { RGBColor(30, 120, 200).filled() } else { RGBColor(235, 235, 235).filled() };
        Rectangle::new([(x - h * 0.95, y - h * 0.95), (x + h * 0.95, y + h * 0.95)], color)
    }))
    .map_err(|x| e(&x))?;
    root.present().map_err(|x| e(&x))
}
