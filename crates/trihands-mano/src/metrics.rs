//! Hand-quality metrics of the paper's hand-pose table, and Procrustes alignment.
//!
//! Definitions used here (all results in the input unit, usually metres; the literature reports mm):
//!
//! * **MPJPE** — mean over frames and joints of `‖(p − p_root) − (g − g_root)‖`, i.e. after translating the
//!   prediction so its root joint (index `root`, the wrist = 0 in both keypoint orders) coincides with the
//!   ground truth's, per frame (the root-aligned MPJPE of HaMeR / HaWoR / WHAM evaluations).
//! * **PA-MPJPE** — per frame, the prediction is aligned to the ground truth by the similarity transform
//!   (rotation, translation, uniform scale; Umeyama) that minimises the squared error, then MPJPE without root
//!   alignment is taken.
//! * **W-MPJPE** — world-frame error over a sequence (segments of `segment` frames, WHAM / HaWoR use 100):
//!   one *rigid* transform (rotation + translation, no scale) is fitted on the joints of the **first two
//!   frames** of each segment and applied to the whole segment, then the plain mean joint error is taken.
//! * **WA-MPJPE** — the same, but one *similarity* transform (with scale) is fitted on **all** joints of the
//!   segment.
//!
//! Points with `valid == false` (when a mask is given) are skipped both in alignment and in the mean.

use nalgebra::{Matrix3, Vector3};

use crate::error::{ManoError, Result};

/// A similarity transform `x ↦ s R x + t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Similarity {
    /// Uniform scale (1 for a rigid transform).
    pub scale: f64,
    /// Rotation.
    pub rotation: Matrix3<f64>,
    /// Translation.
    pub translation: Vector3<f64>,
}

impl Similarity {
    /// Applies the transform to a point.
    pub fn apply(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.scale * (self.rotation * p) + self.translation
    }
}

/// Least-squares similarity (or rigid, `with_scale = false`) transform taking `src` onto `dst` (Umeyama 1991).
/// Needs at least 3 non-collinear points for a unique rotation; degenerate inputs give a valid transform.
pub fn umeyama(src: &[Vector3<f64>], dst: &[Vector3<f64>], with_scale: bool) -> Result<Similarity> {
    if src.len() != dst.len() || src.is_empty() {
        return Err(ManoError::InvalidInput(format!(
            "alignment needs two equally long non-empty point sets, got {} and {}",
            src.len(),
            dst.len()
        )));
    }
    let n = src.len() as f64;
    let mu_s = src.iter().sum::<Vector3<f64>>() / n;
    let mu_d = dst.iter().sum::<Vector3<f64>>() / n;
    let mut cov = Matrix3::zeros();
    let mut var_s = 0.0;
    for (s, d) in src.iter().zip(dst) {
        let (a, b) = (s - mu_s, d - mu_d);
        cov += b * a.transpose();
        var_s += a.norm_squared();
    }
    cov /= n;
    var_s /= n;
    let svd = cov.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(ManoError::InvalidInput("SVD failed in alignment".into()));
    };
    let mut sign = Matrix3::identity();
    if (u * v_t).determinant() < 0.0 {
        sign[(2, 2)] = -1.0;
    }
    let rotation = u * sign * v_t;
    let scale = if with_scale && var_s > 0.0 {
        (svd.singular_values[0] * sign[(0, 0)]
            + svd.singular_values[1] * sign[(1, 1)]
            + svd.singular_values[2] * sign[(2, 2)])
            / var_s
    } else {
        1.0
    };
    let translation = mu_d - scale * (rotation * mu_s);
    if !(scale.is_finite() && translation.iter().all(|x| x.is_finite())) {
        return Err(ManoError::InvalidInput("alignment of non-finite points".into()));
    }
    Ok(Similarity { scale, rotation, translation })
}

fn check_frame(pred: &[Vector3<f64>], gt: &[Vector3<f64>], valid: Option<&[bool]>) -> Result<()> {
    if pred.len() != gt.len() || pred.is_empty() {
        return Err(ManoError::InvalidInput(format!(
            "prediction has {} joints, ground truth {}",
            pred.len(),
            gt.len()
        )));
    }
    if let Some(v) = valid
        && v.len() != pred.len()
    {
        return Err(ManoError::InvalidInput("validity mask length differs from the joint count".into()));
    }
    Ok(())
}

fn valid_pairs<'a>(
    pred: &'a [Vector3<f64>],
    gt: &'a [Vector3<f64>],
    valid: Option<&'a [bool]>,
) -> impl Iterator<Item = (&'a Vector3<f64>, &'a Vector3<f64>)> + 'a {
    pred.iter().zip(gt).enumerate().filter(move |(i, _)| valid.is_none_or(|v| v[*i])).map(|(_, p)| p)
}

/// Mean joint error without any alignment (one frame).
pub fn mean_joint_error(pred: &[Vector3<f64>], gt: &[Vector3<f64>], valid: Option<&[bool]>) -> Result<f64> {
    check_frame(pred, gt, valid)?;
    let (sum, n) = valid_pairs(pred, gt, valid).fold((0.0, 0usize), |(s, n), (p, g)| (s + (p - g).norm(), n + 1));
    if n == 0 {
        return Err(ManoError::InvalidInput("no valid joints".into()));
    }
    Ok(sum / n as f64)
}

