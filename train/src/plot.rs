//! The training curve as a PNG (plotters, bitmap backend): the loss per iteration (log scale)
//! and, where the run validated, the validation MACE in pixels, from a run's `metrics.jsonl`.
//! Text uses the bundled DejaVu Sans (assets/fonts, its licence beside it).

use crate::error::{Error, Result};
use plotters::prelude::*;
use std::path::Path;

static FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");

fn register() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// (iteration, loss) and (iteration, val MACE) series of a metrics log.
pub fn read_metrics(path: &Path) -> Result<(Vec<(f64, f64)>, Vec<(f64, f64)>)> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let (mut loss, mut val) = (Vec::new(), Vec::new());
    for (n, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let v: serde_json::Value = serde_json::from_str(line)
            .map_err(|e| Error::Dataset { path: path.into(), detail: format!("line {}: {e}", n + 1) })?;
        let it = v["iteration"]
            .as_f64()
            .ok_or_else(|| Error::Dataset { path: path.into(), detail: format!("line {}: no iteration", n + 1) })?;
        if let Some(l) = v["loss"].as_f64().filter(|l| l.is_finite() && *l > 0.0) {
            loss.push((it, l));
        }
        if let Some(m) = v["val_mace"].as_f64().filter(|m| m.is_finite()) {
            val.push((it, m));
        }
    }
    Ok((loss, val))
}

/// Draws the curve of `metrics` into `out` (PNG, 1000 x 700).
pub fn plot_training_curve(metrics: &Path, out: &Path, title: &str) -> Result<()> {
    register();
    let (loss, val) = read_metrics(metrics)?;
    if loss.is_empty() {
        return Err(Error::Dataset { path: metrics.into(), detail: "no iterations logged yet".into() });
    }
    let draw = || -> std::result::Result<(), Box<dyn std::error::Error>> {
        let root = BitMapBackend::new(out, (1000, 700)).into_drawing_area();
        root.fill(&WHITE)?;
        let (top, bottom) = if val.is_empty() {
            (root.clone(), None)
        } else {
            let (a, b) = root.split_vertically(380);
            (a, Some(b))
        };
        let x_max = loss.last().map(|p| p.0).unwrap_or(1.0).max(1.0);
        let (lo, hi) = loss.iter().fold((f64::INFINITY, 0.0f64), |(a, b), p| (a.min(p.1), b.max(p.1)));
        let mut chart = ChartBuilder::on(&top)
            .caption(title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(70)
            .build_cartesian_2d(0.0..x_max, (lo * 0.9..hi * 1.1).log_scale())?;
        chart.configure_mesh().x_desc("iteration").y_desc("training loss").label_style(("sans-serif", 14)).draw()?;
        chart.draw_series(LineSeries::new(loss.iter().copied(), &BLUE))?;
        if let Some(bottom) = bottom {
            let vmax = val.iter().fold(0.0f64, |a, p| a.max(p.1)) * 1.1;
            let mut chart = ChartBuilder::on(&bottom)
                .margin(12)
                .x_label_area_size(36)
                .y_label_area_size(70)
                .build_cartesian_2d(0.0..x_max, 0.0..vmax.max(1e-6))?;
            chart
                .configure_mesh()
                .x_desc("iteration")
                .y_desc("validation MACE (px)")
                .label_style(("sans-serif", 14))
                .draw()?;
            chart.draw_series(LineSeries::new(val.iter().copied(), &RED))?;
            chart.draw_series(val.iter().map(|&p| Circle::new(p, 3, RED.filled())))?;
        }
        root.present()?;
        Ok(())
    };
    draw().map_err(|e| Error::Config(format!("{}: cannot draw the training curve: {e}", out.display())))
}
