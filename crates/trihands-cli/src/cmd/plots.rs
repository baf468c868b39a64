//! The report's plots: real axes, ticks, titles and legends, drawn by plotters on a bitmap with a bundled
//! font (DejaVu Sans, `assets/`), so no system font package is needed.

use std::path::Path;
use std::sync::Once;

use anyhow::{Result, anyhow};
use image::RgbImage;
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};
use trihands_sim::rollout::SuccessTable;

const FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");

fn register() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The bundled font parses; a failure would only leave plots without text.
        let _ = register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// Colours of the series, in order.
const PALETTE: [RGBColor; 6] = [
    RGBColor(200, 30, 30),
    RGBColor(240, 150, 20),
    RGBColor(30, 90, 200),
    RGBColor(40, 150, 60),
    RGBColor(130, 60, 170),
    RGBColor(90, 90, 90),
];

/// The colour of series `i`.
pub fn colour(i: usize) -> RGBColor {
    PALETTE[i % PALETTE.len()]
}

fn plot_err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow!("drawing a plot: {e:?}")
}

/// Renders into an RGB buffer of `w × h` and writes it as a PNG (atomically).
fn render(
    path: &Path,
    (w, h): (u32, u32),
    draw: impl FnOnce(&DrawingArea<BitMapBackend, plotters::coord::Shift>) -> Result<()>,
) -> Result<()> {
    register();
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        draw(&root)?;
        root.present().map_err(plot_err)?;
    }
    let img = RgbImage::from_raw(w, h, buf).ok_or_else(|| anyhow!("plot buffer has the wrong size"))?;
    crate::cmd::world::save_png(&img, path)
}

/// One line of a line plot.
pub struct Series {
    /// Legend label.
    pub label: String,
    /// `(x, y)` points.
    pub points: Vec<(f64, f64)>,
    /// Colour index (see [`colour`]).
    pub colour: usize,
}

/// A line plot with a logarithmic y axis (values ≤ 0 are skipped), e.g. loss curves.
pub fn log_lines(path: &Path, title: &str, x_label: &str, y_label: &str, series: &[Series]) -> Result<()> {
    let (mut x0, mut x1, mut y0, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    let finite = |&&(x, y): &&(f64, f64)| x.is_finite() && y.is_finite() && y > 0.0;
    for &(x, y) in series.iter().flat_map(|s| s.points.iter()).filter(finite) {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if !x0.is_finite() {
        return Err(anyhow!("{title}: nothing to plot"));
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    if y1 <= y0 {
        y1 = 2.0 * y0;
    }
    render(path, (900, 480), |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(44)
            .y_label_area_size(70)
            .build_cartesian_2d(x0..x1, (y0 * 0.9..y1 * 1.1).log_scale())
            .map_err(plot_err)?;
        chart
            .configure_mesh()
            .x_desc(x_label)
            .y_desc(y_label)
            .label_style(("sans-serif", 14))
            .x_label_formatter(&|v| format!("{v:.0}"))
            .y_labels(6)
            .y_label_formatter(&|v| format!("{v:.3}"))
            .draw()
            .map_err(plot_err)?;
        for s in series {
            let c = colour(s.colour);
            let p = s.points.iter().filter(finite).copied();
            chart
                .draw_series(LineSeries::new(p, ShapeStyle::from(&c).stroke_width(2)))
                .map_err(plot_err)?
                .label(&s.label)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], ShapeStyle::from(&c).stroke_width(3))
                });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()
            .map_err(plot_err)?;
        Ok(())
    })
}

/// A moving average over `window` points (keeps noisy per-step losses readable).
pub fn smooth(values: &[(f64, f64)], window: usize) -> Vec<(f64, f64)> {
    (0..values.len())
        .map(|i| {
            let win = &values[i.saturating_sub(window.saturating_sub(1))..=i];
            (values[i].0, win.iter().map(|v| v.1).sum::<f64>() / win.len() as f64)
        })
        .collect()
}

