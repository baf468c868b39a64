//! Per-dimension histograms of human vs robot action translations, before and after normalisation (the
//! paper's marginal figure), rendered with plotters' bitmap backend into PNG.
//!
//! Layout: a 2 × 3 grid; the top row holds the raw x, y, z (metres, camera frame), the bottom row the
//! normalised values (each embodiment with its own [`Normalizer`]); human in blue, robot in orange, both
//! semi-transparent and scaled to densities so sets of different sizes compare. The image has no text (no
//! font dependencies); [`MarginalPlot`] carries the bin edges and densities for each panel, and the CLI
//! writes it next to the PNG as JSON.

use std::path::Path;

use plotters::prelude::*;
use serde::Serialize;

use crate::error::{DatasetError, Result};
use crate::io_util::write_atomic;
use crate::stats::Normalizer;

/// One panel's histogram data.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Panel {
    /// `"x"`, `"y"` or `"z"`, with `" (normalised)"` on the bottom row.
    pub title: String,
    /// Bin edges (`bins + 1`).
    pub edges: Vec<f64>,
    /// Human densities per bin.
    pub human: Vec<f64>,
    /// Robot densities per bin.
    pub robot: Vec<f64>,
}

/// The data behind a marginal plot.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct MarginalPlot {
    /// Six panels: raw x, y, z then normalised x, y, z.
    pub panels: Vec<Panel>,
}

fn histogram(values: &[f64], lo: f64, hi: f64, bins: usize) -> Vec<f64> {
    let mut counts = vec![0.0; bins];
    let width = (hi - lo) / bins as f64;
    for &v in values {
        if v.is_finite() && v >= lo && v <= hi {
            let b = (((v - lo) / width) as usize).min(bins - 1);
            counts[b] += 1.0;
        }
    }
    let total = values.len().max(1) as f64;
    counts.iter().map(|c| c / total / width).collect()
}

fn panel(title: &str, human: &[f64], robot: &[f64], bins: usize) -> Panel {
    let (mut lo, mut hi) = human
        .iter()
        .chain(robot)
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| (lo.min(v), hi.max(v)));
    if !lo.is_finite() {
        (lo, hi) = (-1.0, 1.0);
    }
    if hi - lo < 1e-9 {
        lo -= 0.5;
        hi += 0.5;
    }
    let edges = (0..=bins).map(|i| lo + (hi - lo) * i as f64 / bins as f64).collect();
    Panel { title: title.into(), edges, human: histogram(human, lo, hi, bins), robot: histogram(robot, lo, hi, bins) }
}

fn column(actions: &[f64], dim: usize, d: usize) -> Vec<f64> {
    actions.chunks_exact(dim).map(|a| a[d]).collect()
}

fn normalised(actions: &[f64], dim: usize, norm: &Normalizer) -> Vec<f64> {
    let mut out = actions.to_vec();
    for a in out.chunks_exact_mut(dim) {
        norm.normalize(a);
    }
    out
}

/// Computes the six panels from flat human and robot action arrays (`dim` values each; the first three are
/// the translation).
pub fn marginals(
    human: &[f64],
    robot: &[f64],
    dim: usize,
    human_norm: &Normalizer,
    robot_norm: &Normalizer,
    bins: usize,
) -> Result<MarginalPlot> {
    if dim < 3 || bins == 0 || !human.len().is_multiple_of(dim) || !robot.len().is_multiple_of(dim) {
        return Err(DatasetError::InvalidInput(format!(
            "marginals need ≥3-d actions and bins; got dim {dim}, bins {bins}"
        )));
    }
    let hn = normalised(human, dim, human_norm);
    let rn = normalised(robot, dim, robot_norm);
    let mut panels = Vec::new();
    for (name, h, r) in [("", human, robot), (" (normalised)", hn.as_slice(), rn.as_slice())] {
        for (d, axis) in ["x", "y", "z"].iter().enumerate() {
            panels.push(panel(&format!("{axis}{name}"), &column(h, dim, d), &column(r, dim, d), bins));
        }
    }
    Ok(MarginalPlot { panels })
}

fn draw_err<E: std::fmt::Debug>(e: E) -> DatasetError {
    DatasetError::Image { source_name: "marginal plot".into(), message: format!("{e:?}") }
}

/// Renders the panels to RGB8 pixels (`width × height`).
pub fn render(plot: &MarginalPlot, width: u32, height: u32) -> Result<image::RgbImage> {
    if width < 60 || height < 40 {
        return Err(DatasetError::InvalidInput("plot too small".into()));
    }
    let mut buf = vec![0u8; (width * height * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let areas = root.split_evenly((2, 3));
        let human_colour = RGBColor(31, 119, 180).mix(0.55);
        let robot_colour = RGBColor(255, 127, 14).mix(0.55);
        for (area, p) in areas.iter().zip(&plot.panels) {
            let lo = p.edges.first().copied().unwrap_or(0.0);
            let hi = p.edges.last().copied().unwrap_or(1.0);
            let top = p.human.iter().chain(&p.robot).copied().fold(0.0, f64::max).max(1e-12) * 1.05;
            let mut chart = ChartBuilder::on(area).margin(8).build_cartesian_2d(lo..hi, 0.0..top).map_err(draw_err)?;
            chart.plotting_area().fill(&RGBColor(248, 248, 248)).map_err(draw_err)?;
            for (dens, colour) in [(&p.human, human_colour), (&p.robot, robot_colour)] {
                chart
                    .draw_series(
                        dens.iter()
                            .enumerate()
                            .filter(|(_, d)| **d > 0.0)
                            .map(|(i, d)| Rectangle::new([(p.edges[i], 0.0), (p.edges[i + 1], *d)], colour.filled())),
                    )
                    .map_err(draw_err)?;
            }
            if lo < 0.0 && hi > 0.0 {
                chart
                    .draw_series(std::iter::once(PathElement::new(vec![(0.0, 0.0), (0.0, top)], BLACK)))
                    .map_err(draw_err)?;
            }
            chart
                .draw_series(std::iter::once(Rectangle::new([(lo, 0.0), (hi, top)], BLACK.stroke_width(1))))
                .map_err(draw_err)?;
        }
        root.present().map_err(draw_err)?;
    }
    image::RgbImage::from_raw(width, height, buf).ok_or_else(|| draw_err("buffer size"))
}

/// Renders and writes the PNG atomically.
pub fn save_png(plot: &MarginalPlot, path: &Path, width: u32, height: u32) -> Result<()> {
    let img = render(plot, width, height)?;
    write_atomic(path, &crate::image::encode_png(&img)?)
}
