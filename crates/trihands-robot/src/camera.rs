//! Camera sources for deploying a policy on the arm: one RGB [`Frame`] per [`CameraSource::capture`].
//!
//! * [`FramesFolderSource`] replays a folder of frames (`frame_000000.png`, `frame_000001.png`, … as
//!   `trihands fixture --frames` writes them, or else every `.png`/`.jpg` sorted by name). It is for replays,
//!   dry runs and tests: no hardware, the same frames every run, optionally paced at a frame rate.
//! * `V4l2Camera` (cargo feature `v4l2`, Linux) captures live from a UVC/USB camera (`/dev/videoN`) at a
//!   requested size and frame rate, in MJPEG (decoded by the `image` crate's JPEG decoder, which also fills in
//!   the Huffman tables MJPEG frames leave out) or YUYV (converted by [`yuyv_to_rgb`], BT.601 limited range),
//!   whichever the device offers. It uses the pure-Rust `linuxvideo` crate: nothing to install on the machine
//!   but the kernel's `uvcvideo` driver, and read/write access to the device node (usually the `video` group).
//! * Intel RealSense: the `realsense-rust` binding links the system librealsense2 (found through pkg-config),
//!   which Debian stable does not package, so a RealSense colour stream is used through its UVC (V4L2) node
//!   with `V4l2Camera` instead (no depth).
//!
//! Deploy code holds a `Box<dyn CameraSource>`, so the trait is object-safe.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use image::RgbImage;

/// One captured RGB image.
#[derive(Clone, Debug)]
pub struct Frame {
    /// The image, 8-bit RGB.
    pub image: RgbImage,
    /// The frame's number since the source was opened, counting from 0; increasing, and with gaps where a
    /// live camera dropped stale frames (see `V4l2Camera`).
    pub index: u64,
    /// When the frame was grabbed (before decoding), on the monotonic clock.
    pub captured_at: Instant,
}

/// A source of camera frames.
pub trait CameraSource: Send {
    /// A human-readable name (the folder, or the camera's card name and device node).
    fn name(&self) -> &str;
    /// Grabs one frame, blocking at most about one frame period (a live camera waits for its next frame).
    fn capture(&mut self) -> Result<Frame, CameraError>;
}

/// What can go wrong while opening or reading a camera source.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// A finite source has delivered all its frames; not a failure, the replay is over.
    #[error("{stream}: end of stream after {frames} frames")]
    EndOfStream {
        /// The source's name.
        stream: String,
        /// Frames delivered.
        frames: u64,
    },
    /// The frames folder holds no frame files.
    #[error("{folder}: no frames (no frame_NNNNNN.png, .png or .jpg files)")]
    EmptyFolder {
        /// The folder.
        folder: PathBuf,
    },
    /// A numbered frame is missing: `frame_NNNNNN.png` files must count up from `frame_000000.png`.
    #[error("{path}: missing (numbered frames must be consecutive from frame_000000.png)")]
    MissingFrame {
        /// The file that should exist.
        path: PathBuf,
    },
    /// A file or folder could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A frame file could not be decoded as an image.
    #[error("{path}: not a readable image: {message}")]
    Decode {
        /// The file.
        path: PathBuf,
        /// What the `image` crate reported.
        message: String,
    },
    /// Raw frame data did not match its declared format (size, stride, buffer length, corrupt JPEG).
    #[error("invalid frame data: {0}")]
    InvalidFrame(String),
    /// An option was unusable (for example a frame rate that is not positive).
    #[error("invalid camera option: {0}")]
    InvalidOption(String),
    /// A V4L2 device could not be opened, configured or read.
    #[error("{device}: {message}")]
    Device {
        /// The device node.
        device: PathBuf,
        /// What failed.
        message: String,
    },
    /// The device offers neither MJPEG nor YUYV (or not the one asked for).
    #[error("{device}: no usable pixel format (want {wanted}; the device offers {offered})")]
    UnsupportedFormat {
        /// The device node.
        device: PathBuf,
        /// The formats that would do.
        wanted: String,
        /// The formats the device lists.
        offered: String,
    },
    /// No frame arrived in time.
    #[error("{device}: no frame within {waited_s:.3} s")]
    Timeout {
        /// The device node.
        device: PathBuf,
        /// How long capture waited.
        waited_s: f64,
    },
}

