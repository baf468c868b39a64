//! Undistorts a (synthetic) Aria RGB fisheye frame into the pinhole that matches a robot camera's field
//! of view, and prints where the robot must see the scene so that objects fill the same image fraction.
//!
//! `cargo run -p trihands-examples --example undistort_aria -- [OUT_DIR]`

use anyhow::Result;
use image::{Rgb, RgbImage};
use nalgebra::{Rotation3, Vector2};
use trihands_geometry::extent::{self, Axis};
use trihands_geometry::undistort::{Interpolation, RemapTable};
use trihands_geometry::{CameraModel, ImageSize, Pinhole};

fn main() -> Result<()> {
    run(&std::env::args().nth(1).unwrap_or_else(|| "example-out".to_owned()))
}

fn run(out: &str) -> Result<()> {
    std::fs::create_dir_all(out)?;

    // The real Aria RGB calibration of the MPS sample, at 1408² (raw orientation).
    let aria = trihands_geometry::calib::aria::mps_sample_rgb_1408()?;
    let robot = Pinhole::new(616.0, 616.0, 319.5, 239.5, ImageSize::new(640, 480))?;

    // A checkerboard 0.5 m in front of the head camera, seen through the fisheye.
    let frame = RgbImage::from_fn(1408, 1408, |x, y| {
        let Some(ray) = aria.unproject(&Vector2::new(f64::from(x), f64::from(y))) else { return Rgb([0, 0, 0]) };
        let (u, v) = (ray.x * 0.5 / 0.04, ray.y * 0.5 / 0.04);
        if (u.floor() as i64 + v.floor() as i64).rem_euclid(2) == 0 { Rgb([230, 230, 230]) } else { Rgb([40, 40, 40]) }
    });

    // The human view as a 100°-wide pinhole (what the policy sees after undistortion), and the same frame
    // cut to the robot camera's field of view.
    let human_pinhole = extent::pinhole_for_fov_along(ImageSize::new(640, 480), 100f64.to_radians(), Axis::Horizontal)?;
    let robot_fov = extent::extent_matched_pinhole(&robot, ImageSize::new(640, 480))?;
    for (name, target) in [("aria_pinhole_100deg", &human_pinhole), ("aria_robot_fov", &robot_fov)] {
        let map = RemapTable::build(&aria, target, &Rotation3::identity())
            .prepare(aria.image_size(), Interpolation::OpenCvLinear);
        map.apply(&frame)?.save(format!("{out}/{name}.png"))?;
    }
    frame.save(format!("{out}/aria_fisheye.png"))?;

    // Objects 0.5 m from the human camera fill the same fraction of the robot image at z_robot.
    let z = extent::extent_matched_depth(0.5, &human_pinhole, &robot, Axis::Vertical);
    println!(
        "human pinhole: fx = {:.1}, fy = {:.1}; a table 0.5 m from the human camera looks the same size to the robot at {z:.3} m",
        human_pinhole.fx, human_pinhole.fy
    );
    println!("images written to {out}/");
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn writes_the_three_views() {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().to_str().unwrap();
        super::run(out).unwrap();
        for name in ["aria_fisheye", "aria_pinhole_100deg", "aria_robot_fov"] {
            let img = image::open(tmp.path().join(format!("{name}.png"))).unwrap();
            assert!(img.width() > 0 && img.height() > 0, "{name}");
        }
    }
}
