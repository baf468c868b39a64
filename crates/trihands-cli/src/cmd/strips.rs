//! Example episodes for the report: the first, middle and last policy calls of an episode, each ego frame
//! with the chunk the policy predicted from it drawn in (executed steps solid, the rest thin).

use anyhow::{Result, bail};
use image::RgbImage;
use nalgebra::Vector2;
use trihands_geometry::CameraModel;
use trihands_robot::ActionStep;
use trihands_sim::overlay::{draw_point, draw_thick_line, upscale_nearest};
use trihands_sim::robot::{Controller, EpisodeConfig, RobotObservation, RobotRig, run_episode};
use trihands_sim::task::{EnvSpec, TaskWorld};

/// Upscaling of the 32² ego frames in the strips.
const ZOOM: u32 = 8;
/// Gap between frames (px).
const GAP: u32 = 6;

/// Wraps a controller and keeps every chunk it returned with the observation it was computed from.
pub struct ChunkRecorder<'a> {
    inner: &'a mut dyn Controller,
    /// `(observation, predicted chunk)` per policy call.
    pub calls: Vec<(RobotObservation, Vec<ActionStep>)>,
}

impl<'a> ChunkRecorder<'a> {
    /// Records what `inner` does.
    pub fn new(inner: &'a mut dyn Controller) -> Self {
        Self { inner, calls: Vec::new() }
    }
}

impl Controller for ChunkRecorder<'_> {
    fn reset(&mut self, world: &TaskWorld, rig: &RobotRig) -> trihands_sim::Result<()> {
        self.calls.clear();
        self.inner.reset(world, rig)
    }

    fn act(&mut self, obs: &RobotObservation) -> trihands_sim::Result<Option<Vec<ActionStep>>> {
        let chunk = self.inner.act(obs)?;
        if let Some(c) = &chunk {
            self.calls.push((obs.clone(), c.clone()));
        }
        Ok(chunk)
    }
}

/// Runs one episode with `controller` and returns its strip (see [`strip`]) and whether it succeeded.
pub fn record_strip(
    rig: &RobotRig,
    spec: EnvSpec,
    controller: &mut dyn Controller,
    cfg: &EpisodeConfig,
) -> Result<(RgbImage, bool)> {
    let mut rec = ChunkRecorder::new(controller);
    let outcome = run_episode(rig, spec, &mut rec, cfg)?;
    Ok((strip(rig, &rec.calls, cfg.execute_steps)?, outcome.success))
}

/// The first, middle and last calls side by side: each ego frame upscaled, the predicted TCP path
/// projected into it (green → red over the chunk; the first `executed` steps thick), the measured TCP as
/// a white dot.
pub fn strip(rig: &RobotRig, calls: &[(RobotObservation, Vec<ActionStep>)], executed: usize) -> Result<RgbImage> {
    let Some(first) = calls.first() else { bail!("the episode made no policy call") };
    let picks = [0, calls.len() / 2, calls.len() - 1];
    let (w, h) = (first.0.ego.width() * ZOOM, first.0.ego.height() * ZOOM);
    let mut out = RgbImage::from_pixel(3 * w + 2 * GAP, h, image::Rgb([255, 255, 255]));
    let to_px = |p: Vector2<f64>| p * f64::from(ZOOM) + Vector2::repeat(0.5 * f64::from(ZOOM) - 0.5);
    for (slot, &i) in picks.iter().enumerate() {
        let (obs, chunk) = &calls[i];
        let mut frame = upscale_nearest(&obs.ego, ZOOM)?;
        let pts: Vec<Option<Vector2<f64>>> =
            chunk.iter().map(|s| rig.ego.project(&s.camera_from_tcp.translation.vector).map(to_px)).collect();
        let n = pts.len().max(2) as f64;
        for (k, pair) in pts.windows(2).enumerate() {
            if let (Some(a), Some(b)) = (pair[0], pair[1]) {
                let t = k as f64 / (n - 1.0);
                let colour = [(255.0 * t) as u8, (255.0 * (1.0 - t)) as u8, 40];
                draw_thick_line(&mut frame, a, b, if k < executed { 3.0 } else { 1.0 }, colour);
            }
        }
        if let Some(p) = rig.ego.project(&obs.camera_from_tcp.translation.vector) {
            draw_point(&mut frame, to_px(p), 4.0, [255, 255, 255]);
        }
        image::imageops::replace(&mut out, &frame, i64::from(slot as u32 * (w + GAP)), 0);
    }
    Ok(out)
}