/// Root-aligned MPJPE of one frame (see the module docs). The root itself must be valid.
pub fn mpjpe(pred: &[Vector3<f64>], gt: &[Vector3<f64>], root: usize, valid: Option<&[bool]>) -> Result<f64> {
    check_frame(pred, gt, valid)?;
    let (Some(pr), Some(gr)) = (pred.get(root), gt.get(root)) else {
        return Err(ManoError::InvalidInput(format!("root index {root} is out of range")));
    };
    if valid.is_some_and(|v| !v[root]) {
        return Err(ManoError::InvalidInput("the root joint is not valid".into()));
    }
    let shifted: Vec<Vector3<f64>> = pred.iter().map(|p| p - pr + gr).collect();
    mean_joint_error(&shifted, gt, valid)
}

/// PA-MPJPE of one frame: similarity-aligned (with scale) mean joint error.
pub fn pa_mpjpe(pred: &[Vector3<f64>], gt: &[Vector3<f64>], valid: Option<&[bool]>) -> Result<f64> {
    check_frame(pred, gt, valid)?;
    let (src, dst): (Vec<Vector3<f64>>, Vec<Vector3<f64>>) =
        valid_pairs(pred, gt, valid).map(|(p, g)| (*p, *g)).unzip();
    let sim = umeyama(&src, &dst, true)?;
    let aligned: Vec<Vector3<f64>> = src.iter().map(|p| sim.apply(p)).collect();
    mean_joint_error(&aligned, &dst, None)
}

/// A sequence of frames of joints, `[frame][joint]`.
pub type Sequence = [Vec<Vector3<f64>>];

fn check_sequence(pred: &Sequence, gt: &Sequence, segment: usize) -> Result<()> {
    if pred.len() != gt.len() || pred.is_empty() {
        return Err(ManoError::InvalidInput(format!("sequences have {} and {} frames", pred.len(), gt.len())));
    }
    if segment < 2 {
        return Err(ManoError::InvalidInput("segment length must be at least 2".into()));
    }
    for (p, g) in pred.iter().zip(gt) {
        check_frame(p, g, None)?;
    }
    Ok(())
}

fn world_metric(pred: &Sequence, gt: &Sequence, segment: usize, first_two_rigid: bool) -> Result<f64> {
    check_sequence(pred, gt, segment)?;
    let (mut sum, mut n) = (0.0, 0usize);
    for (ps, gs) in pred.chunks(segment).zip(gt.chunks(segment)) {
        let fit_frames = if first_two_rigid { ps.len().min(2) } else { ps.len() };
        let src: Vec<Vector3<f64>> = ps[..fit_frames].iter().flatten().copied().collect();
        let dst: Vec<Vector3<f64>> = gs[..fit_frames].iter().flatten().copied().collect();
        let sim = umeyama(&src, &dst, !first_two_rigid)?;
        for (p, g) in ps.iter().zip(gs) {
            for (a, b) in p.iter().zip(g) {
                sum += (sim.apply(a) - b).norm();
                n += 1;
            }
        }
    }
    Ok(sum / n as f64)
}

/// W-MPJPE of a sequence: rigid alignment on the first two frames of each `segment`-frame chunk.
pub fn w_mpjpe(pred: &Sequence, gt: &Sequence, segment: usize) -> Result<f64> {
    world_metric(pred, gt, segment, true)
}

/// WA-MPJPE of a sequence: similarity alignment on all frames of each `segment`-frame chunk.
pub fn wa_mpjpe(pred: &Sequence, gt: &Sequence, segment: usize) -> Result<f64> {
    world_metric(pred, gt, segment, false)
}

/// Mean of a per-frame metric over a sequence.
pub fn sequence_mean(
    pred: &Sequence,
    gt: &Sequence,
    metric: impl Fn(&[Vector3<f64>], &[Vector3<f64>]) -> Result<f64>,
) -> Result<f64> {
    if pred.len() != gt.len() || pred.is_empty() {
        return Err(ManoError::InvalidInput(format!("sequences have {} and {} frames", pred.len(), gt.len())));
    }
    let mut s = 0.0;
    for (p, g) in pred.iter().zip(gt) {
        s += metric(p, g)?;
    }
    Ok(s / pred.len() as f64)
}

/// Mean joint acceleration of a sequence of consecutive frames: the mean over interior frames and joints of the
/// second difference `‖p_{t−1} − 2 p_t + p_{t+1}‖` (input unit per frame²; multiply by fps² for per s²). It
/// measures jitter: noise in a per-frame fit shows up as acceleration that smooth motion does not have.
pub fn mean_acceleration(sequence: &Sequence) -> Result<f64> {
    if sequence.len() < 3 {
        return Err(ManoError::InvalidInput(format!("acceleration needs ≥ 3 frames, got {}", sequence.len())));
    }
    let joints = sequence[0].len();
    if joints == 0 || sequence.iter().any(|f| f.len() != joints) {
        return Err(ManoError::InvalidInput("every frame must have the same, non-zero joint count".into()));
    }
    let mut sum = 0.0;
    for w in sequence.windows(3) {
        sum += w[0].iter().zip(&w[1]).zip(&w[2]).map(|((a, b), c)| (a - 2.0 * b + c).norm()).sum::<f64>();
    }
    Ok(sum / ((sequence.len() - 2) * joints) as f64)
}
