//! The allowed-collision matrix, computed by sampling as MoveIt's setup assistant does.
//!
//! A pair of bodies is allowed (never checked) when it is
//! * `same_frame`: both bodies move with the same link (the flange, the gripper base and the fingers);
//! * `adjacent`: their frames are joined by one joint (the shapes overlap around the joint by design), or
//!   by two joints whose origins coincide (a zero-length link between them: the Piper's joint 4 and joint 5
//!   meet at one point, so link3 and link5 are one 2-DoF wrist apart; their meshes stay 12–14 mm apart
//!   at every J5, closer than the fitted boxes allow);
//! * `always`: the shapes touch in at least [`ALWAYS_FRACTION`] of `samples` configurations drawn
//!   uniformly within the model's joint limits (MoveIt's "always in collision");
//! * `default`: the shapes touch at the zero pose `q = 0` (MoveIt's "default").
//!
//! "Touch" means what a collision means to the checker: closer than the margin (default 1 cm), so the
//! zero pose, where the Piper rests folded with link4 8 mm above link2's box, is not refused.
//!
//! MoveIt also disables pairs that never touched in the samples, to save time; they stay checked here.
//! The committed `piper_acm.json` is this function's output for the Piper (`V1_6_3` model, default margin, 10 000
//! samples, seed 16); `tests/collision.rs` regenerates it and fails when it differs (`TRIHANDS_REGENERATE=1`
//! rewrites it).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{AcmFile, AllowedPair, CollisionChecker, CollisionConfig, CollisionSpec, LinkBody, Other, Scene};
use crate::error::Result;
use crate::kinematics::{ArmModel, DOF, Joints};

/// Share of the samples in which a pair must touch to be allowed as `always`.
pub const ALWAYS_FRACTION: f64 = 0.95;

/// The allowed pairs of `bodies` on `model` (see the module docs), from `samples` random configurations.
pub fn sample_allowed_collisions(
    model: &ArmModel,
    bodies: &[LinkBody],
    config: &CollisionConfig,
    samples: usize,
    seed: u64,
) -> Result<AcmFile> {
    let spec = CollisionSpec::new(bodies.to_vec(), Vec::new(), Scene::default(), *config)?;
    let margin = config.margin_m;
    let checker = CollisionChecker::new(model, &spec);
    let touching = |frames: &[trihands_geometry::Pose; DOF + 1], i: usize, j: usize| -> Result<bool> {
        let mut exact = 0;
        Ok(checker.pair_distance(frames, i, Other::Body(j), margin, &mut exact)? < margin)
    };
    let zero_length_link = |f: usize| {
        model.chain().joints().get(f + 1).is_some_and(|j| j.parent_from_joint.translation.vector.norm() < 1e-9)
    };
    let limits = model.limits();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n = bodies.len();
    let mut counts = vec![0usize; n * n];
    for _ in 0..samples {
        let q: Joints = std::array::from_fn(|k| limits.get(k).map_or(0.0, |l| rng.random_range(l.lower..=l.upper)));
        let frames = checker.link_frames(&q);
        for i in 0..n {
            for j in i + 1..n {
                if touching(&frames, i, j)?
                    && let Some(c) = counts.get_mut(i * n + j)
                {
                    *c += 1;
                }
            }
        }
    }
    let zero = checker.link_frames(&[0.0; DOF]);
    let mut allowed = Vec::new();
    for (i, a) in bodies.iter().enumerate() {
        for (j, b) in bodies.iter().enumerate().skip(i + 1) {
            let (fa, fb) = (a.frame.joints_before(), b.frame.joints_before());
            let hits = counts.get(i * n + j).copied().unwrap_or(0);
            let reason = if fa == fb {
                "same_frame"
            } else if fa.abs_diff(fb) == 1 || (fa.abs_diff(fb) == 2 && zero_length_link(fa.min(fb))) {
                "adjacent"
            } else if samples > 0 && hits as f64 >= ALWAYS_FRACTION * samples as f64 {
                "always"
            } else if touching(&zero, i, j)? {
                "default"
            } else {
                continue;
            };
            allowed.push(AllowedPair { a: a.name.clone(), b: b.name.clone(), reason: reason.into() });
        }
    }
    Ok(AcmFile {
        generator: "trihands_robot::collision::acm::sample_allowed_collisions (tests/collision.rs regenerates it)"
            .into(),
        samples,
        seed,
        allowed,
    })
}