impl CameraError {
    /// Whether this is the normal end of a finite source ([`CameraError::EndOfStream`]).
    pub fn is_end_of_stream(&self) -> bool {
        matches!(self, CameraError::EndOfStream { .. })
    }
}

/// What a finite source does after its last frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum AtEnd {
    /// Report [`CameraError::EndOfStream`] on every later capture.
    #[default]
    Stop,
    /// Start again at the first frame (indices keep increasing).
    Loop,
}

/// Replays a folder of frames; see the [module docs](self).
#[derive(Debug)]
pub struct FramesFolderSource {
    name: String,
    files: Vec<PathBuf>,
    at_end: AtEnd,
    next_file: usize,
    delivered: u64,
    period: Option<Duration>,
    last_grab: Option<Instant>,
}

impl FramesFolderSource {
    /// Lists the folder's frames (nothing is decoded yet: a bad file is reported by the capture that reads it).
    ///
    /// If the folder holds any `frame_<digits>.png`, only those are used, in numeric order, and they must be
    /// consecutive from 0; otherwise every `.png`, `.jpg` and `.jpeg` (any case) is used, sorted by file name.
    pub fn open(folder: impl AsRef<Path>, at_end: AtEnd) -> Result<Self, CameraError> {
        let folder = folder.as_ref();
        let io = |source| CameraError::Io { path: folder.to_path_buf(), source };
        let mut numbered = Vec::new();
        let mut others = Vec::new();
        for entry in std::fs::read_dir(folder).map_err(io)? {
            let entry = entry.map_err(io)?;
            let name = entry.file_name();
            let Some(name) = name.to_str() else { continue };
            let path = entry.path();
            if !path.is_file() {
                continue;
            }
            if let Some(n) = frame_number(name) {
                numbered.push((n, path));
            } else if is_image_name(name) {
                others.push(path);
            }
        }
        let files = if numbered.is_empty() {
            others.sort();
            others
        } else {
            numbered.sort();
            for (expected, (n, _)) in numbered.iter().enumerate() {
                if *n != expected as u64 {
                    return Err(CameraError::MissingFrame { path: folder.join(format!("frame_{expected:06}.png")) });
                }
            }
            numbered.into_iter().map(|(_, p)| p).collect()
        };
        if files.is_empty() {
            return Err(CameraError::EmptyFolder { folder: folder.to_path_buf() });
        }
        Ok(Self {
            name: folder.display().to_string(),
            files,
            at_end,
            next_file: 0,
            delivered: 0,
            period: None,
            last_grab: None,
        })
    }

    /// Paces captures at `fps` frames per second (each capture sleeps until one period after the previous
    /// one), so that a replay runs at the speed of a live camera. Unpaced (the default), captures return at once.
    pub fn paced(mut self, fps: f64) -> Result<Self, CameraError> {
        if !(fps.is_finite() && fps > 0.0) {
            return Err(CameraError::InvalidOption(format!("frame rate {fps} is not a positive number")));
        }
        self.period = Some(Duration::from_secs_f64(1.0 / fps));
        Ok(self)
    }

    /// The frame files, in replay order.
    pub fn files(&self) -> &[PathBuf] {
        &self.files
    }

    /// Number of frame files.
    pub fn len(&self) -> usize {
        self.files.len()
    }

    /// Always `false`: an empty folder is refused by [`FramesFolderSource::open`].
    pub fn is_empty(&self) -> bool {
        self.files.is_empty()
    }
}

impl CameraSource for FramesFolderSource {
    fn name(&self) -> &str {
        &self.name
    }

