//! `trihands undistort`: resamples images of a calibrated camera into a centred pinhole with a chosen field
//! of view (the extent-matched view of the paper's image-space scale alignment).
//!
//! * The camera is looked up by label (`cam01`, `camera-rgb`, …) in any file `trihands calib show` reads;
//!   for `online_calibration.jsonl` the first line's cameras are used.
//! * When the images are smaller than the calibration, the camera is rescaled to them
//!   (`trihands_geometry::calib::fit_to_image_size`: Aria 2880 → 1408/704 with the VRS (32, 32) offset, else a
//!   uniform scale).
//! * `--fov` is the full field of view along `--fov-axis` (horizontal by default) of a square-pixel pinhole
//!   of `--size`, centred at ((W−1)/2, (H−1)/2).
//! * `--rotate-upright` turns the output 90° clockwise relative to the raw sensor (the upright view of the
//!   sideways-mounted Aria RGB camera); the input must be in the raw orientation of the calibration.
//! * `--interp opencv` is OpenCV's fixed-point INTER_LINEAR (the default), `bilinear` exact float weights,
//!   `nearest` nearest neighbour. Pixels without a valid source are black.
//! * A directory input processes every `.png`/`.jpg`/`.jpeg` in it (sorted, in parallel, with a progress
//!   bar) into the output directory under the same names. Outputs are written atomically (temporary file
//!   in the same directory, then rename); the format follows the output extension.

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::Rotation3;
use rayon::prelude::*;
use trihands_geometry::calib::{fit_to_image_size, read_calibration_file};
use trihands_geometry::extent::{Axis, pinhole_for_fov_along};
use trihands_geometry::undistort::{Interpolation, PreparedRemap, RemapTable, upright_rotation};
use trihands_geometry::{CameraModel, ImageSize};

/// Arguments of `trihands undistort`.
#[derive(clap::Args, Debug)]
pub struct UndistortArgs {
    /// Calibration file (gopro_calibs.csv, online_calibration.jsonl, Aria device calibration JSON).
    #[arg(long)]
    pub calib: PathBuf,
    /// Camera label in the calibration file (e.g. cam01, camera-rgb).
    #[arg(long)]
    pub camera: String,
    /// Full field of view of the output pinhole along --fov-axis, in degrees.
    #[arg(long, value_parser = super::limits::f64_in(0.0, true, 179.0))]
    pub fov: f64,
    /// Which output axis --fov spans.
    #[arg(long, value_enum, default_value_t = FovAxis::Horizontal)]
    pub fov_axis: FovAxis,
    /// Output image size, WxH (e.g. 1280x720).
    #[arg(long, value_parser = parse_size)]
    pub size: ImageSize,
    /// Turn the output 90° clockwise (upright view of the raw sideways Aria RGB frames).
    #[arg(long)]
    pub rotate_upright: bool,
    /// Interpolation.
    #[arg(long, value_enum, default_value_t = Interp::Opencv)]
    pub interp: Interp,
    /// Input image, or a directory of images.
    pub input: PathBuf,
    /// Output image, or a directory (created if needed).
    pub output: PathBuf,
}

/// The output axis the field of view applies to.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum FovAxis {
    /// Along the image width.
    Horizontal,
    /// Along the image height.
    Vertical,
}

/// Interpolation choices on the command line.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Interp {
    /// cv2.remap INTER_LINEAR, bit-exact fixed point.
    Opencv,
    /// Float bilinear.
    Bilinear,
    /// Nearest neighbour.
    Nearest,
}

impl From<Interp> for Interpolation {
    fn from(i: Interp) -> Self {
        match i {
            Interp::Opencv => Self::OpenCvLinear,
            Interp::Bilinear => Self::Bilinear,
            Interp::Nearest => Self::Nearest,
        }
    }
}

/// Largest output width or height accepted by `--size`.
const MAX_SIDE: u32 = 16_384;

fn parse_size(text: &str) -> Result<ImageSize, String> {
    let (w, h) = text.split_once(['x', 'X', '×']).ok_or_else(|| format!("expected WxH, got {text:?}"))?;
    let dim =
        |s: &str| {
            s.trim().parse::<u32>().ok().filter(|&v| (1..=MAX_SIDE).contains(&v)).ok_or_else(|| {
                format!("bad size {text:?}: width and height must be whole numbers from 1 to {MAX_SIDE}")
            })
        };
    Ok(ImageSize::new(dim(w)?, dim(h)?))
}

