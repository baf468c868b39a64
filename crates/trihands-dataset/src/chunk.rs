//! Action chunking with head-frame stabilisation.
//!
//! For an observation at frame `t` the chunk holds the `H` actions `a_t … a_{t+H−1}`, each re-expressed in
//! the camera frame at `t`:
//!
//! `camera_t_from_tool_{t+k} = camera_t_from_world · world_from_camera_{t+k} · camera_{t+k}_from_tool_{t+k}`.
//!
//! This removes the wearer's head motion from the chunk (a hand that is static in the world gives a
//! constant chunk), while the observation-time action `a_t` stays in the camera frame the policy sees.
//! Robots use the same code: with a fixed camera every `world_from_camera` is the identity and the chunk is
//! simply the next `H` camera-frame TCP poses.
//!
//! Chunks that would run past the episode end are either padded with the episode's last action (expressed in
//! camera `t`) and flagged in `is_pad`, as lerobot does with `delta_timestamps`, or dropped
//! ([`ChunkEnd`]). The default is `H = 30` at 30 fps (one second) with padding.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use trihands_geometry::Pose;

use crate::action::{ActionSpace, Grasp};
use crate::error::{DatasetError, Result};

/// What happens to chunks that would run past the episode end.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ChunkEnd {
    /// Repeat the last action and flag the repeated steps in `is_pad` (lerobot's behaviour). Default.
    #[default]
    Pad,
    /// Emit only full chunks (frames `t ≤ T − H`).
    Drop,
}

/// Chunking settings.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct ChunkConfig {
    /// Chunk length `H` (default 30).
    pub horizon: usize,
    /// Frame rate the horizon refers to (default 30 fps; `H / fps` = 1 s).
    pub fps: u32,
    /// Padding or dropping at the episode end (default pad).
    pub end: ChunkEnd,
}

impl Default for ChunkConfig {
    fn default() -> Self {
        Self { horizon: 30, fps: 30, end: ChunkEnd::Pad }
    }
}

/// The chunks of one episode, stored flat: chunk `i` step `k` dimension `d` is
/// `actions[(i * horizon + k) * dim + d]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Chunks {
    /// Chunk length `H`.
    pub horizon: usize,
    /// Action dimension `D`.
    pub dim: usize,
    /// Observation frame `t` of each chunk (all frames when padding; `0..=T−H` when dropping).
    pub frames: Vec<usize>,
    /// The actions, `frames.len() · H · D` values.
    pub actions: Vec<f64>,
    /// Pad flags, `frames.len() · H` values.
    pub is_pad: Vec<bool>,
}

impl Chunks {
    /// Number of chunks.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// True when there are no chunks.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Chunk `i` as an `H · D` slice.
    pub fn chunk(&self, i: usize) -> Option<&[f64]> {
        let n = self.horizon * self.dim;
        self.actions.get(i * n..(i + 1) * n)
    }

    /// Pad flags of chunk `i`.
    pub fn pad(&self, i: usize) -> Option<&[bool]> {
        self.is_pad.get(i * self.horizon..(i + 1) * self.horizon)
    }

    /// Step `k` of chunk `i`.
    pub fn step(&self, i: usize, k: usize) -> Option<&[f64]> {
        if k >= self.horizon {
            return None;
        }
        let start = (i * self.horizon + k) * self.dim;
        self.actions.get(start..start + self.dim)
    }
}

fn check_finite(poses: &[Pose], name: &str) -> Result<()> {
    for (row, p) in poses.iter().enumerate() {
        let finite =
            p.translation.vector.iter().all(|v| v.is_finite()) && p.rotation.coords.iter().all(|v| v.is_finite());
        if !finite {
            return Err(DatasetError::NonFinite { path: name.into(), row, column: name.to_string() });
        }
    }
    Ok(())
}

fn chunk_frames(n: usize, cfg: &ChunkConfig) -> Result<Vec<usize>> {
    if cfg.horizon == 0 {
        return Err(DatasetError::InvalidInput("chunk horizon must be at least 1".into()));
    }
    Ok(match cfg.end {
        ChunkEnd::Pad => (0..n).collect(),
        ChunkEnd::Drop => (0..(n + 1).saturating_sub(cfg.horizon)).collect(),
    })
}