    fn capture(&mut self) -> Result<Frame, CameraError> {
        if self.next_file == self.files.len() {
            match self.at_end {
                AtEnd::Stop => {
                    return Err(CameraError::EndOfStream { stream: self.name.clone(), frames: self.delivered });
                }
                AtEnd::Loop => self.next_file = 0,
            }
        }
        if let (Some(period), Some(last)) = (self.period, self.last_grab) {
            let due = last + period;
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            }
        }
        let captured_at = Instant::now();
        self.last_grab = Some(captured_at);
        let path = &self.files[self.next_file];
        let bytes = std::fs::read(path).map_err(|source| CameraError::Io { path: path.clone(), source })?;
        let image = image::load_from_memory(&bytes)
            .map_err(|e| CameraError::Decode { path: path.clone(), message: e.to_string() })?
            .into_rgb8();
        // Advance only past a good frame: a failing file fails again rather than being skipped silently.
        self.next_file += 1;
        let index = self.delivered;
        self.delivered += 1;
        Ok(Frame { image, index, captured_at })
    }
}

/// `frame_<digits>.png` → the number.
fn frame_number(name: &str) -> Option<u64> {
    let digits = name.strip_prefix("frame_")?.strip_suffix(".png")?;
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

fn is_image_name(name: &str) -> bool {
    let lower = name.to_ascii_lowercase();
    [".png", ".jpg", ".jpeg"].iter().any(|ext| lower.ends_with(ext))
}

/// Converts packed YUYV 4:2:2 (`Y0 U Y1 V` for each pair of pixels) to RGB with the BT.601 limited-range
/// matrix (Y in 16–235, U and V in 16–240; out-of-range values are clipped), as UVC cameras deliver it.
///
/// `stride` is the byte length of one row in `data` (V4L2's `bytesperline`), at least `2 · width`. The width
/// must be even; `data` must hold `stride · (height − 1) + 2 · width` bytes (a last row without padding is fine).
pub fn yuyv_to_rgb(data: &[u8], width: u32, height: u32, stride: usize) -> Result<RgbImage, CameraError> {
    if width == 0 || height == 0 {
        return Err(CameraError::InvalidFrame(format!("YUYV frame of {width}×{height} pixels")));
    }
    if !width.is_multiple_of(2) {
        return Err(CameraError::InvalidFrame(format!("YUYV width {width} is odd (pixels come in pairs)")));
    }
    let row_bytes = 2 * width as usize;
    if stride < row_bytes {
        return Err(CameraError::InvalidFrame(format!(
            "YUYV stride {stride} bytes is shorter than a row of {width} pixels ({row_bytes} bytes)"
        )));
    }
    let needed = stride * (height as usize - 1) + row_bytes;
    if data.len() < needed {
        return Err(CameraError::InvalidFrame(format!(
            "YUYV buffer of {} bytes, {width}×{height} with stride {stride} needs {needed}",
            data.len()
        )));
    }
    let mut out = RgbImage::new(width, height);
    for (y, out_row) in out.chunks_exact_mut(3 * width as usize).enumerate() {
        let row = &data[y * stride..y * stride + row_bytes];
        for (pair, rgb) in row.chunks_exact(4).zip(out_row.chunks_exact_mut(6)) {
            let (u, v) = (pair[1], pair[3]);
            rgb[..3].copy_from_slice(&yuv_to_rgb(pair[0], u, v));
            rgb[3..].copy_from_slice(&yuv_to_rgb(pair[2], u, v));
        }
    }
    Ok(out)
}

/// One BT.601 limited-range pixel, in 8-bit fixed point (the coefficients · 256, rounded).
fn yuv_to_rgb(y: u8, u: u8, v: u8) -> [u8; 3] {
    let c = 298 * (i32::from(y) - 16);
    let d = i32::from(u) - 128;
    let e = i32::from(v) - 128;
    let clip = |x: i32| ((x + 128) >> 8).clamp(0, 255) as u8;
    [clip(c + 409 * e), clip(c - 100 * d - 208 * e), clip(c + 516 * d)]
}

/// Decodes one MJPEG frame (a JPEG image, possibly without Huffman tables) to RGB.
pub fn decode_mjpeg(data: &[u8]) -> Result<RgbImage, CameraError> {
    if data.is_empty() {
        return Err(CameraError::InvalidFrame("empty MJPEG buffer".into()));
    }
    image::load_from_memory_with_format(data, image::ImageFormat::Jpeg)
        .map(|img| img.into_rgb8())
        .map_err(|e| CameraError::InvalidFrame(format!("MJPEG frame of {} bytes: {e}", data.len())))
}

#[cfg(feature = "v4l2")]
mod v4l2;
#[cfg(feature = "v4l2")]
pub use v4l2::{V4l2Camera, V4l2Config, V4l2Format};

#[cfg(test)]
mod tests {
    use super::*;

    fn solid(w: u32, h: u32, rgb: [u8; 3]) -> RgbImage {
        RgbImage::from_pixel(w, h, image::Rgb(rgb))
    }

    /// Frame `i` is `i` pixels wide, so order is visible in the sizes.
    fn write_numbered(dir: &Path, n: u32) {
        for i in 0..n {
            solid(i + 1, 2, [i as u8 * 10, 0, 0]).save(dir.join(format!("frame_{i:06}.png"))).unwrap();
        }
    }

    #[test]
    fn numbered_frames_in_order_then_end_of_stream() {
        let dir = tempfile::tempdir().unwrap();
        write_numbered(dir.path(), 12);
        // A stray image does not join the numbered layout.
        solid(50, 50, [0, 0, 0]).save(dir.path().join("aaa.png")).unwrap();
        let mut src = FramesFolderSource::open(dir.path(), AtEnd::Stop).unwrap();
        assert_eq!(src.len(), 12);
        let mut last_t = None;
        for i in 0..12u64 {
            let f = src.capture().unwrap();
            assert_eq!(f.index, i);
            assert_eq!(f.image.width() as u64, i + 1);
            assert_eq!(f.image.get_pixel(0, 0).0, [i as u8 * 10, 0, 0]);
            if let Some(t) = last_t {
                assert!(f.captured_at >= t);
            }
            last_t = Some(f.captured_at);
        }
        for _ in 0..2 {
            let err = src.capture().unwrap_err();
            assert!(err.is_end_of_stream(), "{err}");
            assert!(matches!(err, CameraError::EndOfStream { frames: 12, .. }));
        }
    }

    #[test]
    fn looping_restarts_with_increasing_index() {
        let dir = tempfile::tempdir().unwrap();
        write_numbered(dir.path(), 3);
        let mut src: Box<dyn CameraSource> = Box::new(FramesFolderSource::open(dir.path(), AtEnd::Loop).unwrap());
        let frames: Vec<Frame> = (0..7).map(|_| src.capture().unwrap()).collect();
        let widths: Vec<u32> = frames.iter().map(|f| f.image.width()).collect();
        assert_eq!(widths, [1, 2, 3, 1, 2, 3, 1]);
        assert!(frames.iter().enumerate().all(|(i, f)| f.index == i as u64));
        assert!(src.name().contains(dir.path().file_name().unwrap().to_str().unwrap()));
    }

    #[test]
    fn other_images_sorted_by_name_png_and_jpg() {
        let dir = tempfile::tempdir().unwrap();
        solid(3, 1, [0, 200, 0]).save(dir.path().join("b.JPG")).unwrap();
        solid(1, 1, [0, 0, 0]).save(dir.path().join("a.png")).unwrap();
        solid(2, 1, [0, 0, 0]).save(dir.path().join("a2.jpeg")).unwrap();
        std::fs::write(dir.path().join("notes.txt"), "not a frame").unwrap();
        let mut src = FramesFolderSource::open(dir.path(), AtEnd::Stop).unwrap();
        let widths: Vec<u32> = (0..3).map(|_| src.capture().unwrap().image.width()).collect();
        assert_eq!(widths, [1, 2, 3]);
        assert!(src.capture().unwrap_err().is_end_of_stream());
    }

    #[test]
    fn corrupt_png_is_reported_with_its_path_and_not_skipped() {
        let dir = tempfile::tempdir().unwrap();
        write_numbered(dir.path(), 3);
        let bad = dir.path().join("frame_000001.png");
        std::fs::write(&bad, b"\x89PNG\r\n\x1a\nnot really").unwrap();
        let mut src = FramesFolderSource::open(dir.path(), AtEnd::Stop).unwrap();
        src.capture().unwrap();
        for _ in 0..2 {
            let err = src.capture().unwrap_err();
            assert!(matches!(&err, CameraError::Decode { path, .. } if *path == bad), "{err}");
            assert!(err.to_string().contains("frame_000001.png"), "{err}");
        }
    }

    #[test]
    fn file_removed_after_open_is_an_io_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        write_numbered(dir.path(), 2);
        let mut src = FramesFolderSource::open(dir.path(), AtEnd::Stop).unwrap();
        std::fs::remove_file(dir.path().join("frame_000000.png")).unwrap();
        let err = src.capture().unwrap_err();
        assert!(matches!(err, CameraError::Io { .. }) && err.to_string().contains("frame_000000.png"), "{err}");
    }

    #[test]
    fn gap_in_numbered_frames_names_the_missing_file() {
        let dir = tempfile::tempdir().unwrap();
        write_numbered(dir.path(), 4);
        std::fs::remove_file(dir.path().join("frame_000002.png")).unwrap();
        let err = FramesFolderSource::open(dir.path(), AtEnd::Stop).unwrap_err();
        assert!(
            matches!(err, CameraError::MissingFrame { .. }) && err.to_string().contains("frame_000002.png"),
            "{err}"
        );
    }

    #[test]
    fn empty_or_missing_folder_is_refused_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("readme.txt"), "no frames here").unwrap();
        let err = FramesFolderSource::open(dir.path(), AtEnd::Loop).unwrap_err();
        assert!(matches!(&err, CameraError::EmptyFolder { folder } if folder == dir.path()), "{err}");
        assert!(err.to_string().contains(&dir.path().display().to_string()));

        let missing = dir.path().join("nope");
        let err = FramesFolderSource::open(&missing, AtEnd::Stop).unwrap_err();
        assert!(matches!(err, CameraError::Io { .. }) && err.to_string().contains("nope"), "{err}");
    }

    #[test]
    fn pacing_spaces_captures_by_the_period() {
        let dir = tempfile::tempdir().unwrap();
        write_numbered(dir.path(), 3);
        let mut src = FramesFolderSource::open(dir.path(), AtEnd::Stop).unwrap().paced(50.0).unwrap();
        let t: Vec<Instant> = (0..3).map(|_| src.capture().unwrap().captured_at).collect();
        assert!(t[2] - t[0] >= Duration::from_millis(40), "{:?}", t[2] - t[0]);
        let err = FramesFolderSource::open(dir.path(), AtEnd::Stop).unwrap().paced(0.0).unwrap_err();
        assert!(matches!(err, CameraError::InvalidOption(_)));
    }

    #[test]
    fn frame_number_parsing() {
        assert_eq!(frame_number("frame_000042.png"), Some(42));
        assert_eq!(frame_number("frame_1234567.png"), Some(1_234_567));
        assert_eq!(frame_number("frame_.png"), None);
        assert_eq!(frame_number("frame_00a.png"), None);
        assert_eq!(frame_number("frame_000001.jpg"), None);
    }

    /// `Y0 U Y1 V` for a row of pixel pairs.
    fn yuyv(pairs: &[[u8; 4]]) -> Vec<u8> {
        pairs.iter().flatten().copied().collect()
    }

    #[test]
    fn yuyv_known_values() {
        // White, black, mid grey, then BT.601 studio-swing red (81, 90, 240), green (145, 54, 34),
        // blue (41, 240, 110); the two Y of a pair share U and V.
        let data = yuyv(&[[235, 128, 16, 128], [126, 128, 126, 128], [81, 90, 81, 240], [145, 54, 41, 34]]);
        let img = yuyv_to_rgb(&data, 8, 1, 16).unwrap();
        let px = |x| img.get_pixel(x, 0).0;
        assert_eq!(px(0), [255, 255, 255]);
        assert_eq!(px(1), [0, 0, 0]);
        let grey = px(2);
        assert!(grey.iter().all(|&c| (127..=129).contains(&c)) && grey == px(3), "{grey:?}");
        let close = |a: [u8; 3], b: [u8; 3]| a.iter().zip(b).all(|(&x, y)| x.abs_diff(y) <= 3);
        assert!(close(px(4), [255, 0, 0]), "{:?}", px(4));
        assert!(close(px(5), [255, 0, 0]), "{:?}", px(5));
        assert!(close(px(6), [0, 255, 0]), "{:?}", px(6));
        // Saturated values clip rather than wrap.
        let clipped = yuyv_to_rgb(&yuyv(&[[255, 255, 0, 0]]), 2, 1, 4).unwrap();
        assert_eq!(clipped.get_pixel(0, 0).0[2], 255);
        assert_eq!(clipped.get_pixel(1, 0).0, [0, 36, 237]);
    }

    #[test]
    fn yuyv_blue_and_stride_padding() {
        // Two rows of one pair each (blue, white) with 4 padding bytes a row; the last row may be unpadded.
        let mut data = yuyv(&[[41, 240, 41, 110]]);
        data.extend([9, 9, 9, 9]);
        data.extend(yuyv(&[[235, 128, 235, 128]]));
        let img = yuyv_to_rgb(&data, 2, 2, 8).unwrap();
        let b = img.get_pixel(1, 0).0;
        assert!(b[0] <= 3 && b[1] <= 3 && b[2] >= 252, "{b:?}");
        assert_eq!(img.get_pixel(0, 1).0, [255, 255, 255]);
    }

    #[test]
    fn yuyv_bad_sizes_are_errors() {
        let data = vec![128u8; 64];
        for (w, h, stride) in [(3, 2, 8), (0, 2, 8), (4, 0, 8), (4, 2, 6)] {
            let err = yuyv_to_rgb(&data, w, h, stride).unwrap_err();
            assert!(matches!(err, CameraError::InvalidFrame(_)), "{w}×{h}/{stride}: {err}");
        }
        // Short buffer: 4×4 needs 8·3 + 8 = 32 bytes.
        assert!(yuyv_to_rgb(&data[..31], 4, 4, 8).is_err());
        assert!(yuyv_to_rgb(&data[..32], 4, 4, 8).is_ok());
        let err = yuyv_to_rgb(&data[..10], 4, 4, 8).unwrap_err();
        assert!(err.to_string().contains("10 bytes"), "{err}");
    }

    #[test]
    fn mjpeg_decodes_and_rejects_garbage() {
        let mut jpeg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 95)
            .encode_image(&solid(16, 8, [200, 40, 40]))
            .unwrap();
        let img = decode_mjpeg(&jpeg).unwrap();
        assert_eq!(img.dimensions(), (16, 8));
        let p = img.get_pixel(5, 5).0;
        assert!(p[0].abs_diff(200) <= 6 && p[1].abs_diff(40) <= 6, "{p:?}");
        assert!(matches!(decode_mjpeg(&[]), Err(CameraError::InvalidFrame(_))));
        assert!(matches!(decode_mjpeg(&jpeg[..20]), Err(CameraError::InvalidFrame(_))));
        assert!(matches!(decode_mjpeg(b"garbage"), Err(CameraError::InvalidFrame(_))));
    }
}
