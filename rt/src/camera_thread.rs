//! Camera thread: ray casting / frame grabbing (tens of ms) must not run in the tick
//! (issue 6). It takes [`CaptureRequest`](crate::queues::CaptureRequest)s, fills a free [`CloudPool`] frame through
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
/// depth would deliver them; and, with `empty_prob` > 0 (`[sim] empty_frame_prob`), each
/// capture is empty with that probability, decided by a hash of `(seed, capture time)` so a
/// run and its replay agree. Captures inside a `panic_windows` window panic, as a driver bug
/// met by one frame would.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CameraFaults {
    pub empty_windows: Vec<(Duration, Duration)>,
    /// Captures inside one of these windows panic in the driver (HIL scenario 17).
    pub panic_windows: Vec<(Duration, Duration)>,
    /// The camera thread itself dies (panics outside any capture) at the first request made at
    /// or after this mission time (HIL scenario 19: the worker-lost path).
    pub thread_death_at: Option<Duration>,
    pub empty_prob: f64,
    pub seed: u64,
}

impl CameraFaults {
    pub fn is_empty(&self) -> bool {
        self.empty_windows.is_empty()
            && self.panic_windows.is_empty()
            && self.thread_death_at.is_none()
            && self.empty_prob <= 0.0
    }
    fn empty_at(&self, t: Duration) -> bool {
        self.empty_windows.iter().any(|(a, b)| t >= *a && t < *b)
            || (self.empty_prob > 0.0
                && unit_hash(self.seed, t.as_nanos() as u64) < self.empty_prob)
    }
}

/// SplitMix64 finaliser of `(seed, x)` mapped to [0, 1).
fn unit_hash(seed: u64, x: u64) -> f64 {
    let mut z = seed ^ x.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64
}

/// A [`FrameSource`] with [`CameraFaults`] applied.
pub struct FaultyCamera {
    pub inner: Box<dyn FrameSource>,
    pub faults: CameraFaults,
}

impl FrameSource for FaultyCamera {
    fn capture_into(&mut self, at: Duration, frame: &mut Cloud) -> Result<FrameMeta, DeviceError> {
        if self
            .faults
            .panic_windows
            .iter()
            .any(|(a, b)| at >= *a && at < *b)
        {
            panic!("injected camera driver panic at {at:?}");
        }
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
/// `death_at`: [`CameraFaults::thread_death_at`].
pub fn run_camera(
    mut camera: Box<dyn FrameSource>,
    links: Arc<Links>,
    pool: Arc<CloudPool>,
    death_at: Option<Duration>,
) {
    loop {
        let Some(req) = links.captures.pop() else {
            if links.shutdown.load(Ordering::Acquire) {
                return;
            }
            std::thread::sleep(Duration::from_micros(100));
            continue;
        };
        if death_at.is_some_and(|t| req.at >= t) {
            panic!("injected camera thread death at {:?}", req.at);
        }
        let t0 = Instant::now();
        let outcome = match pool.try_acquire() {
            None => Err(CaptureFailure::PoolExhausted),
            Some(h) => {
                let res = {
                    let mut frame = pool.frame(&h);
                    frame.clear();
                    // A driver that panics on one frame does not take the thread down: the
                    // capture fails (the mission skips that view) and the next one is tried.
                    let res = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                        camera.capture_into(req.at, &mut frame)
                    }));
                    if matches!(res, Ok(Ok(_))) {
                        frame.remove_non_finite();
                    }
                    res
                };
                match res {
                    Ok(Ok(meta)) => Ok((h, meta)),
                    Ok(Err(_)) => {
                        pool.release(h);
                        Err(CaptureFailure::Device)
                    }
                    Err(_) => {
                        links.camera_panics.fetch_add(1, Ordering::Relaxed);
                        pool.release(h);
                        Err(CaptureFailure::DriverPanic)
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
    death_at: Option<Duration>,
) -> std::io::Result<JoinHandle<()>> {
    std::thread::Builder::new()
        .name("camera".into())
        .spawn(move || {
            let _guard = crate::queues::ShutdownOnPanic(links.clone());
            run_camera(camera, links, pool, death_at)
        })
}

#[cfg(test)]
mod fault_tests {
    use super::*;

    #[test]
    fn empty_frame_probability_is_deterministic_and_near_p() {
        let f = CameraFaults {
            empty_prob: 0.25,
            seed: 7,
            ..Default::default()
        };
        let n = 4000;
        let hits = (0..n)
            .filter(|i| f.empty_at(Duration::from_millis(33 * i)))
            .count();
        assert!((800..1200).contains(&hits), "{hits} of {n}");
        let again = (0..n)
            .filter(|i| f.empty_at(Duration::from_millis(33 * i)))
            .count();
        assert_eq!(hits, again);
        assert!(!CameraFaults::default().empty_at(Duration::from_secs(1)));
        assert!(CameraFaults::default().is_empty() && !f.is_empty());
    }
}