/// Head-stabilised chunks from world-frame tool poses and camera poses (the core of
/// [`human_chunks`] and [`robot_chunks`]).
///
/// `world_from_tool[t]`, `world_from_camera[t]` and `grasp[t]` must have the same length and finite poses.
pub fn stabilised_chunks(
    world_from_tool: &[Pose],
    world_from_camera: &[Pose],
    grasp: &[Grasp],
    space: &ActionSpace,
    cfg: &ChunkConfig,
) -> Result<Chunks> {
    let n = world_from_tool.len();
    if world_from_camera.len() != n || grasp.len() != n {
        return Err(DatasetError::InvalidInput(format!(
            "{} tool poses, {} camera poses and {} grasp commands: lengths differ",
            n,
            world_from_camera.len(),
            grasp.len()
        )));
    }
    check_finite(world_from_tool, "world_from_tool")?;
    check_finite(world_from_camera, "world_from_camera")?;
    let frames = chunk_frames(n, cfg)?;
    let (h, d) = (cfg.horizon, space.dim());
    let mut actions = vec![0.0; frames.len() * h * d];
    let mut is_pad = vec![false; frames.len() * h];
    actions.par_chunks_mut(h * d).zip(is_pad.par_chunks_mut(h)).zip(frames.par_iter()).try_for_each(
        |((out, pad), &t)| -> Result<()> {
            let camera_t_from_world = world_from_camera[t].inverse();
            for k in 0..h {
                let src = (t + k).min(n - 1);
                pad[k] = t + k >= n;
                let camera_t_from_tool = camera_t_from_world * world_from_tool[src];
                space.encode_into(&camera_t_from_tool, grasp[src], &mut out[k * d..(k + 1) * d])?;
            }
            Ok(())
        },
    )?;
    Ok(Chunks { horizon: h, dim: d, frames, actions, is_pad })
}

/// Human chunks: per-frame camera-frame tool poses (`camera_from_tool`, e.g. from trihands-mano) and ego
/// camera poses (`world_from_camera`). The grasp command is always [`Grasp::NoOp`].
pub fn human_chunks(
    camera_from_tool: &[Pose],
    world_from_camera: &[Pose],
    space: &ActionSpace,
    cfg: &ChunkConfig,
) -> Result<Chunks> {
    if camera_from_tool.len() != world_from_camera.len() {
        return Err(DatasetError::InvalidInput(format!(
            "{} hand poses but {} camera poses",
            camera_from_tool.len(),
            world_from_camera.len()
        )));
    }
    check_finite(camera_from_tool, "camera_from_tool")?;
    check_finite(world_from_camera, "world_from_camera")?;
    let world_from_tool: Vec<Pose> = world_from_camera.iter().zip(camera_from_tool).map(|(w, c)| w * c).collect();
    let grasp = vec![Grasp::NoOp; camera_from_tool.len()];
    stabilised_chunks(&world_from_tool, world_from_camera, &grasp, space, cfg)
}

/// Robot chunks from camera-frame TCP poses and grasp commands. `world_from_camera` is `None` for a
/// fixed camera (every camera pose the identity) or per-frame camera poses for a moving one.
pub fn robot_chunks(
    camera_from_tcp: &[Pose],
    grasp: &[Grasp],
    world_from_camera: Option<&[Pose]>,
    space: &ActionSpace,
    cfg: &ChunkConfig,
) -> Result<Chunks> {
    match world_from_camera {
        None => {
            let identity = vec![Pose::identity(); camera_from_tcp.len()];
            stabilised_chunks(camera_from_tcp, &identity, grasp, space, cfg)
        }
        Some(cams) => {
            if cams.len() != camera_from_tcp.len() {
                return Err(DatasetError::InvalidInput(format!(
                    "{} TCP poses but {} camera poses",
                    camera_from_tcp.len(),
                    cams.len()
                )));
            }
            check_finite(camera_from_tcp, "camera_from_tcp")?;
            let world_from_tcp: Vec<Pose> = cams.iter().zip(camera_from_tcp).map(|(w, c)| w * c).collect();
            stabilised_chunks(&world_from_tcp, cams, grasp, space, cfg)
        }
    }
}

