//! A synthetic imitation task for tests, benches and `trihands policy train --synthetic`.
//!
//! Each episode has a target `g` and a start `p` in `[0.15, 0.85]²`. The ego image shows a
//! Gaussian blob at `g` (red) and one at `p` (green); human images have a blue tint. The robot
//! wrist image shows the target relative to the gripper. Proprio is `p` plus gripper state
//! (robot: `[px, py, grip, z]`, human: `[px, py, grip]`). The demonstrated chunk moves linearly
//! from `p` to `g` over the horizon, closes the gripper after half of it, and (robot) lowers `z`.
//! Solving it needs the image (the target is nowhere else), the proprio, and the time axis.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::batch::{ImageBatch, Observation, TrainBatch};
use crate::config::{Embodiment, PolicyConfig};
use crate::error::{PolicyError, Result};
use crate::train::DataSource;

/// The task generator.
#[derive(Clone, Debug)]
pub struct SyntheticTask {
    config: PolicyConfig,
}

fn blob(img: &mut [f32], size: usize, channel: usize, cx: f32, cy: f32, sigma: f32) {
    let off = channel * size * size;
    for y in 0..size {
        for x in 0..size {
            let dx = (x as f32 + 0.5) / size as f32 - cx;
            let dy = (y as f32 + 0.5) / size as f32 - cy;
            let v = (-(dx * dx + dy * dy) / (2.0 * sigma * sigma)).exp();
            if let Some(p) = img.get_mut(off + y * size + x) {
                *p = (*p + v).min(1.0);
            }
        }
    }
}

impl SyntheticTask {
    /// A task shaped for `config` (robot needs action/proprio dim ≥ 4, human ≥ 3).
    pub fn new(config: &PolicyConfig) -> Result<Self> {
        if config.robot.action_dim < 4
            || config.robot.proprio_dim < 4
            || config.human.action_dim < 3
            || config.human.proprio_dim < 3
        {
            return Err(PolicyError::Config("synthetic task needs robot dims ≥ 4 and human dims ≥ 3".into()));
        }
        if config.vision.num_channels != 3 {
            return Err(PolicyError::Config("synthetic task renders RGB images".into()));
        }
        Ok(Self { config: config.clone() })
    }

    /// One minibatch.
    pub fn batch(&self, e: Embodiment, b: usize, rng: &mut ChaCha8Rng) -> TrainBatch {
        let c = &self.config;
        let s = c.vision.image_size;
        let ws = c.wrist_image_size;
        let h = c.horizon;
        let d = c.dims(e);
        let mut ego = vec![0f32; b * 3 * s * s];
        let mut wrist = vec![0f32; b * 3 * ws * ws];
        let mut proprio = vec![0f32; b * d.proprio_dim];
        let mut actions = vec![0f32; b * h * d.action_dim];
        for i in 0..b {
            let g: [f32; 2] = [rng.random_range(0.15..0.85), rng.random_range(0.15..0.85)];
            let p: [f32; 2] = [rng.random_range(0.15..0.85), rng.random_range(0.15..0.85)];
            let img = &mut ego[i * 3 * s * s..(i + 1) * 3 * s * s];
            if e == Embodiment::Human {
                img[2 * s * s..].iter_mut().for_each(|v| *v = 0.3);
            }
            blob(img, s, 0, g[0], g[1], 0.2);
            blob(img, s, 1, p[0], p[1], 0.2);
            if e == Embodiment::Robot {
                let wimg = &mut wrist[i * 3 * ws * ws..(i + 1) * 3 * ws * ws];
                blob(wimg, ws, 0, 0.5 + (g[0] - p[0]) * 0.5, 0.5 + (g[1] - p[1]) * 0.5, 0.15);
            }
            let pr = &mut proprio[i * d.proprio_dim..(i + 1) * d.proprio_dim];
            pr[0] = p[0];
            pr[1] = p[1];
            pr[2] = 0.0;
            if e == Embodiment::Robot {
                pr[3] = 0.5;
            }
            for k in 0..h {
                let f = (k + 1) as f32 / h as f32;
                let a = &mut actions[(i * h + k) * d.action_dim..(i * h + k + 1) * d.action_dim];
                a[0] = p[0] + (g[0] - p[0]) * f;
                a[1] = p[1] + (g[1] - p[1]) * f;
                a[2] = if f > 0.5 { 1.0 } else { 0.0 };
                if e == Embodiment::Robot {
                    a[3] = 0.5 - 0.3 * f;
                }
            }
        }
        let wrist = (e == Embodiment::Robot).then_some(ImageBatch { data: wrist, batch: b, channels: 3, size: ws });
        TrainBatch {
            obs: Observation {
                ego: ImageBatch { data: ego, batch: b, channels: 3, size: s },
                wrist_valid: if wrist.is_some() { vec![true; b] } else { Vec::new() },
                wrist,
                proprio,
                embodiment: e,
            },
            actions,
            pad: vec![1.0; b * h],
        }
    }
}

impl DataSource for SyntheticTask {
    fn sample(&mut self, embodiment: Embodiment, batch: usize, rng: &mut ChaCha8Rng) -> Result<TrainBatch> {
        Ok(self.batch(embodiment, batch, rng))
    }
}
