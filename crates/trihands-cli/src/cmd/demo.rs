//! `trihands demo`: the pipeline on bundled synthetic data, stage by stage, into an output folder with a
//! markdown report. Every stage uses the crates' public APIs only, so each step can be reproduced from
//! the library (see `examples/`).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use image::{Rgb, RgbImage};
use nalgebra::{Rotation3, Vector2, Vector3};
use trihands_geometry::extent::{self, Axis};
use trihands_geometry::undistort::{Interpolation, RemapTable};
use trihands_geometry::{CameraModel, Fisheye624, ImageSize, Pinhole};

/// Arguments of `trihands demo`.
#[derive(clap::Args, Debug)]
pub struct DemoArgs {
    /// Output folder (created; files in it are replaced).
    #[arg(long, default_value = "demo-out")]
    pub out: PathBuf,
    /// A faster, smaller run (used by CI).
    #[arg(long)]
    pub quick: bool,
}

/// Runs `trihands demo`.
pub fn run(args: &DemoArgs) -> Result<()> {
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let mut report = String::from("# trihands demo report\n\n");
    let start = Instant::now();
    let stages: [(&str, StageFn); 3] = [
        ("geometry: fisheye → extent-matched pinhole", geometry_stage),
        ("triangulation: synthetic multi-view take → 3-D hands", triangulation_stage),
        ("mano: IK fit to the triangulated right hand → human tool frames", mano_stage),
    ];
    let mut state = DemoState::default();
    for (index, (name, stage)) in stages.iter().enumerate() {
        eprintln!("[{}/{}] {name}", index + 1, stages.len());
        let t = Instant::now();
        let section = stage(args, &mut state).with_context(|| format!("demo stage `{name}`"))?;
        writeln!(report, "## {}. {name}\n\n{section}\n_{:.2} s_\n", index + 1, t.elapsed().as_secs_f64())?;
    }
    writeln!(report, "Total: {:.1} s", start.elapsed().as_secs_f64())?;
    let report_path = args.out.join("report.md");
    crate::cmd::write_atomic(&report_path, report.as_bytes())?;
    println!("{report}");
    println!("report written to {}", report_path.display());
    Ok(())
}

type StageFn = fn(&DemoArgs, &mut DemoState) -> Result<String>;

/// What one stage hands to the next.
#[derive(Default)]
struct DemoState {
    /// Right-hand joints per frame in the ego camera frame (Ego-Exo4D order), from triangulation.
    right_hand_in_camera: Vec<[Option<Vector3<f64>>; 21]>,
}

/// The synthetic MANO model (MANO's layout, made-up values) bundled for the demo; users pass their own.
const SYNTHETIC_MANO_NPZ: &[u8] = include_bytes!("../../../../fixtures/mano/synthetic_mano_right.npz");

/// The Aria RGB camera of the MPS sample at 1408² (cameras.md §4.1), the human's head-mounted fisheye.
pub fn aria_rgb_1408() -> Result<Fisheye624> {
    Ok(Fisheye624::new(
        [
            609.099, 714.494, 705.405, 0.41535, -0.46661, 0.03941, 1.30498, -1.76827, 0.65260, 7.80e-5, 6.02e-4,
            -1.115e-3, 6.17e-4, -2.339e-3, 1.661e-3,
        ],
        ImageSize::new(1408, 1408),
        1.0,
        Some(707.5),
    )?)
}

/// A RealSense-D435i-like robot head camera (640×480, f = 616 px).
pub fn robot_head_camera() -> Result<Pinhole> {
    Ok(Pinhole::new(616.0, 616.0, 319.5, 239.5, ImageSize::new(640, 480))?)
}

/// Renders a tabletop plane `depth_m` in front of a camera: 5 cm checker tiles with three coloured discs.
pub fn render_tabletop(camera: &dyn CameraModel, depth_m: f64) -> RgbImage {
    let size = camera.image_size();
    let discs = [
        (Vector2::new(0.08, 0.03), 0.04, [220u8, 60, 40]),
        (Vector2::new(-0.12, -0.06), 0.05, [40, 160, 70]),
        (Vector2::new(0.0, 0.12), 0.03, [50, 80, 220]),
    ];
    let mut image = RgbImage::new(size.width, size.height);
    for (x, y, pixel) in image.enumerate_pixels_mut() {
        let Some(ray) = camera.unproject(&Vector2::new(f64::from(x), f64::from(y))) else { continue };
        let hit = ray * depth_m;
        let p = Vector2::new(hit.x, hit.y);
        let colour = discs.iter().find(|(c, r, _)| (p - c).norm() < *r).map(|d| d.2).unwrap_or_else(|| {
            let tile = ((p.x / 0.05).floor() as i64 + (p.y / 0.05).floor() as i64).rem_euclid(2);
            if tile == 0 { [235, 225, 200] } else { [90, 70, 60] }
        });
        *pixel = Rgb(colour);
    }
    image
}

