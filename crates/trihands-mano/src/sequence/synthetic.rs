//! Smooth synthetic hand motion with a known answer, for the sequence fit's tests, benches and ablations.
//!
//! Every parameter is an offset plus a sinusoid of its own frequency (uniform in `[0.1, max_frequency_hz]`)
//! and phase: global orientation (offset `(0.3, −0.2, 0.4)` rad, amplitude 0.4 rad), translation (offset
//! `(0, 0, 0.5)` m, amplitude 5 cm), each of the 45 axis-angle hand-pose values (offset `N(0, 0.15²)`,
//! amplitude 0.25 rad), and one shape `β ~ N(0, 0.7²)` for the whole sequence. Flat-hand convention. Drawn from
//! a seeded ChaCha8 generator, so a seed gives the same motion on every machine.

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use crate::error::{ManoError, Result};
use crate::forward::{HandPose, ManoParams};
use crate::model::{HAND_POSE_DIM, NUM_BETAS};

/// How the motion is drawn.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MotionSpec {
    /// Number of frames.
    pub frames: usize,
    /// Frame rate (frames per second).
    pub fps: f64,
    /// Highest frequency of any parameter's sinusoid (Hz; at least 0.1).
    pub max_frequency_hz: f64,
    /// Seed of the generator.
    pub seed: u64,
}

impl Default for MotionSpec {
    fn default() -> Self {
        Self { frames: 120, fps: 30.0, max_frequency_hz: 1.0, seed: 0 }
    }
}

/// One sinusoid: `offset + amplitude · sin(2π f t + phase)`.
#[derive(Debug, Clone, Copy)]
struct Wave {
    offset: f64,
    amplitude: f64,
    omega: f64,
    phase: f64,
}

impl Wave {
    fn at(&self, t: f64) -> f64 {
        self.offset + self.amplitude * (self.omega * t + self.phase).sin()
    }
}

/// The ground-truth parameters of every frame (see the module docs).
pub fn smooth_motion(spec: &MotionSpec) -> Result<Vec<ManoParams>> {
    if !(spec.fps.is_finite() && spec.fps > 0.0 && spec.max_frequency_hz.is_finite() && spec.max_frequency_hz >= 0.1) {
        return Err(ManoError::InvalidInput(format!(
            "motion needs fps > 0 and max_frequency_hz ≥ 0.1, got {} and {}",
            spec.fps, spec.max_frequency_hz
        )));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(spec.seed);
    let gauss = |rng: &mut ChaCha8Rng, s: f64| Normal::new(0.0, s).map_or(0.0, |d| d.sample(rng));
    let wave = |rng: &mut ChaCha8Rng, offset: f64, amplitude: f64| Wave {
        offset,
        amplitude,
        omega: std::f64::consts::TAU * rng.random_range(0.1..=spec.max_frequency_hz),
        phase: rng.random_range(0.0..std::f64::consts::TAU),
    };
    let orient: Vec<Wave> = [0.3, -0.2, 0.4].iter().map(|&o| wave(&mut rng, o, 0.4)).collect();
    let transl: Vec<Wave> = [0.0, 0.0, 0.5].iter().map(|&o| wave(&mut rng, o, 0.05)).collect();
    let pose: Vec<Wave> = (0..HAND_POSE_DIM)
        .map(|_| {
            let offset = gauss(&mut rng, 0.15);
            wave(&mut rng, offset, 0.25)
        })
        .collect();
    let betas: [f64; NUM_BETAS] = std::array::from_fn(|_| gauss(&mut rng, 0.7));
    Ok((0..spec.frames)
        .map(|f| {
            let t = f as f64 / spec.fps;
            ManoParams {
                global_orient: Vector3::from_fn(|i, _| orient[i].at(t)),
                hand_pose: HandPose::AxisAngle(pose.iter().map(|w| w.at(t)).collect()),
                betas,
                transl: Vector3::from_fn(|i, _| transl[i].at(t)),
                flat_hand_mean: true,
            }
        })
        .collect())
}