/// Chunks of already-encoded action vectors (flat, `dim` per frame) without any re-expression: what
/// lerobot's `delta_timestamps` gives for a fixed camera.
pub fn vector_chunks(actions: &[f64], dim: usize, cfg: &ChunkConfig) -> Result<Chunks> {
    if dim == 0 || !actions.len().is_multiple_of(dim) {
        return Err(DatasetError::InvalidInput(format!("{} values do not split into actions of {dim}", actions.len())));
    }
    let n = actions.len() / dim;
    if let Some(i) = actions.iter().position(|v| !v.is_finite()) {
        return Err(DatasetError::NonFinite { path: "actions".into(), row: i / dim, column: "action".into() });
    }
    let frames = chunk_frames(n, cfg)?;
    let h = cfg.horizon;
    let mut out = Vec::with_capacity(frames.len() * h * dim);
    let mut is_pad = Vec::with_capacity(frames.len() * h);
    for &t in &frames {
        for k in 0..h {
            let src = (t + k).min(n - 1);
            out.extend_from_slice(&actions[src * dim..(src + 1) * dim]);
            is_pad.push(t + k >= n);
        }
    }
    Ok(Chunks { horizon: h, dim, frames, actions: out, is_pad })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};
    use proptest::prelude::*;

    fn pose_strategy() -> impl Strategy<Value = Pose> {
        (prop::array::uniform3(-2.0f64..2.0), prop::array::uniform3(-3.2f64..3.2)).prop_map(|(t, r)| {
            Pose::from_parts(Translation3::new(t[0], t[1], t[2]), UnitQuaternion::from_scaled_axis(Vector3::from(r)))
        })
    }

    fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
        a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
    }

    fn small_cfg(end: ChunkEnd) -> ChunkConfig {
        ChunkConfig { horizon: 5, fps: 30, end }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        /// Moving the whole world (head and hand) rigidly leaves every chunk unchanged.
        #[test]
        fn world_motion_leaves_chunks_unchanged(
            heads in prop::collection::vec(pose_strategy(), 3..12),
            hands in prop::collection::vec(pose_strategy(), 12),
            motion in pose_strategy(),
            matrix in any::<bool>(),
            drop in any::<bool>(),
        ) {
            let n = heads.len();
            let hands = &hands[..n];
            let space = ActionSpace { rotation: if matrix { crate::action::RotationRepr::Matrix9 } else { crate::action::RotationRepr::SixD } };
            let cfg = small_cfg(if drop { ChunkEnd::Drop } else { ChunkEnd::Pad });
            // Hands are given in the camera frame: camera_from_tool = head⁻¹ · world_from_hand.
            let world_from_hand: Vec<Pose> = hands.to_vec();
            let camera_from_tool: Vec<Pose> = heads.iter().zip(&world_from_hand).map(|(h, w)| h.inverse() * w).collect();
            let a = human_chunks(&camera_from_tool, &heads, &space, &cfg).unwrap();
            let moved_heads: Vec<Pose> = heads.iter().map(|h| motion * h).collect();
            let moved_hands: Vec<Pose> = world_from_hand.iter().map(|w| motion * w).collect();
            let moved_camera_from_tool: Vec<Pose> =
                moved_heads.iter().zip(&moved_hands).map(|(h, w)| h.inverse() * w).collect();
            let b = human_chunks(&moved_camera_from_tool, &moved_heads, &space, &cfg).unwrap();
            prop_assert_eq!(&a.frames, &b.frames);
            prop_assert_eq!(&a.is_pad, &b.is_pad);
            prop_assert!(max_abs_diff(&a.actions, &b.actions) < 1e-9);
            // The stabilised-frame tool pose does not depend on the world: it is head_t⁻¹ · hand_{t+k}.
            for (i, &t) in a.frames.iter().enumerate() {
                for k in 0..cfg.horizon {
                    let src = (t + k).min(n - 1);
                    let expect = space.encode(&(heads[t].inverse() * world_from_hand[src]), Grasp::NoOp);
                    prop_assert!(max_abs_diff(a.step(i, k).unwrap(), &expect) < 1e-9);
                }
            }
        }

        /// A hand static in the world, seen from a moving head: every chunk is constant, while the raw
        /// camera-frame sequence follows the inverse head motion.
        #[test]
        fn static_hand_gives_constant_chunks(
            heads in prop::collection::vec(pose_strategy(), 2..12),
            hand in pose_strategy(),
        ) {
            let space = ActionSpace::default();
            let cfg = small_cfg(ChunkEnd::Pad);
            let camera_from_tool: Vec<Pose> = heads.iter().map(|h| h.inverse() * hand).collect();
            let c = human_chunks(&camera_from_tool, &heads, &space, &cfg).unwrap();
            for i in 0..c.len() {
                let first = c.step(i, 0).unwrap();
                for k in 1..cfg.horizon {
                    prop_assert!(max_abs_diff(c.step(i, k).unwrap(), first) < 1e-9);
                }
                let t = c.frames[i];
                prop_assert!(max_abs_diff(first, &space.encode(&camera_from_tool[t], Grasp::NoOp)) < 1e-9);
            }
            // Unstabilised: frame t's camera-frame pose is head_t⁻¹ · hand, i.e. the inverse head motion applied
            // to the hand: camera_{t}_from_tool = (head_0⁻¹ head_t)⁻¹ · camera_0_from_tool.
            for (t, head) in heads.iter().enumerate() {
                let head_motion = heads[0].inverse() * head;
                let predicted = head_motion.inverse() * camera_from_tool[0];
                let raw = space.encode(&camera_from_tool[t], Grasp::NoOp);
                prop_assert!(max_abs_diff(&raw, &space.encode(&predicted, Grasp::NoOp)) < 1e-9);
            }
        }
    }

    #[test]
    fn moving_head_changes_raw_sequence_but_not_chunks() {
        let hand = Pose::translation(0.2, 0.0, 0.5);
        let heads: Vec<Pose> = (0..10).map(|t| Pose::translation(0.05 * t as f64, 0.0, 0.0)).collect();
        let camera_from_tool: Vec<Pose> = heads.iter().map(|h| h.inverse() * hand).collect();
        let space = ActionSpace::default();
        let c = human_chunks(&camera_from_tool, &heads, &space, &small_cfg(ChunkEnd::Pad)).unwrap();
        assert!((camera_from_tool[9].translation.x - camera_from_tool[0].translation.x + 0.45).abs() < 1e-12);
        assert!((c.step(0, 4).unwrap()[0] - c.step(0, 0).unwrap()[0]).abs() < 1e-12);
    }

    #[test]
    fn padding_and_dropping() {
        let poses: Vec<Pose> = (0..7).map(|t| Pose::translation(t as f64, 0.0, 0.0)).collect();
        let space = ActionSpace::default();
        let pad = robot_chunks(&poses, &[Grasp::Open; 7], None, &space, &small_cfg(ChunkEnd::Pad)).unwrap();
        assert_eq!(pad.len(), 7);
        assert_eq!(pad.pad(5).unwrap(), [false, false, true, true, true]);
        assert_eq!(pad.step(5, 4).unwrap()[0], 6.0);
        assert_eq!(pad.step(5, 4).unwrap()[9], 1.0);
        let drop = robot_chunks(&poses, &[Grasp::Open; 7], None, &space, &small_cfg(ChunkEnd::Drop)).unwrap();
        assert_eq!(drop.frames, vec![0, 1, 2]);
        assert!(drop.is_pad.iter().all(|p| !p));
        let short = robot_chunks(&poses[..3], &[Grasp::Open; 3], None, &space, &small_cfg(ChunkEnd::Drop)).unwrap();
        assert!(short.is_empty());
        // Same as the generic vector chunker when the camera is fixed.
        let flat: Vec<f64> = poses.iter().flat_map(|p| space.encode(p, Grasp::Open)).collect();
        let v = vector_chunks(&flat, 10, &small_cfg(ChunkEnd::Pad)).unwrap();
        assert_eq!(v, pad);
    }

    #[test]
    fn bad_inputs_are_typed_errors() {
        let space = ActionSpace::default();
        let cfg = ChunkConfig::default();
        let mut poses = vec![Pose::identity(); 4];
        assert!(matches!(human_chunks(&poses, &poses[..3], &space, &cfg), Err(DatasetError::InvalidInput(_))));
        poses[2].translation.x = f64::NAN;
        let ok = vec![Pose::identity(); 4];
        match human_chunks(&poses, &ok, &space, &cfg) {
            Err(DatasetError::NonFinite { row, column, .. }) => {
                assert_eq!(row, 2);
                assert_eq!(column, "camera_from_tool");
            }
            other => panic!("expected NonFinite, got {other:?}"),
        }
        assert!(matches!(
            human_chunks(&ok, &ok, &space, &ChunkConfig { horizon: 0, ..cfg }),
            Err(DatasetError::InvalidInput(_))
        ));
        assert!(vector_chunks(&[0.0; 7], 2, &cfg).is_err());
        assert!(matches!(vector_chunks(&[0.0, f64::NAN], 2, &cfg), Err(DatasetError::NonFinite { row: 0, .. })));
    }
}
