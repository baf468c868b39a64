//! Project Aria calibration manipulations: rescale/crop (2880 → 1408) and the 90° clockwise turn that makes
//! raw sideways RGB frames upright (projectaria_tools `rescale`, `rotate_camera_calib_cw90deg`; cameras.md §3.4).

use nalgebra::{Rotation3, Vector3};

use super::{CameraModel, Fisheye624, ImageSize, Pinhole};
use crate::error::Result;

/// The VRS data provider's RGB rescale: 2880² → 1408² with scale 0.5 after removing a (32, 32) offset.
pub const ARIA_RGB_1408_RESCALE: (ImageSize, f64, [f64; 2]) = (ImageSize::new(1408, 1408), 0.5, [32.0, 32.0]);

/// Aria's `CameraCalibration.rescale(new_size, scale, offset)`: c ← c − offset, then f ← s·f and
/// c ← s·(c + 0.5) − 0.5; distortion unchanged; valid radius scaled.
pub fn rescale_fisheye624(
    camera: &Fisheye624,
    new_size: ImageSize,
    scale: f64,
    offset: [f64; 2],
) -> Result<Fisheye624> {
    let mut p = *camera.params();
    p[0] *= scale;
    p[1] = scale * (p[1] - offset[0] + 0.5) - 0.5;
    p[2] = scale * (p[2] - offset[1] + 0.5) - 0.5;
    Fisheye624::new(p, new_size, camera.max_solid_angle(), camera.valid_radius().map(|r| r * scale))
}

/// Turns a calibration by 90° clockwise, returning the new camera and `camera_from_rotated`, the rotation
/// to compose on the right of the old `device_from_camera` (Aria: T_Device_Camera · Rz(−π/2)).
/// Pixel (u, v) of the raw image becomes (H−1−v, u).
pub fn rotate_fisheye624_cw90(camera: &Fisheye624) -> Result<(Fisheye624, Rotation3<f64>)> {
    let p = camera.params();
    let size = camera.image_size();
    let h = f64::from(size.height);
    let rotated =
        [p[0], h - 1.0 - p[2], p[1], p[3], p[4], p[5], p[6], p[7], p[8], -p[10], p[9], -p[13], -p[14], p[11], p[12]];
    let new = Fisheye624::new(
        rotated,
        ImageSize::new(size.height, size.width),
        camera.max_solid_angle(),
        camera.valid_radius(),
    )?;
    Ok((new, camera_from_rotated_cw90()))
}

/// The pinhole counterpart of [`rotate_fisheye624_cw90`]: [fx, fy, cx, cy] → [fy, fx, H−1−cy, cx].
pub fn rotate_pinhole_cw90(camera: &Pinhole) -> Result<(Pinhole, Rotation3<f64>)> {
    let h = f64::from(camera.size.height);
    let new = Pinhole::new(
        camera.fy,
        camera.fx,
        h - 1.0 - camera.cy,
        camera.cx,
        ImageSize::new(camera.size.height, camera.size.width),
    )?;
    Ok((new, camera_from_rotated_cw90()))
}

fn camera_from_rotated_cw90() -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::z_axis(), -std::f64::consts::FRAC_PI_2)
}
