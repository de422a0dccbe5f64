//! Camera thread: ray casting / frame grabbing (tens of ms) must not run in the tick
//! (issue 6). It takes [`CaptureRequest`]s, fills a free [`CloudPool`] frame through
//! `Cloud::fill_with` (no allocation: the frame was made at start) and hands the handle back
//! on the `frames` queue. Pool exhaustion is answered as `CaptureFailure::PoolExhausted`.

use crate::pool::CloudPool;
use crate::queues::{CaptureFailure, CaptureResult, Links};
use hal::traits::DeviceError;
use hal::{DepthCamera, FrameMeta};
use planner::Cloud;

/// Something that fills a pool frame (camera optical frame `{C}`, metres).
pub trait FrameSource: Send {
    /// Captures into `frame` (cleared by the caller, fixed capacity).
    fn capture_into(&mut self, at: Duration, frame: &mut Cloud) -> Result<FrameMeta, DeviceError>;
}

/// Camera fault injection (issue 7 scenario 8): frames captured inside one of the windows
/// (mission-clock `[from, until)`) come back with no points, as a depth camera with no valid
/// depth would deliver them.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CameraFaults {
    pub empty_windows: Vec<(Duration, Duration)>,
}

impl CameraFaults {
    pub fn is_empty(&self) -> bool {
        self.empty_windows.is_empty()
    }
    fn empty_at(&self, t: Duration) -> bool {
        self.empty_windows.iter().any(|(a, b)| t >= *a && t < *b)
    }
}

/// A [`FrameSource`] with [`CameraFaults`] applied.
pub struct FaultyCamera {
    pub inner: Box<dyn FrameSource>,
    pub faults: CameraFaults,
}

impl FrameSource for FaultyCamera {
    fn capture_into(&mut self, at: Duration, frame: &mut Cloud) -> Result<FrameMeta, DeviceError> {
        let r = self.inner.capture_into(at, frame);
        if !self.faults.empty_at(at) {
            return r;
        }
        frame.clear();
        r.map(|m| FrameMeta { n_points: 0, ..m })
    }
}

/// Any [`DepthCamera`] as a [`FrameSource`] (points + colours through `Cloud::fill_with`).
pub struct CameraSource<C: DepthCamera>(pub C);

impl<C: DepthCamera> FrameSource for CameraSource<C> {
    fn capture_into(&mut self, at: Duration, frame: &mut Cloud) -> Result<FrameMeta, DeviceError> {
        let cap = frame.limit().unwrap_or(0);
        let mut res: Result<FrameMeta, DeviceError> = Err(DeviceError::NoData);
        frame.fill_with(cap, |pts, cols| {
            res = self.0.capture(at, pts, cols);
            res.as_ref().map_or(0, |m| m.n_points)
        });
        res
    }
}
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Serves capture requests until `links.shutdown`.
pub fn run_camera(mut camera: Box<dyn FrameSource>, links: Arc<Links>, pool: Arc<CloudPool>) {
    loop {
        let Some(req) = links.captures.pop() else {
            if links.shutdown.load(Ordering::Acquire) {
                return;
            }
            std::thread::sleep(Duration::from_micros(100));
            continue;
        };
        let t0 = Instant::now();
        let outcome = match pool.try_acquire() {
            None => Err(CaptureFailure::PoolExhausted),
            Some(h) => {
                let res = {
                    let mut frame = pool.frame(&h);
                    frame.clear();
                    let res = camera.capture_into(req.at, &mut frame);
                    if res.is_ok() {
                        frame.remove_non_finite();
                    }
                    res
                };
                match res {
                    Ok(meta) => Ok((h, meta)),
                    Err(_) => {
                        pool.release(h);
                        Err(CaptureFailure::Device)
                    }
                }
            }
        };
        let r = CaptureResult {
            seq: req.seq,
            q: req.q,
            outcome,
            wall_ns: t0.elapsed().as_nanos() as u64,
        };
        if let Err(r) = links.frames.push(r) {
            // Cannot happen with one outstanding capture; never lose a frame.
            if let Ok((h, _)) = r.outcome {
                pool.release(h);
            }
        }
        // Answered: the virtual-clock barrier may advance (`Links::wait_all_answered`).
        links.camera_in_flight.fetch_sub(1, Ordering::AcqRel);
    }
}

/// Spawns [`run_camera`] on a named thread.
pub fn spawn_camera(
    camera: Box<dyn FrameSource>,
    links: Arc<Links>,
    pool: Arc<CloudPool>,
) -> std::io::Result<JoinHandle<()>> {
    std::thread::Builder::new()
        .name("camera".into())
        .spawn(move || run_camera(camera, links, pool))
}
