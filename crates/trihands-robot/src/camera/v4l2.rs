//! Live capture through V4L2 with the pure-Rust `linuxvideo` crate (feature `v4l2`).

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use linuxvideo::format::{PixFormat, PixelFormat};
use linuxvideo::stream::ReadStream;
use linuxvideo::{BufType, Device, Fract};

use super::{CameraError, CameraSource, Frame, decode_mjpeg, yuyv_to_rgb};

/// The pixel formats [`V4l2Camera`] can decode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum V4l2Format {
    /// Motion JPEG: one JPEG per frame; what most UVC cameras need for full frame rate at 640×480 and up.
    Mjpeg,
    /// Packed YUYV 4:2:2, uncompressed.
    Yuyv,
}

impl V4l2Format {
    fn fourcc(self) -> PixelFormat {
        match self {
            V4l2Format::Mjpeg => PixelFormat::MJPG,
            V4l2Format::Yuyv => PixelFormat::YUYV,
        }
    }
}

/// What to ask the camera for. The driver picks the nearest size and frame rate it supports; the camera
/// reports what it got ([`V4l2Camera::size`], [`V4l2Camera::frame_period`]).
#[derive(Clone, Debug, PartialEq)]
pub struct V4l2Config {
    /// The device node, e.g. `/dev/video0`.
    pub device: PathBuf,
    /// Requested width in pixels.
    pub width: u32,
    /// Requested height in pixels.
    pub height: u32,
    /// Requested frames per second.
    pub fps: u32,
    /// A required pixel format; `None` takes MJPEG if offered, else YUYV.
    pub format: Option<V4l2Format>,
}

impl V4l2Config {
    /// 640×480 at 30 fps from `device`, either format.
    pub fn new(device: impl Into<PathBuf>) -> Self {
        Self { device: device.into(), width: 640, height: 480, fps: 30, format: None }
    }
}

/// A UVC/USB camera read through V4L2 streaming I/O; see the [module docs](super).
///
/// Each capture returns the newest frame the driver holds: older queued frames are dropped (their indices are
/// skipped), so a control loop slower than the camera does not act on stale images.
pub struct V4l2Camera {
    name: String,
    device: PathBuf,
    stream: ReadStream,
    format: V4l2Format,
    width: u32,
    height: u32,
    stride: usize,
    period: Duration,
    timeout: Duration,
    dequeued: u64,
    raw: Vec<u8>,
}

impl std::fmt::Debug for V4l2Camera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("V4l2Camera")
            .field("name", &self.name)
            .field("format", &self.format)
            .field("size", &(self.width, self.height))
            .field("period", &self.period)
            .finish_non_exhaustive()
    }
}

impl V4l2Camera {
    /// Opens the device, negotiates format, size and frame rate, and starts streaming.
    pub fn open(config: &V4l2Config) -> Result<Self, CameraError> {
        let path = config.device.as_path();
        if config.width == 0 || config.height == 0 || config.fps == 0 {
            return Err(CameraError::InvalidOption(format!(
                "{}×{} at {} fps: size and frame rate must be positive",
                config.width, config.height, config.fps
            )));
        }
        let device = Device::open(path).map_err(|e| device_error(path, "open", &e))?;
        let card = device.capabilities().map_err(|e| device_error(path, "query capabilities", &e))?.card().to_string();
        let offered = device
            .formats(BufType::VIDEO_CAPTURE)
            .map(|f| f.map(|f| f.pixel_format()))
            .collect::<std::io::Result<Vec<_>>>()
            .map_err(|e| device_error(path, "list pixel formats", &e))?;
        let wanted = match config.format {
            Some(f) => vec![f],
            None => vec![V4l2Format::Mjpeg, V4l2Format::Yuyv],
        };
        let unsupported = || CameraError::UnsupportedFormat {
            device: path.to_path_buf(),
            wanted: wanted.iter().map(|f| f.fourcc().to_string()).collect::<Vec<_>>().join(" or "),
            offered: if offered.is_empty() {
                "nothing".into()
            } else {
                offered.iter().map(|f| f.to_string()).collect::<Vec<_>>().join(", ")
            },
        };
        let format = *wanted.iter().find(|f| offered.contains(&f.fourcc())).ok_or_else(unsupported)?;
        let capture = device
            .video_capture(PixFormat::new(config.width, config.height, format.fourcc()))
            .map_err(|e| device_error(path, "set format", &e))?;
        let negotiated = capture.format();
        let (width, height, bytes_per_line) = (negotiated.width(), negotiated.height(), negotiated.bytes_per_line());
        // Drivers may substitute another pixel format instead of failing.
        if negotiated.pixel_format() != format.fourcc() {
            return Err(unsupported());
        }
        let interval = capture
            .set_frame_interval(Fract::new(1, config.fps))
            .map_err(|e| device_error(path, "set frame interval", &e))?;
        let period = if interval.numerator() > 0 && interval.denominator() > 0 {
            Duration::from_secs_f64(f64::from(interval.numerator()) / f64::from(interval.denominator()))
        } else {
            Duration::from_secs_f64(1.0 / f64::from(config.fps))
        };
        let stride = match bytes_per_line as usize {
            0 => 2 * width as usize,
            s => s,
        };
        let stream = capture.into_stream().map_err(|e| device_error(path, "start streaming", &e))?;
        Ok(Self {
            name: format!("{card} ({})", path.display()),
            device: path.to_path_buf(),
            stream,
            format,
            width,
            height,
            stride,
            period,
            // Generous: the first frame after stream-on and auto-exposure in the dark take several periods.
            timeout: (period * 4).max(Duration::from_secs(2)),
            dequeued: 0,
            raw: Vec::new(),
        })
    }