fn geometry_stage(args: &DemoArgs, _state: &mut DemoState) -> Result<String> {
    let human = aria_rgb_1408()?;
    let robot = robot_head_camera()?;
    let depth_human = 0.45;
    let fisheye = render_tabletop(&human, depth_human);
    let out = args.out.join("geometry");
    std::fs::create_dir_all(&out)?;
    save_png(&fisheye, &out.join("human_fisheye.png"))?;

    // The human view undistorted into a pinhole with the robot camera's field of view (extent matching).
    let size = if args.quick { ImageSize::new(320, 240) } else { ImageSize::new(640, 480) };
    let matched = extent::extent_matched_pinhole(&robot, size)?;
    let t = Instant::now();
    let table = RemapTable::build(&human, &matched, &Rotation3::identity());
    let prepared = table.prepare(human.image_size(), Interpolation::OpenCvLinear);
    let build_ms = t.elapsed().as_secs_f64() * 1e3;
    let t = Instant::now();
    let undistorted = prepared.apply(&fisheye)?;
    let apply_ms = t.elapsed().as_secs_f64() * 1e3;
    save_png(&undistorted, &out.join("human_extent_matched.png"))?;

    // A wide pinhole view of the same frame, for comparison.
    let wide = extent::pinhole_for_fov_along(size, 100f64.to_radians(), Axis::Horizontal)?;
    let wide_view =
        RemapTable::build(&human, &wide, &Rotation3::identity()).apply(&fisheye, Interpolation::Bilinear)?;
    save_png(&wide_view, &out.join("human_pinhole_100deg.png"))?;

    // Where the robot must see the scene so that objects fill the same fraction of its image as in the
    // human's undistorted 100° view: z_robot = z_human·(H_c/f_c)·(f_s/H_s).
    let depth_robot = extent::extent_matched_depth(depth_human, &wide, &robot, Axis::Vertical);
    let robot_view = render_tabletop(&robot, depth_robot);
    save_png(&robot_view, &out.join("robot_at_matched_depth.png"))?;

    let centre_ray = human.unproject(&Vector2::new(714.494, 705.405)).unwrap_or_else(Vector3::z);
    let (hfov, vfov) = robot.field_of_view();
    Ok(format!(
        "Human camera: Aria RGB Fisheye624 1408×1408 (valid up to {:.1}° off axis; centre ray {:.3?}).  \n\
         Robot camera: pinhole 640×480, f = 616 px ({:.1}° × {:.1}°).  \n\
         Extent-matched human pinhole {}×{}: fx = {:.1}, fy = {:.1}; map built in {build_ms:.1} ms, applied in {apply_ms:.1} ms.  \n\
         A table {depth_human} m from the human camera, seen in its 100° undistorted view (f = {:.1} px), fills the same \
         image fraction as the same table {depth_robot:.3} m from the robot camera (extent-matched depth).  \n\
         Images: `geometry/human_fisheye.png`, `geometry/human_extent_matched.png`, `geometry/human_pinhole_100deg.png`, \
         `geometry/robot_at_matched_depth.png`.\n",
        human.max_valid_angle().to_degrees(),
        centre_ray.as_slice(),
        hfov.to_degrees(),
        vfov.to_degrees(),
        matched.size.width,
        matched.size.height,
        matched.fx,
        matched.fy,
        wide.fy,
    ))
}

fn save_png(image: &RgbImage, path: &Path) -> Result<()> {
    let mut bytes = Vec::new();
    image.write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png)?;
    crate::cmd::write_atomic(path, &bytes)
}

