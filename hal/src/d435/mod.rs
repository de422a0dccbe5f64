//! Intel RealSense D435 on the robot without the vendor SDK (ALGORITHMS.md §1.4, §3.1): the
//! depth (`Z16 `) and colour (`YUYV`) streams are read through Video4Linux2 ([`v4l2`]), the
//! depth image is turned into a coloured cloud in the colour optical frame ([`convert`]), and
//! the colour stream is shared between the cloud and the ArUco detector thread.
//!
//! * [`D435Camera`] is the [`DepthCamera`]: `capture` (on the camera thread, never on the tick)
//!   waits for the next depth frame (bounded by `frame_timeout`), takes the newest colour frame
//!   and converts into the caller's buffers.
//! * [`ColorHub`] runs the `d435-colour` thread that owns the colour stream and keeps the newest
//!   frame; [`HubColorSource`] hands its frames (luma) to `aruco::ArucoMarkerDetector`.
//!
//! The streams are [`FrameStream`]s, so everything above the device is tested with synthetic
//! frames; the V4L2 part needs the camera itself (not available where this was written).

pub mod convert;
pub mod v4l2;
pub mod wait;

use crate::aruco::{ColorSource, GrayImage, SourceError};
use crate::clock::Clock;
use crate::traits::{DepthCamera, DeviceError};
use crate::types::{FrameMeta, Intrinsics};
use convert::{yuyv_luma, DepthToCloud};
use nalgebra::Point3;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

/// Why a stream gave no frame.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum StreamError {
    #[error("cannot open the stream: {0}")]
    Open(String),
    #[error("no frame within the timeout")]
    Timeout,
    #[error("frame flagged corrupt or short")]
    Corrupt,
    #[error("stream closed: {0}")]
    Closed(String),
}

/// A source of raw frames of a fixed size (a V4L2 node, or a test's synthetic frames).
pub trait FrameStream: Send {
    fn describe(&self) -> String;
    /// Bytes of one frame.
    fn frame_bytes(&self) -> usize;
    /// Waits at most `timeout` for the next frame and copies it into `out`
    /// (`out.len() == frame_bytes()`).
    fn next(&mut self, timeout: Duration, out: &mut [u8]) -> Result<(), StreamError>;
}

impl<T: FrameStream + ?Sized> FrameStream for Box<T> {
    fn describe(&self) -> String {
        (**self).describe()
    }
    fn frame_bytes(&self) -> usize {
        (**self).frame_bytes()
    }
    fn next(&mut self, timeout: Duration, out: &mut [u8]) -> Result<(), StreamError> {
        (**self).next(timeout, out)
    }
}

/// Counters of the camera and its colour thread.
#[derive(Debug, Default)]
pub struct D435Counters {
    pub depth_frames: AtomicU64,
    pub depth_timeouts: AtomicU64,
    pub depth_corrupt: AtomicU64,
    pub color_frames: AtomicU64,
    pub color_timeouts: AtomicU64,
    pub color_corrupt: AtomicU64,
    /// Captures refused because no colour frame had arrived or it was too old.
    pub captures_without_color: AtomicU64,
}

/// Plain copy of [`D435Counters`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct D435Stats {
    pub depth_frames: u64,
    pub depth_timeouts: u64,
    pub depth_corrupt: u64,
    pub color_frames: u64,
    pub color_timeouts: u64,
    pub color_corrupt: u64,
    pub captures_without_color: u64,
}

impl D435Counters {
    pub fn snapshot(&self) -> D435Stats {
        let g = |a: &AtomicU64| a.load(Ordering::Relaxed);
        D435Stats {
            depth_frames: g(&self.depth_frames),
            depth_timeouts: g(&self.depth_timeouts),
            depth_corrupt: g(&self.depth_corrupt),
            color_frames: g(&self.color_frames),
            color_timeouts: g(&self.color_timeouts),
            color_corrupt: g(&self.color_corrupt),
            captures_without_color: g(&self.captures_without_color),
        }
    }
}

struct ColorSlot {
    seq: u64,
    stamp: Duration,
    yuyv: Vec<u8>,
}

struct HubShared {
    slot: Mutex<ColorSlot>,
    fresh: Condvar,
    alive: AtomicBool,
    shutdown: AtomicBool,
}

/// Dropped when the `d435-colour` thread ends (returning or unwinding): clears `alive` under
/// the slot's lock, so a reader between its check and its wait cannot miss the wake-up.
struct HubClosing(Arc<HubShared>);

impl Drop for HubClosing {
    fn drop(&mut self) {
        let _slot = self.0.slot.lock().unwrap_or_else(|e| e.into_inner());
        self.0.alive.store(false, Ordering::Release);
        self.0.fresh.notify_all();
    }
}

