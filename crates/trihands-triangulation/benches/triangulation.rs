//! Throughput of the triangulation pipeline (acceptance 5): 6 cameras (Aria Fisheye624 ego + 5 KB4 exo) ×
//! 21 joints × both hands, σ = 1 px with ≈10 % gross outliers, full algorithm (all 31 subsets + Huber
//! refinement, default = robust: with the issue-15 plausibility checks), the same under the `paper` preset,
//! the whole take (per-take checks and gap filling included), and the DLT alone (one thread, and both cores).

use std::hint::black_box;
use std::time::Duration;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use nalgebra::{Matrix3x4, Point3, Vector2};
use rayon::prelude::*;
use trihands_geometry::CameraModel;
use trihands_triangulation::dlt::{DltSolver, triangulate};
use trihands_triangulation::pipeline::{TakeConfig, triangulate_take};
use trihands_triangulation::select::{FrameCamera, HandKeypoints, SelectionConfig, SubsetSearch, triangulate_hand};
use trihands_triangulation::synthetic::{SceneConfig, generate};
use trihands_triangulation::take::usable_keypoints;

const FRAMES: usize = 200;

/// One point's views: projections and normalised observations.
type PointViews = (Vec<Matrix3x4<f64>>, Vec<Vector2<f64>>);

fn bench(c: &mut Criterion) {
    let scene = generate(&SceneConfig::noisy_with_outliers(FRAMES, 99)).expect("scene");
    let take = &scene.take;
    let frames: Vec<(Vec<FrameCamera<'_>>, [Vec<HandKeypoints>; 2])> = take
        .frames
        .iter()
        .map(|f| {
            let kp = |h: usize| {
                f.hands[h].as_ref().map(|v| v.iter().map(|k| usable_keypoints(k, 0.0)).collect()).unwrap_or_default()
            };
            (take.frame_cameras(f), [kp(0), kp(1)])
        })
        .collect();
    let mut g = c.benchmark_group("triangulation");
    g.sample_size(10).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_millis(500));
    g.throughput(Throughput::Elements(FRAMES as u64));
    for (name, search, parallel) in [
        ("frames_exhaustive_rayon", SubsetSearch::Exhaustive, true),
        ("frames_largest_first_rayon", SubsetSearch::LargestFirst, true),
        ("frames_exhaustive_1thread", SubsetSearch::Exhaustive, false),
    ] {
        let cfg = SelectionConfig { search, ..SelectionConfig::default() };
        let run = |(cams, kps): &(Vec<FrameCamera<'_>>, [Vec<HandKeypoints>; 2])| {
            for k in kps {
                black_box(triangulate_hand(cams, 0, k, &cfg).ok());
            }
        };
        g.bench_function(BenchmarkId::from_parameter(name), |b| {
            b.iter(|| if parallel { frames.par_iter().for_each(run) } else { frames.iter().for_each(run) })
        });
    }
    // The paper preset (the checks off), for comparison with the default robust selection above.
    let paper = SelectionConfig::paper();
    g.bench_function(BenchmarkId::from_parameter("frames_largest_first_paper_rayon"), |b| {
        b.iter(|| {
            frames.par_iter().for_each(|(cams, kps)| {
                for k in kps {
                    black_box(triangulate_hand(cams, 0, k, &paper).ok());
                }
            })
        })
    });
    // The whole take with the default configuration: per-frame selection and checks, then the per-take
    // bone-length and velocity checks and gap filling.
    g.bench_function(BenchmarkId::from_parameter("take_default_rayon"), |b| {
        b.iter(|| black_box(triangulate_take(take, &TakeConfig::default()).ok()))
    });
    // DLT alone: 6 views per point, normalised coordinates (undistortion excluded, as aniposelib's DLT-only figure).
    let mut points: Vec<PointViews> = Vec::new();
    for (f, (cams, _)) in frames.iter().enumerate() {
        for h in 0..2 {
            for gt in &scene.ground_truth[f][h] {
                let (mut ps, mut xs) = (Vec::new(), Vec::new());
                for fc in cams {
                    let Some(pose) = fc.camera_from_world else { continue };
                    let pc = pose * Point3::from(*gt);
                    ps.push(pose.to_homogeneous().fixed_view::<3, 4>(0, 0).into_owned());
                    let px = fc.camera.project(&pc.coords).unwrap_or_default();
                    xs.push(fc.camera.normalized(&(px + Vector2::new(0.5, -0.5))).unwrap_or_default());
                }
                points.push((ps, xs));
            }
        }
    }
    g.throughput(Throughput::Elements(points.len() as u64));
    for (name, solver) in [
        ("dlt_svd", DltSolver::Svd),
        ("dlt_eigen", DltSolver::Eigen),
        ("dlt_inverse_iteration", DltSolver::InverseIteration),
    ] {
        g.bench_function(BenchmarkId::from_parameter(name), |b| {
            b.iter(|| {
                for (ps, xs) in &points {
                    black_box(triangulate(ps, xs, solver));
                }
            })
        });
    }
    // The same DLT over both cores (the library's take-level runs are parallel over frames).
    g.bench_function(BenchmarkId::from_parameter("dlt_inverse_iteration_rayon"), |b| {
        b.iter(|| {
            points.par_chunks(256).for_each(|chunk| {
                for (ps, xs) in chunk {
                    black_box(triangulate(ps, xs, DltSolver::InverseIteration));
                }
            })
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
