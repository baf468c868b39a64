//! Left hands through an estimator (issue 17): a WiLoR/HaMeR-style estimator sees a mirrored left hand as a right
//! hand. Its output, un-mirrored with `(x, y, z) → (x, −y, −z)`, must pose trihands' left model — loaded from a
//! file laid out like the official `MANO_LEFT` (the mirror of the right model, `shapedirs[:, 0, :]` with the
//! official file's sign bug, fixed on load) — exactly as the mirror image of the right model at the estimator's
//! pose.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::Path;

use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use trihands_mano::estimator::{EstimatorPose, mirror_axis_angle, mirror_hand_pose};
use trihands_mano::npz::{NdArray, NdData, read_npz};
use trihands_mano::{HandPose, LoadOptions, ManoModel, ManoParams, Side};

mod common;
use common::npy_f8;

const MODEL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../fixtures/mano/synthetic_mano_right.npz");

/// Writes the mirror image of the right model as the official release lays out `MANO_LEFT`: vertices and joint
/// offsets mirrored (x → −x), pose directions mirrored (`(R − I)` entries of `M R M` and the x offsets change
/// sign), PCA components and mean mirrored per joint, faces re-wound — and `shapedirs` *not* mirrored, the
/// official file's bug that the loader fixes.
fn write_official_like_left(path: &Path) {
    let arrays: BTreeMap<String, NdArray> = read_npz(Path::new(MODEL)).unwrap();
    let m = [-1.0, 1.0, 1.0];
    let mut out: Vec<(String, Vec<usize>, Vec<f64>)> = Vec::new();
    for (key, a) in &arrays {
        let NdData::Numeric(v) = &a.data else { continue };
        let mut v = v.clone();
        match key.as_str() {
            "v_template" => v.chunks_exact_mut(3).for_each(|p| p[0] = -p[0]),
            "posedirs" => {
                // [vertex][xyz c][feature 9(k−1) + 3a + b]: the offset's c and the (a, b) entry of R − I.
                let f = a.shape[2];
                for (i, x) in v.iter_mut().enumerate() {
                    let (c, feat) = ((i / f) % 3, i % f);
                    let (ra, rb) = ((feat % 9) / 3, feat % 3);
                    *x *= m[c] * m[ra] * m[rb];
                }
            }
            "hands_components" | "hands_mean" => {
                v = mirror_hand_pose(&v);
            }
            "f" => v.chunks_exact_mut(3).for_each(|t| t.swap(1, 2)),
            _ => {}
        }
        out.push((key.clone(), a.shape.clone(), v));
    }
    let file = std::fs::File::create(path).unwrap();
    let mut zip = zip::ZipWriter::new(file);
    let opts = zip::write::FileOptions::default().compression_method(zip::CompressionMethod::Stored);
    for (key, shape, v) in out {
        zip.start_file(format!("{key}.npy"), opts).unwrap();
        zip.write_all(&npy_f8(&shape, &v)).unwrap();
    }
    zip.finish().unwrap();
}

fn gauss(rng: &mut ChaCha8Rng, s: f64) -> f64 {
    Normal::new(0.0, s).unwrap().sample(rng)
}

/// Largest distance between the left model's keypoints at `left` and the x-mirrored right keypoints at `right`.
fn mirror_gap(left_model: &ManoModel, left: &ManoParams, right_model: &ManoModel, right: &ManoParams) -> f64 {
    let l = left_model.forward_keypoints(left).unwrap();
    let r = right_model.forward_keypoints(right).unwrap();
    l.iter().zip(&r).map(|(a, b)| (a - Vector3::new(-b.x, b.y, b.z)).norm()).fold(0.0, f64::max)
}

#[test]
fn an_unmirrored_estimator_pose_poses_the_left_model_as_the_mirrored_right_hand() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("MANO_LEFT.npz");
    write_official_like_left(&path);
    let left = ManoModel::load(&path).unwrap();
    assert_eq!(left.side, Side::Left, "the side comes from LEFT in the file name");
    let unfixed =
        ManoModel::load_with(&path, LoadOptions { fix_left_shapedirs: false, ..LoadOptions::default() }).unwrap();
    let right = ManoModel::load(MODEL).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(17);
    let (mut worst, mut worst_unfixed, mut worst_raw) = (0.0f64, 0.0f64, 0.0f64);
    for i in 0..40 {
        let flat_hand_mean = i % 2 == 0;
        // The true left hand …
        let truth = ManoParams {
            global_orient: Vector3::from_fn(|_, _| gauss(&mut rng, 0.8)),
            hand_pose: HandPose::AxisAngle((0..45).map(|_| gauss(&mut rng, 0.3)).collect()),
            betas: std::array::from_fn(|_| gauss(&mut rng, 1.0)),
            transl: Vector3::new(gauss(&mut rng, 0.1), gauss(&mut rng, 0.1), 0.5),
            flat_hand_mean,
        };
        let HandPose::AxisAngle(hp) = &truth.hand_pose else { unreachable!() };
        // … seen mirrored by the estimator, as a right hand (position mirrored too).
        let seen = ManoParams {
            global_orient: mirror_axis_angle(&truth.global_orient),
            hand_pose: HandPose::AxisAngle(mirror_hand_pose(hp)),
            transl: Vector3::new(-truth.transl.x, truth.transl.y, truth.transl.z),
            ..truth.clone()
        };
        // … and un-mirrored the way `mano_init` is written.
        let HandPose::AxisAngle(seen_hp) = &seen.hand_pose else { unreachable!() };
        let est = EstimatorPose { global_orient: seen.global_orient, hand_pose: seen_hp.clone(), betas: seen.betas }
            .mirrored();
        let unmirrored = ManoParams {
            global_orient: est.global_orient,
            hand_pose: HandPose::AxisAngle(est.hand_pose.clone()),
            betas: est.betas,
            ..truth.clone()
        };
        worst = worst.max(mirror_gap(&left, &unmirrored, &right, &seen));
        worst_unfixed = worst_unfixed.max(mirror_gap(&unfixed, &unmirrored, &right, &seen));
        // The estimator's pose used as it comes (not un-mirrored) is another hand.
        let raw = ManoParams { global_orient: seen.global_orient, hand_pose: seen.hand_pose.clone(), ..truth.clone() };
        worst_raw = worst_raw.max(mirror_gap(&left, &raw, &right, &seen));
    }
    eprintln!(
        "left vs mirrored right: {worst:.2e} m; without the shapedirs fix {worst_unfixed:.2e} m; not un-mirrored {worst_raw:.2e} m"
    );
    assert!(worst < 1e-9, "un-mirrored left pose vs mirrored right joints: {worst} m");
    assert!(worst_unfixed > 1e-4, "the shapedirs fix matters for β ≠ 0 ({worst_unfixed} m)");
    assert!(worst_raw > 1e-2, "un-mirroring matters ({worst_raw} m)");
}