/// Success rate per (environment split, task) and policy, bars with 95 % Clopper–Pearson whiskers.
pub fn success_bars(path: &Path, table: &SuccessTable) -> Result<()> {
    let mut groups: Vec<String> = Vec::new();
    let mut policies: Vec<String> = Vec::new();
    // (group index, policy index, rate, lower, upper)
    let mut bars = Vec::new();
    for split in &table.splits {
        for (t, task) in split.tasks.iter().enumerate() {
            let g = groups.len();
            groups.push(format!("{} / {task}", split.environment));
            for row in &split.rows {
                let p = match policies.iter().position(|n| *n == row.policy) {
                    Some(p) => p,
                    None => {
                        policies.push(row.policy.clone());
                        policies.len() - 1
                    }
                };
                if let Some(Some(st)) = row.tasks.get(t) {
                    bars.push((g, p, st.rate, st.clopper_pearson.lower, st.clopper_pearson.upper));
                }
            }
        }
    }
    if groups.is_empty() {
        return Err(anyhow!("no rollouts to plot"));
    }
    let np = policies.len().max(1) as f64;
    let labels = groups.clone();
    render(path, (900, 480), |root| {
        let mut chart = ChartBuilder::on(root)
            .caption("Closed-loop success (95% Clopper–Pearson intervals)", ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(44)
            .y_label_area_size(60)
            .build_cartesian_2d(0f64..groups.len() as f64, 0f64..1.05)
            .map_err(plot_err)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(groups.len() * 2 + 1)
            .x_label_formatter(&|x| {
                let i = x.floor() as usize;
                if (x - i as f64 - 0.5).abs() < 0.26 {
                    labels.get(i).cloned().unwrap_or_default()
                } else {
                    String::new()
                }
            })
            .y_desc("success rate")
            .x_desc("environments / task")
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(plot_err)?;
        for (p, name) in policies.iter().enumerate() {
            let c = colour(p);
            let width = 0.8 / np;
            let mine: Vec<_> = bars.iter().filter(|b| b.1 == p).collect();
            chart
                .draw_series(mine.iter().map(|&&(g, _, rate, _, _)| {
                    let x = g as f64 + 0.1 + p as f64 * width;
                    Rectangle::new([(x, 0.0), (x + width * 0.9, rate)], c.filled())
                }))
                .map_err(plot_err)?
                .label(name)
                .legend(move |(x, y)| Rectangle::new([(x, y - 6), (x + 14, y + 6)], c.filled()));
            chart
                .draw_series(mine.iter().map(|&&(g, _, _, lo, hi)| {
                    let x = g as f64 + 0.1 + p as f64 * width + width * 0.45;
                    PathElement::new(vec![(x, lo), (x, hi)], ShapeStyle::from(&BLACK).stroke_width(2))
                }))
                .map_err(plot_err)?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()
            .map_err(plot_err)?;
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_plot_has_text_and_every_series() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("loss.png");
        let s = |label: &str, c: usize, k: f64| Series {
            label: label.into(),
            points: (1..100).map(|i| (i as f64, k / i as f64)).collect(),
            colour: c,
        };
        log_lines(&path, "loss", "step", "loss", &[s("a", 0, 1.0), s("b", 2, 2.0)]).unwrap();
        let img = image::open(&path).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (900, 480));
        let has = |c: RGBColor| img.pixels().any(|p| p.0 == [c.0, c.1, c.2]);
        assert!(has(colour(0)) && has(colour(2)), "both series are drawn");
        // Text (title, ticks, legend) leaves dark anti-aliased pixels besides the black axes.
        let dark = img.pixels().filter(|p| p.0.iter().all(|&v| v < 120)).count();
        assert!(dark > 500, "{dark} dark pixels: no axes or text");
        assert!(log_lines(&path, "empty", "x", "y", &[]).is_err());
    }
}