/// Runs `trihands undistort`.
pub fn run(args: &UndistortArgs) -> anyhow::Result<()> {
    let jobs = plan_jobs(&args.input, &args.output)?;
    let Some((first_in, _)) = jobs.first() else {
        bail!("no .png/.jpg/.jpeg images in {}", args.input.display());
    };
    let (w, h) = image::image_dimensions(first_in).with_context(|| format!("reading {}", first_in.display()))?;
    let source_size = ImageSize::new(w, h);

    let file = read_calibration_file(&args.calib).with_context(|| format!("reading {}", args.calib.display()))?;
    let cameras = file.cameras();
    let Some(named) = cameras.iter().find(|c| c.label == args.camera) else {
        let labels: Vec<&str> = cameras.iter().map(|c| c.label.as_str()).collect();
        bail!("no camera {:?} in {} (it has: {})", args.camera, args.calib.display(), labels.join(", "));
    };
    let calibrated = named.camera.image_size();
    let camera = fit_to_image_size(&named.camera, source_size).with_context(|| {
        format!("fitting {} to the {}x{} images", args.camera, source_size.width, source_size.height)
    })?;
    if calibrated != source_size {
        eprintln!(
            "note: {} is calibrated at {}x{}; rescaled to the {}x{} input",
            args.camera, calibrated.width, calibrated.height, source_size.width, source_size.height
        );
    }

    let axis = match args.fov_axis {
        FovAxis::Horizontal => Axis::Horizontal,
        FovAxis::Vertical => Axis::Vertical,
    };
    let target = pinhole_for_fov_along(args.size, args.fov.to_radians(), axis)?;
    let rotation = if args.rotate_upright { upright_rotation() } else { Rotation3::identity() };
    let remap = RemapTable::build(&camera, &target, &rotation).prepare(source_size, args.interp.into());

    let progress = if jobs.len() > 1 {
        let bar = ProgressBar::new(jobs.len() as u64);
        bar.set_style(
            ProgressStyle::with_template("{bar:40} {pos}/{len} images [{elapsed_precise} < {eta_precise}]")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        bar
    } else {
        ProgressBar::hidden()
    };
    jobs.par_iter().try_for_each(|(input, output)| {
        undistort_one(&remap, source_size, input, output)?;
        progress.inc(1);
        anyhow::Ok(())
    })?;
    progress.finish_and_clear();
    eprintln!(
        "undistorted {} image(s) to {}x{} (f = {:.2} px, fov {:.1}° x {:.1}°) → {}",
        jobs.len(),
        target.size.width,
        target.size.height,
        target.fx,
        trihands_geometry::extent::field_of_view(&target, Axis::Horizontal).to_degrees(),
        trihands_geometry::extent::field_of_view(&target, Axis::Vertical).to_degrees(),
        args.output.display()
    );
    Ok(())
}

fn is_image(path: &Path) -> bool {
    path.extension().and_then(|e| e.to_str()).is_some_and(|e| {
        let e = e.to_ascii_lowercase();
        e == "png" || e == "jpg" || e == "jpeg"
    })
}

/// (input, output) pairs: one file, or every image of a directory.
fn plan_jobs(input: &Path, output: &Path) -> anyhow::Result<Vec<(PathBuf, PathBuf)>> {
    if input.is_dir() {
        if output.exists() && !output.is_dir() {
            bail!("{} is a directory but {} is not", input.display(), output.display());
        }
        std::fs::create_dir_all(output).with_context(|| format!("creating {}", output.display()))?;
        let mut files: Vec<PathBuf> = std::fs::read_dir(input)
            .with_context(|| format!("listing {}", input.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file() && is_image(p))
            .collect();
        files.sort();
        return Ok(files.into_iter().filter_map(|f| f.file_name().map(|n| output.join(n)).map(|o| (f, o))).collect());
    }
    let out = if output.is_dir() {
        output.join(input.file_name().with_context(|| format!("{} has no file name", input.display()))?)
    } else {
        output.to_owned()
    };
    Ok(vec![(input.to_owned(), out)])
}

fn undistort_one(remap: &PreparedRemap, source_size: ImageSize, input: &Path, output: &Path) -> anyhow::Result<()> {
    let image = image::open(input).with_context(|| format!("reading {}", input.display()))?.to_rgb8();
    if image.width() != source_size.width || image.height() != source_size.height {
        bail!(
            "{} is {}x{}, the other images are {}x{}",
            input.display(),
            image.width(),
            image.height(),
            source_size.width,
            source_size.height
        );
    }
    let out = remap.apply(&image)?;
    let format = image::ImageFormat::from_path(output)
        .with_context(|| format!("{}: unknown output image format", output.display()))?;
    let dir = output.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name = output.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let temp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let written = out
        .save_with_format(&temp, format)
        .map_err(anyhow::Error::from)
        .and_then(|()| std::fs::rename(&temp, output).with_context(|| format!("renaming into {}", output.display())));
    if written.is_err() {
        let _ = std::fs::remove_file(&temp);
    }
    written.with_context(|| format!("writing {}", output.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse() {
        assert_eq!(parse_size("1280x720"), Ok(ImageSize::new(1280, 720)));
        assert_eq!(parse_size("512×512"), Ok(ImageSize::new(512, 512)));
        assert!(parse_size("1280").is_err());
        assert!(parse_size("0x10").is_err());
    }
}