    /// The pixel format in use.
    pub fn format(&self) -> V4l2Format {
        self.format
    }

    /// The negotiated frame size (width, height).
    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// The negotiated frame period.
    pub fn frame_period(&self) -> Duration {
        self.period
    }

    /// How long a capture waits for a frame before [`CameraError::Timeout`].
    pub fn set_timeout(&mut self, timeout: Duration) {
        self.timeout = timeout;
    }

    /// Waits until a filled buffer is ready or `deadline` passes; `false` on timeout.
    ///
    /// Polls the buffers' done flags every 0.5 ms rather than calling poll(2): the workspace denies unsafe code,
    /// and the added latency is small against a 33 ms frame period.
    fn wait_readable(&self, deadline: Instant) -> Result<bool, CameraError> {
        loop {
            if !self.stream.will_block().map_err(|e| device_error(&self.device, "query buffers", &e))? {
                return Ok(true);
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(false);
            }
            std::thread::sleep((deadline - now).min(Duration::from_micros(500)));
        }
    }

    /// Dequeues one buffer into `self.raw`; `false` when the driver flagged it as corrupt or it was empty.
    fn dequeue_into_raw(&mut self) -> Result<bool, CameraError> {
        let raw = &mut self.raw;
        let ok = self
            .stream
            .dequeue(|buf| {
                raw.clear();
                raw.extend_from_slice(&buf);
                Ok(!buf.is_error() && !buf.is_empty())
            })
            .map_err(|e| device_error(&self.device, "dequeue a buffer", &e))?;
        self.dequeued += 1;
        Ok(ok)
    }
}

impl CameraSource for V4l2Camera {
    fn name(&self) -> &str {
        &self.name
    }

    fn capture(&mut self) -> Result<Frame, CameraError> {
        let start = Instant::now();
        let deadline = start + self.timeout;
        loop {
            if !self.wait_readable(deadline)? {
                return Err(CameraError::Timeout {
                    device: self.device.clone(),
                    waited_s: start.elapsed().as_secs_f64(),
                });
            }
            let mut good = self.dequeue_into_raw()?;
            let mut captured_at = Instant::now();
            // Drain what queued up meanwhile and keep the newest good buffer.
            while !self.stream.will_block().map_err(|e| device_error(&self.device, "query buffers", &e))? {
                // `raw` always holds the last dequeued buffer, good or not.
                good = self.dequeue_into_raw()?;
                captured_at = Instant::now();
            }
            if !good {
                continue;
            }
            let index = self.dequeued - 1;
            let image = match self.format {
                V4l2Format::Mjpeg => decode_mjpeg(&self.raw)?,
                V4l2Format::Yuyv => yuyv_to_rgb(&self.raw, self.width, self.height, self.stride)?,
            };
            if image.dimensions() != (self.width, self.height) {
                return Err(CameraError::InvalidFrame(format!(
                    "{}: frame is {}×{}, negotiated {}×{}",
                    self.device.display(),
                    image.width(),
                    image.height(),
                    self.width,
                    self.height
                )));
            }
            return Ok(Frame { image, index, captured_at });
        }
    }
}

fn device_error(device: &Path, what: &str, e: &std::io::Error) -> CameraError {
    let hint = if e.kind() == std::io::ErrorKind::PermissionDenied {
        " (the user needs read/write access to the device node, usually the `video` group)"
    } else {
        ""
    };
    CameraError::Device { device: device.to_path_buf(), message: format!("{what}: {e}{hint}") }
}