/// Owner of the colour stream: a `d435-colour` thread keeps the newest frame (buffers made at
/// start; readers copy under a short lock, off the tick).
pub struct ColorHub {
    shared: Arc<HubShared>,
    intr: Intrinsics,
    thread: Option<JoinHandle<()>>,
    counters: Arc<D435Counters>,
}

impl ColorHub {
    /// Starts the colour thread on `stream` (frames of `intr.width * intr.height` YUYV pixels),
    /// stamping each frame with `clock`.
    pub fn start<S: FrameStream + 'static>(
        mut stream: S,
        intr: Intrinsics,
        clock: Arc<dyn Clock>,
        frame_timeout: Duration,
        counters: Arc<D435Counters>,
    ) -> Result<ColorHub, StreamError> {
        let bytes = 2 * (intr.width * intr.height) as usize;
        if stream.frame_bytes() != bytes {
            return Err(StreamError::Open(format!(
                "{}: {} bytes per frame, the colour intrinsics ({}x{} YUYV) need {bytes}",
                stream.describe(),
                stream.frame_bytes(),
                intr.width,
                intr.height
            )));
        }
        let shared = Arc::new(HubShared {
            slot: Mutex::new(ColorSlot {
                seq: 0,
                stamp: Duration::ZERO,
                yuyv: vec![0; bytes],
            }),
            fresh: Condvar::new(),
            alive: AtomicBool::new(true),
            shutdown: AtomicBool::new(false),
        });
        let (sh, c) = (shared.clone(), counters.clone());
        let thread = std::thread::Builder::new()
            .name("d435-colour".into())
            .spawn(move || {
                // marks the stream ended and wakes the readers however the thread ends, a panic
                // in the stream included (readers then see `Closed`, the camera `NotConnected`)
                let _closing = HubClosing(sh.clone());
                let mut buf = vec![0u8; bytes];
                while !sh.shutdown.load(Ordering::Acquire) {
                    match stream.next(frame_timeout, &mut buf) {
                        Ok(()) => {
                            let stamp = clock.now();
                            if let Ok(mut s) = sh.slot.lock() {
                                std::mem::swap(&mut s.yuyv, &mut buf);
                                s.seq += 1;
                                s.stamp = stamp;
                            }
                            c.color_frames.fetch_add(1, Ordering::Relaxed);
                            sh.fresh.notify_all();
                        }
                        Err(StreamError::Timeout) => {
                            c.color_timeouts.fetch_add(1, Ordering::Relaxed);
                        }
                        Err(StreamError::Corrupt) => {
                            c.color_corrupt.fetch_add(1, Ordering::Relaxed);
                        }
                        Err(e) => {
                            tracing::warn!("d435 colour stream: {e}");
                            break;
                        }
                    }
                }
            })
            .map_err(|e| StreamError::Open(format!("colour thread: {e}")))?;
        Ok(ColorHub {
            shared,
            intr,
            thread: Some(thread),
            counters,
        })
    }

    pub fn intrinsics(&self) -> Intrinsics {
        self.intr
    }

    pub fn io_alive(&self) -> bool {
        self.shared.alive.load(Ordering::Acquire)
    }

    /// A frame source for the ArUco thread.
    pub fn source(&self, frame_timeout: Duration) -> HubColorSource {
        HubColorSource {
            shared: self.shared.clone(),
            intr: self.intr,
            last_seq: 0,
            timeout: frame_timeout,
        }
    }

    /// Copies the newest frame into `out` if it is newer than `min_stamp`; its `(seq, stamp)`.
    fn newest(&self, out: &mut [u8], min_stamp: Duration) -> Option<(u64, Duration)> {
        let s = self.shared.slot.lock().ok()?;
        if s.seq == 0 || s.stamp < min_stamp {
            return None;
        }
        out.copy_from_slice(&s.yuyv);
        Some((s.seq, s.stamp))
    }

    pub fn stats(&self) -> D435Stats {
        self.counters.snapshot()
    }

    /// Ends the colour thread (after its current wait) and joins it.
    pub fn shutdown(&mut self) {
        self.shared.shutdown.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for ColorHub {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// The colour stream's frames as grey images, each frame once (for `ArucoMarkerDetector`).
pub struct HubColorSource {
    shared: Arc<HubShared>,
    intr: Intrinsics,
    last_seq: u64,
    timeout: Duration,
}

impl ColorSource for HubColorSource {
    fn intrinsics(&self) -> Intrinsics {
        self.intr
    }

    fn next_frame(&mut self, out: &mut GrayImage) -> Result<Duration, SourceError> {
        let (w, h) = (self.intr.width as usize, self.intr.height as usize);
        if out.width != w || out.height != h || out.data.len() != w * h {
            *out = GrayImage::new(w, h, 0);
        }
        let guard = self
            .shared
            .slot
            .lock()
            .map_err(|_| SourceError::Closed("colour slot poisoned"))?;
        let (s, _) = self
            .shared
            .fresh
            .wait_timeout_while(guard, self.timeout, |s| {
                s.seq == self.last_seq && self.shared.alive.load(Ordering::Acquire)
            })
            .map_err(|_| SourceError::Closed("colour slot poisoned"))?;
        if s.seq == self.last_seq {
            return Err(if self.shared.alive.load(Ordering::Acquire) {
                SourceError::Lost("no colour frame within the timeout")
            } else {
                SourceError::Closed("colour stream ended")
            });
        }
        self.last_seq = s.seq;
        yuyv_luma(&s.yuyv, &mut out.data);
        Ok(s.stamp)
    }
}

/// Camera settings the backend needs beyond the two streams.
#[derive(Clone, Debug)]
pub struct D435Options {
    /// Longest wait for a depth frame in `capture`.
    pub frame_timeout: Duration,
    /// The colour frame paired with a depth frame may be at most this much older.
    pub max_color_lag: Duration,
}

/// The D435 as the mission's [`DepthCamera`].
pub struct D435Camera<S: FrameStream> {
    depth: S,
    hub: Arc<ColorHub>,
    conv: DepthToCloud,
    clock: Arc<dyn Clock>,
    opts: D435Options,
    z16: Vec<u8>,
    yuyv: Vec<u8>,
    seq: u64,
    counters: Arc<D435Counters>,
}

impl<S: FrameStream> D435Camera<S> {
    /// `depth` must give `conv`'s depth frames, `hub` its colour frames.
    pub fn new(
        depth: S,
        hub: Arc<ColorHub>,
        conv: DepthToCloud,
        clock: Arc<dyn Clock>,
        opts: D435Options,
    ) -> Result<D435Camera<S>, StreamError> {
        let (zb, cb) = conv.frame_bytes();
        if depth.frame_bytes() != zb {
            return Err(StreamError::Open(format!(
                "{}: {} bytes per frame, the depth intrinsics ({}x{} Z16) need {zb}",
                depth.describe(),
                depth.frame_bytes(),
                conv.depth_intrinsics().width,
                conv.depth_intrinsics().height
            )));
        }
        if hub.intrinsics() != conv.color_intrinsics() {
            return Err(StreamError::Open(
                "the colour stream and the conversion disagree on the colour intrinsics".into(),
            ));
        }
        let counters = hub.counters.clone();
        Ok(D435Camera {
            depth,
            hub,
            conv,
            clock,
            opts,
            z16: vec![0; zb],
            yuyv: vec![0; cb],
            seq: 0,
            counters,
        })
    }

    pub fn stats(&self) -> D435Stats {
        self.counters.snapshot()
    }
}

impl<S: FrameStream> DepthCamera for D435Camera<S> {
    fn intrinsics(&self) -> Intrinsics {
        self.conv.color_intrinsics()
    }

    fn capture(
        &mut self,
        _now: Duration,
        points: &mut [Point3<f32>],
        colors: &mut [[u8; 3]],
    ) -> Result<FrameMeta, DeviceError> {
        match self.depth.next(self.opts.frame_timeout, &mut self.z16) {
            Ok(()) => {
                self.counters.depth_frames.fetch_add(1, Ordering::Relaxed);
            }
            Err(StreamError::Timeout) => {
                self.counters.depth_timeouts.fetch_add(1, Ordering::Relaxed);
                return Err(DeviceError::Capture("no depth frame within the timeout"));
            }
            Err(StreamError::Corrupt) => {
                self.counters.depth_corrupt.fetch_add(1, Ordering::Relaxed);
                return Err(DeviceError::Capture("depth frame corrupt"));
            }
            Err(_) => return Err(DeviceError::NotConnected("d435 depth stream")),
        }
        let stamp = self.clock.now();
        let min = stamp.saturating_sub(self.opts.max_color_lag);
        if self.hub.newest(&mut self.yuyv, min).is_none() {
            self.counters
                .captures_without_color
                .fetch_add(1, Ordering::Relaxed);
            return Err(if self.hub.io_alive() {
                DeviceError::Capture("no recent colour frame")
            } else {
                DeviceError::NotConnected("d435 colour stream")
            });
        }
        let n = self
            .conv
            .convert(&self.z16, &self.yuyv, points, colors)
            .ok_or(DeviceError::Capture("frame size"))?;
        self.seq += 1;
        Ok(FrameMeta {
            stamp,
            n_points: n,
            seq: self.seq,
        })
    }
}
