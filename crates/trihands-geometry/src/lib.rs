//! # trihands-geometry
//!
//! The bottom layer of trihands: rigid transforms, rotation conversions, camera models with analytic
//! Jacobians, readers for real calibration files (Ego-Exo4D / Project Aria MPS), fisheye → pinhole
//! undistortion maps, and the paper's image-space scale alignment ("extent matching").
//!
//! Conventions (see `docs/ARCHITECTURE.md` and the module docs):
//! * Transforms are named `b_from_a`: `world_from_camera * point_in_camera = point_in_world`.
//! * Pixel coordinates: integer `(u, v)` is the *centre* of a pixel; an image covers
//!   `[-0.5, W-0.5] × [-0.5, H-0.5]`.
//! * Camera frame: x along increasing u, y along increasing v, z forward.
//! * Units: metres, radians, pixels.
//!
//! # Features
//! The core — [`transform`], [`rotation`], [`camera`], [`extent`], [`output`] and the camera fitting
//! helpers of [`calib`] — needs only nalgebra and thiserror. The rest is behind features, all on by default
//! (`default-features = false` gives the core):
//!
//! | Feature | Adds | Dependencies |
//! |---|---|---|
//! | `serde` | `Serialize`/`Deserialize` for the camera models, [`ImageSize`], `extent::Axis` and [`Pose`] | serde |
//! | `calib` | the Ego-Exo4D / Aria file readers of [`calib`] | csv, serde_json |
//! | `undistort` | module `undistort`: remap tables and RGB8 undistortion | image, rayon |
//! | `integrity` | module `integrity`: SHA-256 checksums of files | sha2 |
//!
//! # Examples
//! ## A pose chain
//! Name every transform `b_from_a`; products then cancel the inner frame names.
//! ```
//! use nalgebra::{Point3, Translation3, UnitQuaternion};
//! use trihands_geometry::Pose;
//! use trihands_geometry::transform::{between, se3_exp, se3_log};
//!
//! let world_from_head = Pose::from_parts(Translation3::new(0.0, 0.0, 1.6), UnitQuaternion::identity());
//! let head_from_camera =
//!     Pose::from_parts(Translation3::new(0.0, 0.05, 0.0), UnitQuaternion::from_euler_angles(0.0, 0.3, 0.0));
//! let world_from_camera = world_from_head * head_from_camera;
//!
//! let hand_in_camera = Point3::new(0.1, 0.2, 0.5);
//! let hand_in_world = world_from_camera * hand_in_camera;
//! assert!((world_from_camera.inverse() * hand_in_world - hand_in_camera).norm() < 1e-12);
//!
//! // The pose of one frame seen from another, and the SE(3) exp/log pair (Sophus order [υ, ω]).
//! let camera_from_head = between(&world_from_camera, &world_from_head);
//! assert!((camera_from_head * head_from_camera).translation.vector.norm() < 1e-12);
//! let back = se3_exp(&se3_log(&world_from_camera));
//! assert!((back.translation.vector - world_from_camera.translation.vector).norm() < 1e-12);
//! ```
//!
//! ## Rotations
//! ```
//! use nalgebra::Vector3;
//! use trihands_geometry::rotation::{
//!     quat_from_wxyz, quat_to_xyzw, rotation_from_6d, rotation_from_axis_angle, rotation_to_6d,
//! };
//!
//! // Quaternions from files are checked to be unit length: [w, x, y, z] (Aria JSON) or [x, y, z, w] (CSV).
//! let q = quat_from_wxyz([0.0, 0.0, 0.0, 1.0]).unwrap();
//! assert_eq!(quat_to_xyzw(&q), [0.0, 0.0, 1.0, 0.0]);
//! assert!(quat_from_wxyz([2.0, 0.0, 0.0, 0.0]).is_err());
//!
//! // The continuous 6D representation round-trips.
//! let r = rotation_from_axis_angle(&Vector3::new(0.1, -0.4, 0.8));
//! let back = rotation_from_6d(&rotation_to_6d(&r)).unwrap();
//! assert!(r.angle_to(&back) < 1e-12);
//! ```
//!
//! ## Project and unproject with each camera model
//! `project` gives `None` outside a model's valid field of view; `unproject` returns the ray `(x/z, y/z, 1)`.
//! ```
//! use nalgebra::{Vector2, Vector3};
//! use trihands_geometry::{AnyCamera, BrownConrady, CameraModel, Fisheye624, ImageSize, KannalaBrandt, Pinhole};
//!
//! let size = ImageSize::new(640, 480);
//! let pinhole = Pinhole::new(500.0, 500.0, 319.5, 239.5, size).unwrap();
//! let brown = BrownConrady::new(500.0, 500.0, 319.5, 239.5, [-0.1, 0.01, 0.0005, -0.0002, 0.0], size).unwrap();
//! let kannala = KannalaBrandt::new(300.0, 300.0, 319.5, 239.5, [0.05, -0.01, 0.002, 0.0], size).unwrap();
//! // Aria's 15 parameters: f, cx, cy, k0..k5, p0, p1, s0..s3; then max angle and valid radius.
//! let mut aria = [0.0; 15];
//! aria[..3].copy_from_slice(&[240.0, 319.5, 239.5]);
//! aria[3] = -0.02;
//! let fisheye = Fisheye624::new(aria, size, 1.4, Some(330.0)).unwrap();
//!
//! let cameras: [AnyCamera; 4] = [pinhole.into(), brown.into(), kannala.into(), fisheye.into()];
//! let point_in_camera = Vector3::new(0.2, -0.1, 1.5);
//! for camera in &cameras {
//!     let pixel = camera.project(&point_in_camera).expect("in front of the camera");
//!     let ray = camera.unproject(&pixel).unwrap();
//!     assert!((ray * point_in_camera.z - point_in_camera).norm() < 1e-6, "{}", camera.model_name());
//!     // Analytic Jacobian ∂pixel/∂point alongside.
//!     let (same, _jacobian) = camera.project_with_jacobian(&point_in_camera).unwrap();
//!     assert!((same - pixel).norm() < 1e-9);
//! }
//! // Behind the camera: no pixel (never NaN).
//! assert!(cameras.iter().all(|c| c.project(&Vector3::new(0.0, 0.0, -1.0)).is_none()));
//! // The principal point looks straight ahead.
//! assert_eq!(cameras[0].unproject(&Vector2::new(319.5, 239.5)), Some(Vector3::new(0.0, 0.0, 1.0)));
//! ```
//!
//! ## Read an Ego-Exo4D / Aria calibration (feature `calib`)
//! ```
//! # #[cfg(feature = "calib")]
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! use nalgebra::Point3;
//! use trihands_geometry::calib::{self, CalibrationFile};
//! use trihands_geometry::{CameraModel, ImageSize};
//!
//! let dir = std::env::temp_dir().join(format!("trihands-geometry-doc-{}", std::process::id()));
//! std::fs::create_dir_all(&dir)?;
//!
//! // An Ego-Exo4D `gopro_calibs.csv` (one exo camera, OpenCV fisheye intrinsics, world_from_camera).
//! let gopro = dir.join("gopro_calibs.csv");
//! std::fs::write(&gopro, "\
//! cam_uid,graph_uid,tx_world_cam,ty_world_cam,tz_world_cam,qx_world_cam,qy_world_cam,qz_world_cam,qw_world_cam,\
//! image_width,image_height,intrinsics_type,intrinsics_0,intrinsics_1,intrinsics_2,intrinsics_3,intrinsics_4,\
//! intrinsics_5,intrinsics_6,intrinsics_7,start_frame_idx,end_frame_idx
//! cam01,g0,1.69,0.55,-0.12,-0.437056,-0.661141,0.501553,0.346871,3840,2160,KANNALABRANDTK3,\
//! 1761.28,1761.28,1920.0,1080.0,0.0369,0.0571,-0.0572,0.0185,-1,-1
//! ")?;
//! let rows = calib::gopro::read_gopro_calibs(&gopro)?;
//! let cam01 = &rows[0];
//! let point_in_world = cam01.world_from_camera * Point3::new(0.0, 0.0, 2.0);
//! let pixel = cam01.camera.project(&(cam01.camera_from_world() * point_in_world).coords).unwrap();
//! assert!((pixel.x - 1920.0).abs() < 1e-6 && (pixel.y - 1080.0).abs() < 1e-6);
//!
//! // An Aria device calibration (JSON, `CameraCalibrations[]`, device_from_camera); the RGB camera's image
//! // size and validity limits are the defaults of its label (2880², 1.0 rad, 1415 px).
//! let device = dir.join("device_calibration.json");
//! std::fs::write(&device, r#"{"CameraCalibrations": [{
//!     "Label": "camera-rgb",
//!     "Projection": {"Name": "FisheyeRadTanThinPrism", "Params": [1218.2, 1442.8, 1442.8,
//!         0.41535, -0.46661, 0.03941, 1.30498, -1.76827, 0.6526, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]},
//!     "T_Device_Camera": {"Translation": [-0.0044, -0.0119, -0.005], "UnitQuaternion": [1.0, [0.0, 0.0, 0.0]]}
//! }]}"#)?;
//! // `read_calibration_file` works out which of the four file kinds a path is.
//! let CalibrationFile::AriaDevice(cameras) = calib::read_calibration_file(&device)? else { unreachable!() };
//! let rgb = &cameras[0];
//! assert_eq!(rgb.camera.image_size(), ImageSize::new(2880, 2880));
//! // Frames decoded at 1408² get the VRS data provider's rescale.
//! let at_1408 = calib::fit_to_image_size(&rgb.camera, ImageSize::new(1408, 1408))?;
//! assert_eq!(at_1408.model_name(), "fisheye624");
//! # std::fs::remove_dir_all(&dir)?;
//! # Ok(())
//! # }
//! # #[cfg(not(feature = "calib"))]
//! # fn main() {}
//! ```
//!
//! ## Build and apply an undistortion map (feature `undistort`)
//! ```
//! # #[cfg(feature = "undistort")]
//! # fn main() {
//! use image::{Rgb, RgbImage};
//! use nalgebra::Rotation3;
//! use trihands_geometry::undistort::{Interpolation, RemapTable, estimate_new_camera_matrix};
//! use trihands_geometry::{ImageSize, KannalaBrandt};
//!
//! let size = ImageSize::new(160, 120);
//! let fisheye = KannalaBrandt::new(70.0, 70.0, 79.5, 59.5, [0.05, -0.01, 0.002, 0.0], size).unwrap();
//! // The pinhole OpenCV's estimateNewCameraMatrixForUndistortRectify picks (balance 0: widest view).
//! let target = estimate_new_camera_matrix(&fisheye, 0.0, None, 1.0).unwrap();
//! // Build once per camera pair, prepare once per source size, apply per frame.
//! let table = RemapTable::build(&fisheye, &target, &Rotation3::identity());
//! let remap = table.prepare(size, Interpolation::OpenCvLinear);
//! let frame = RgbImage::from_pixel(160, 120, Rgb([200, 100, 50]));
//! let undistorted = remap.apply(&frame).unwrap();
//! assert_eq!(undistorted.dimensions(), (160, 120));
//! assert_eq!(undistorted.get_pixel(80, 60), &Rgb([200, 100, 50]));
//! # }
//! # #[cfg(not(feature = "undistort"))]
//! # fn main() {}
//! ```
//!
//! ## Extent matching
//! The depth at which an object fills the same fraction of the robot's image as it does of the human's.
//! ```
//! use trihands_geometry::extent::{Axis, extent_matched_depth, extent_matched_pinhole, field_of_view};
//! use trihands_geometry::{ImageSize, Pinhole};
//!
//! let robot = Pinhole::centered(690.0, 627.0, ImageSize::new(1280, 720)).unwrap();
//! let human = Pinhole::centered(300.0, 300.0, ImageSize::new(448, 448)).unwrap();
//! let z_robot = extent_matched_depth(0.5, &human, &robot, Axis::Vertical);
//! // Same angular extent: size/z spans the same share of each camera's vertical field of view.
//! let share = |z: f64, c: &Pinhole| (0.1 / z) * c.fy / f64::from(c.size.height);
//! assert!((share(0.5, &human) - share(z_robot, &robot)).abs() < 1e-12);
//!
//! // Or undistort the human view into a pinhole with the robot camera's fields of view.
//! let matched = extent_matched_pinhole(&robot, ImageSize::new(448, 448)).unwrap();
//! assert!((field_of_view(&matched, Axis::Horizontal) - field_of_view(&robot, Axis::Horizontal)).abs() < 1e-12);
//! ```
//!
//! ## Checksums and output locks (feature `integrity` for checksums)
//! ```
//! # #[cfg(feature = "integrity")]
//! # fn main() -> std::io::Result<()> {
//! use trihands_geometry::integrity::{is_sha256_hex, sha256_hex};
//! use trihands_geometry::output::{OutputLock, unsafe_output_reason};
//!
//! assert!(is_sha256_hex(&sha256_hex(b"abc")));
//! let out = std::env::temp_dir().join(format!("trihands-geometry-doc-lock-{}", std::process::id()));
//! assert_eq!(unsafe_output_reason(&out)?, None); // absent: may be written
//! let lock = OutputLock::acquire(&out, "write")?; // one writer at a time
//! assert!(OutputLock::acquire(&out, "write").is_err());
//! drop(lock);
//! # Ok(())
//! # }
//! # #[cfg(not(feature = "integrity"))]
//! # fn main() {}
//! ```

pub mod error;
pub mod rotation;
pub mod transform;

pub use error::GeometryError;
pub use transform::Pose;
pub mod camera;

pub use camera::{AnyCamera, BrownConrady, CameraModel, Fisheye624, ImageSize, KannalaBrandt, Pinhole};
pub mod calib;
pub mod extent;
#[cfg(feature = "integrity")]
pub mod integrity;
pub mod output;
#[cfg(feature = "undistort")]
pub mod undistort;

// The README's examples run as doctests too.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctests;
