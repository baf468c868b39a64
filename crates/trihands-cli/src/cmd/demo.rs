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
    let stages: [(&str, StageFn); 1] = [("geometry: fisheye → extent-matched pinhole", geometry_stage)];
    for (index, (name, stage)) in stages.iter().enumerate() {
        eprintln!("[{}/{}] {name}", index + 1, stages.len());
        let t = Instant::now();
        let section = stage(args).with_context(|| format!("demo stage `{name}`"))?;
        writeln!(report, "## {}. {name}\n\n{section}\n_{:.2} s_\n", index + 1, t.elapsed().as_secs_f64())?;
    }
    writeln!(report, "Total: {:.1} s", start.elapsed().as_secs_f64())?;
    let report_path = args.out.join("report.md");
    crate::cmd::write_atomic(&report_path, report.as_bytes())?;
    println!("{report}");
    println!("report written to {}", report_path.display());
    Ok(())
}

type StageFn = fn(&DemoArgs) -> Result<String>;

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

fn geometry_stage(args: &DemoArgs) -> Result<String> {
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
