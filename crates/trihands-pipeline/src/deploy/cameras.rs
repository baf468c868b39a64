//! The cameras of a real workcell: each [`CameraSource`] runs on its own capture thread that keeps only the
//! newest frame, so an observation never waits for a camera (a live camera blocks up to a frame period per
//! grab, which the 200 Hz loop cannot afford), and a stalled camera is an error, never a silently old image.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use image::RgbImage;
use image::imageops::FilterType;
use trihands_robot::camera::{CameraSource, Frame};

use super::{ArmFeedback, CameraImages, Workcell};
use crate::error::{PipelineError, Result};

/// How long an observation waits for a camera's first frame.
const FIRST_FRAME: Duration = Duration::from_secs(3);

/// What a capture thread last got.
enum Latest {
    Nothing,
    Frame(Frame),
    Failed(String),
}

/// One camera on its capture thread.
struct Capture {
    name: String,
    latest: Arc<Mutex<Latest>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Capture {
    fn start(mut source: Box<dyn CameraSource>) -> Result<Self> {
        let name = source.name().to_owned();
        let latest = Arc::new(Mutex::new(Latest::Nothing));
        let stop = Arc::new(AtomicBool::new(false));
        let (slot, flag) = (latest.clone(), stop.clone());
        let thread = std::thread::Builder::new()
            .name(format!("camera {name}"))
            .spawn(move || {
                while !flag.load(Ordering::SeqCst) {
                    let got = source.capture();
                    let Ok(mut slot) = slot.lock() else { return };
                    match got {
                        Ok(frame) => *slot = Latest::Frame(frame),
                        Err(e) => {
                            // The end of a replay or a failed camera: the last frame is not reused.
                            *slot = Latest::Failed(e.to_string());
                            return;
                        }
                    }
                }
            })
            .map_err(|e| PipelineError::io(format!("camera {name}"), e))?;
        Ok(Self { name, latest, stop, thread: Some(thread) })
    }

    /// The newest frame, no older than `max_age`.
    fn newest(&self, max_age: Duration) -> Result<Frame> {
        let waited = Instant::now();
        loop {
            let slot = self.latest.lock().map_err(|_| camera_error(&self.name, "its capture thread panicked"))?;
            match &*slot {
                Latest::Frame(f) if f.captured_at.elapsed() <= max_age => return Ok(f.clone()),
                Latest::Frame(f) => {
                    let age = f.captured_at.elapsed();
                    return Err(camera_error(&self.name, &format!("stalled: the newest frame is {age:.2?} old")));
                }
                Latest::Failed(e) => return Err(camera_error(&self.name, e)),
                Latest::Nothing if waited.elapsed() > FIRST_FRAME => {
                    return Err(camera_error(&self.name, &format!("no frame within {FIRST_FRAME:?}")));
                }
                Latest::Nothing => {}
            }
            drop(slot);
            std::thread::sleep(Duration::from_millis(2));
        }
    }
}

impl Drop for Capture {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn camera_error(name: &str, message: &str) -> PipelineError {
    PipelineError::Camera { camera: name.to_owned(), message: message.to_owned() }
}

/// A real workcell: the ego camera and an optional wrist camera, resized to the policy's input.
pub struct CameraCell {
    ego: Capture,
    wrist: Option<Capture>,
    ego_size: u32,
    wrist_size: u32,
    max_age: Duration,
}

impl CameraCell {
    /// Starts the cameras' capture threads. Frames are resized (triangle filter, aspect not kept) to
    /// `ego_size`² and `wrist_size`², the policy's inputs: a training set's images should have been made the
    /// same way. A frame older than `max_age` when observed is an error (the camera stalled).
    pub fn start(
        ego: Box<dyn CameraSource>,
        wrist: Option<Box<dyn CameraSource>>,
        ego_size: u32,
        wrist_size: u32,
        max_age: Duration,
    ) -> Result<Self> {
        Ok(Self {
            ego: Capture::start(ego)?,
            wrist: wrist.map(Capture::start).transpose()?,
            ego_size,
            wrist_size,
            max_age,
        })
    }
}

fn fit(image: RgbImage, side: u32) -> RgbImage {
    if image.width() == side && image.height() == side {
        image
    } else {
        image::imageops::resize(&image, side, side, FilterType::Triangle)
    }
}

impl Workcell for CameraCell {
    fn observe(&mut self, _arm: &ArmFeedback) -> Result<CameraImages> {
        let ego = self.ego.newest(self.max_age)?;
        let wrist = self.wrist.as_ref().map(|w| w.newest(self.max_age)).transpose()?;
        // The observation is as old as its oldest image.
        let captured_at = wrist.as_ref().map_or(ego.captured_at, |w| w.captured_at.min(ego.captured_at));
        Ok(CameraImages {
            ego: fit(ego.image, self.ego_size),
            wrist: wrist.map(|w| fit(w.image, self.wrist_size)),
            captured_at,
        })
    }
}

#[cfg(test)]
mod tests {
    use trihands_robot::camera::CameraError;

    use super::*;

    /// A camera that serves a fixed number of frames at a fixed rate, then ends or stalls.
    struct Scripted {
        frames: u64,
        period: Duration,
        next: u64,
        stall: bool,
    }

    impl CameraSource for Scripted {
        fn name(&self) -> &str {
            "scripted"
        }
        fn capture(&mut self) -> std::result::Result<Frame, CameraError> {
            if self.next >= self.frames {
                if self.stall {
                    std::thread::sleep(Duration::from_secs(3600));
                }
                return Err(CameraError::EndOfStream { stream: "scripted".into(), frames: self.next });
            }
            std::thread::sleep(self.period);
            self.next += 1;
            Ok(Frame {
                image: RgbImage::from_pixel(64, 48, image::Rgb([self.next as u8, 0, 0])),
                index: self.next - 1,
                captured_at: Instant::now(),
            })
        }
    }

    fn arm() -> ArmFeedback {
        ArmFeedback { joints: [0.0; 6], gripper_m: 0.0, base_from_tcp: trihands_geometry::Pose::identity() }
    }

    #[test]
    fn observations_take_the_newest_frame_resized_and_refuse_stale_or_ended_cameras() {
        let cam = |frames, stall| Box::new(Scripted { frames, period: Duration::from_millis(5), next: 0, stall });
        let mut cell =
            CameraCell::start(cam(1000, false), Some(cam(1000, false)), 32, 16, Duration::from_millis(200)).unwrap();
        let a = cell.observe(&arm()).unwrap();
        assert_eq!((a.ego.dimensions(), a.wrist.as_ref().unwrap().dimensions()), ((32, 32), (16, 16)));
        std::thread::sleep(Duration::from_millis(30));
        let b = cell.observe(&arm()).unwrap();
        assert!(b.captured_at > a.captured_at, "a newer frame is taken");
        assert!(b.ego.get_pixel(0, 0)[0] > a.ego.get_pixel(0, 0)[0]);

        let mut ended = CameraCell::start(cam(2, false), None, 32, 16, Duration::from_millis(200)).unwrap();
        std::thread::sleep(Duration::from_millis(50));
        let err = ended.observe(&arm()).unwrap_err().to_string();
        assert!(err.contains("end of stream"), "{err}");

        let mut stalled = CameraCell::start(cam(2, true), None, 32, 16, Duration::from_millis(40)).unwrap();
        std::thread::sleep(Duration::from_millis(100));
        let err = stalled.observe(&arm()).unwrap_err().to_string();
        assert!(err.contains("stalled"), "{err}");
        // The stalled capture thread is detached at drop (it is blocked in the camera).
        std::mem::forget(stalled);
    }
}