fn triangulation_stage(args: &DemoArgs, state: &mut DemoState) -> Result<String> {
    use trihands_triangulation::synthetic::{SceneConfig, generate};
    use trihands_triangulation::{TakeConfig, pipeline, triangulate_take};

    let frames = if args.quick { 60 } else { 300 };
    let scene = generate(&SceneConfig::noisy_with_outliers(frames, 11))?;
    let t = Instant::now();
    let result = triangulate_take(&scene.take, &TakeConfig::default())?;
    let secs = t.elapsed().as_secs_f64();
    // Rows are frame-major with the right hand first, like the ground truth.
    let pairs = result.rows.iter().enumerate().filter_map(|(i, row)| {
        scene.ground_truth.get(i / 2).map(|truth| (&row.joints_world, &truth[row.hand.index()]))
    });
    let (mpjpe_m, joints) = pipeline::mpjpe(pairs);
    state.right_hand_in_camera = result
        .rows
        .iter()
        .filter(|row| row.hand == trihands_triangulation::Hand::Right && row.joints_ego.iter().all(Option::is_some))
        .map(|row| row.joints_ego)
        .collect();
    let summary = &result.summary;
    let out = args.out.join("triangulation");
    std::fs::create_dir_all(&out)?;
    crate::cmd::write_atomic(&out.join("summary.json"), serde_json::to_string_pretty(summary)?.as_bytes())?;
    Ok(format!(
        "Synthetic take: {} frames, {} cameras (Aria Fisheye624 ego on a moving head + GoPro-like exo), σ = 1 px, \
         ~10 % gross outliers (isolated, second-person hands, left/right swaps).  \n\
         Hand-frames: {} in, {} triangulated, {} interpolated, dropped {:?}; subset sizes {:?}.  \n\
         MPJPE against ground truth: {:.2} mm over {joints} joints; median reprojection {:.2} px; \
         Huber cost {:.1} → {:.1} after refinement; {:.0} frames/s.  \n\
         Summary: `triangulation/summary.json`.\n",
        summary.frames_in,
        result.camera_names.len(),
        summary.hand_frames_in,
        summary.hand_frames_triangulated,
        summary.hand_frames_interpolated,
        summary.dropped,
        summary.camera_count_histogram,
        mpjpe_m * 1e3,
        summary.reprojection_px.p50,
        summary.huber_cost_dlt,
        summary.huber_cost_refined,
        summary.frames_in as f64 / secs,
    ))
}

fn mano_stage(args: &DemoArgs, state: &mut DemoState) -> Result<String> {
    use trihands_mano::ik::initial_guess;
    use trihands_mano::{BatchSummary, IkOptions, IkSolver, IkTarget, KeypointOrder, ManoModel, tool};

    let out = args.out.join("mano");
    std::fs::create_dir_all(&out)?;
    let model_path = out.join("synthetic_mano_right.npz");
    crate::cmd::write_atomic(&model_path, SYNTHETIC_MANO_NPZ)?;
    let model = ManoModel::load(&model_path)?;
    let targets: Vec<IkTarget> = state
        .right_hand_in_camera
        .iter()
        .map(|joints| IkTarget::from_points(joints, KeypointOrder::EgoExo4d))
        .collect();
    let first = targets.first().context("triangulation produced no complete right-hand frame")?;
    let options = IkOptions { fit_shape: true, ..IkOptions::default() };
    let start = initial_guess(&model, first, options.flat_hand_mean)?;
    let solver = IkSolver::new(&model, options)?;
    let t = Instant::now();
    let fits = solver.fit_sequence(&targets, &start, |_| {})?;
    let secs = t.elapsed().as_secs_f64();
    let summary = BatchSummary::new(&fits);
    let params: Vec<_> = fits.iter().map(|f| f.params.clone()).collect();
    let camera_from_tool = tool::tcp_poses(&model, &params)?;
    let positions: Vec<[f64; 3]> = camera_from_tool.iter().map(|p| p.translation.vector.into()).collect();
    crate::cmd::write_atomic(&out.join("camera_from_tool.json"), serde_json::to_string(&positions)?.as_bytes())?;
    let travel: f64 = positions.windows(2).map(|w| (Vector3::from(w[1]) - Vector3::from(w[0])).norm()).sum();
    Ok(format!(
        "Fitted the synthetic MANO model (MANO layout, made-up values; pass your own MANO_RIGHT file to \
         `trihands mano fit`) to {} frames of the triangulated right hand, shape and pose free, warm-started \
         frame to frame: mean keypoint error {:.2} mm → {:.2} mm (median {:.2} mm; the synthetic skeleton is \
         not a MANO hand, so a few mm remain), {:.0} % converged, {:.0} frames/s.  \n\
         Human tool frame (middle-finger proximal joint ∘ fixed rotation) travels {:.3} m in the camera frame.  \n\
         Poses: `mano/camera_from_tool.json`.\n",
        summary.frames,
        summary.mean_initial_error * 1e3,
        summary.mean_error * 1e3,
        summary.median_error * 1e3,
        summary.converged_fraction * 100.0,
        summary.frames as f64 / secs,
        travel,
    ))
}
