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

/// A series of (iteration, value) points.
pub type Series = Vec<(f64, f64)>;

/// (iteration, loss) and (iteration, val MACE) series of a metrics log.
pub fn read_metrics(path: &Path) -> Result<(Series, Series)> {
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

/// The paper's figures (DeTone et al. 2016, Fig. 7), MACE in pixels, for the bar chart.
pub const PAPER_MACE: [(&str, f64); 4] =
    [("regression", 9.2), ("orb", 11.7), ("classification", 24.1), ("identity", 49.1)];

/// `name` in at most `budget` characters: whole when it fits, else its start and end around
/// "..." (a cascade's stages are at its end), so that neighbouring labels never overlap. The
/// dots are ASCII: the chart's font has them.
pub fn fit_label(name: &str, budget: usize) -> String {
    let chars: Vec<char> = name.chars().collect();
    if chars.len() <= budget || budget < 6 {
        return name.to_string();
    }
    let keep = budget - 3;
    let (head, tail) = (keep - keep / 2, keep / 2);
    let mut out: String = chars[..head].iter().collect();
    out.push_str("...");
    out.extend(&chars[chars.len() - tail..]);
    out
}

/// One bar of [`plot_mace_bars`]: the method's name, its MACE, and the row of the paper's
/// figure it compares with (`regression`, `orb`, `classification`, `identity`; `Score::paper_row`).
pub type Bar = (String, f64, Option<&'static str>);

/// The paper's comparison figure: one bar per method (ours, blue) beside the paper's figure for
/// the same method where it has one (grey), MACE in pixels, into `out` (PNG, 900 x 560).
pub fn plot_mace_bars(methods: &[Bar], out: &Path, title: &str) -> Result<()> {
    register();
    if methods.is_empty() || methods.iter().any(|(_, m, _)| !m.is_finite()) {
        return Err(Error::Config(format!("{}: nothing finite to plot ({methods:?})", out.display())));
    }
    let paper = |row: Option<&str>| row.and_then(|r| PAPER_MACE.iter().find(|(n, _)| *n == r)).map(|(_, v)| *v);
    let draw = || -> std::result::Result<(), Box<dyn std::error::Error>> {
        let root = BitMapBackend::new(out, (900, 560)).into_drawing_area();
        root.fill(&WHITE)?;
        let ymax = methods.iter().map(|(_, m, r)| m.max(paper(*r).unwrap_or(0.0))).fold(0.0f64, f64::max) * 1.15;
        let n = methods.len();
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 22))
            .margin(16)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..n as f64, 0.0..ymax.max(1.0))?;
        // About 8 px per character at the labels' size, over the ~800 px of the plot.
        let budget = (800 / n / 8).max(6);
        let names: Vec<String> = methods.iter().map(|(n, _, _)| fit_label(n, budget)).collect();
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(n * 2 + 1)
            .x_label_formatter(&|x| {
                let i = x.floor() as usize;
                if (x - i as f64 - 0.5).abs() < 0.01 && i < names.len() {
                    names[i].clone()
                } else {
                    String::new()
                }
            })
            .y_desc("Mean Average Corner Error (px)")
            .label_style(("sans-serif", 15))
            .draw()?;
        for (i, (_, mace, row)) in methods.iter().enumerate() {
            let x = i as f64;
            let ours_blue = RGBColor(52, 101, 164);
            chart.draw_series(std::iter::once(Rectangle::new(
                [(x + 0.12, 0.0), (x + 0.48, *mace)],
                ours_blue.filled(),
            )))?;
            chart.draw_series(std::iter::once(Text::new(
                format!("{mace:.1}"),
                (x + 0.17, *mace + ymax * 0.045),
                ("sans-serif", 15),
            )))?;
            if let Some(p) = paper(*row) {
                let grey = RGBColor(170, 170, 170);
                chart.draw_series(std::iter::once(Rectangle::new([(x + 0.52, 0.0), (x + 0.88, p)], grey.filled())))?;
                chart.draw_series(std::iter::once(Text::new(
                    format!("{p:.1}"),
                    (x + 0.57, p + ymax * 0.045),
                    ("sans-serif", 15),
                )))?;
            }
        }
        root.draw(&Text::new("blue: homnet (this run)   grey: the paper", (90, 50), ("sans-serif", 15)))?;
        root.present()?;
        Ok(())
    };
    draw().map_err(|e| Error::Config(format!("{}: cannot draw the bar chart: {e}", out.display())))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn long_labels_are_cut_around_an_ellipsis_and_short_ones_kept() {
        assert_eq!(fit_label("orb", 12), "orb");
        assert_eq!(fit_label("compact-regression", 18), "compact-regression");
        let cut = fit_label("compact-regression.int8+stage2+stage3", 12);
        assert_eq!(cut.chars().count(), 12, "{cut}");
        assert!(cut.starts_with("compa") && cut.ends_with("ge3") && cut.contains("..."), "{cut}");
        // Nine methods on the chart: each label within its ninth of the width.
        let budget = 800 / 9 / 8;
        assert!(fit_label(&"x".repeat(40), budget).chars().count() <= budget);
    }

    #[test]
    fn a_chart_of_many_long_names_is_drawn() {
        let dir = tempfile::tempdir().unwrap();
        let methods: Vec<Bar> = (0..9)
            .map(|i| (format!("compact-regression.int8+stage2+stage3-{i}"), 3.0 + i as f64, Some("regression")))
            .collect();
        let out = dir.path().join("bars.png");
        plot_mace_bars(&methods, &out, "many").unwrap();
        assert!(std::fs::metadata(&out).unwrap().len() > 1000);
    }
}
