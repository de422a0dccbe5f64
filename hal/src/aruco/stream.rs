//! [`ArucoMarkerDetector`]: the real-hardware [`MarkerDetector`] (ARCHITECTURE.md "Hardware
//! abstraction": state from the latest snapshot an I/O thread published). An `aruco` thread
//! takes grey frames from a [`ColorSource`] (the colour stream), detects the markers, estimates
//! the pose `T_C_M` of every registered board seen and publishes the frame's detections into a
//! one-slot lock-free cell; [`MarkerDetector::detect`] on the control thread copies the newest
//! frame's detections out — no lock, no allocation, no wait. Each frame is reported once (a
//! poll with no new frame since the last is `NoData`, so the N_avg averaging of §3.13 never
//! counts a frame twice); a frame older than `max_frame_age` is `NoData` too; once the thread
//! has ended (the source closed or failed for good) `detect` says `NotConnected`. Everything
//! rejected or missed is counted in [`ArucoCounters`].

use super::{estimate_board_pose, ArucoDetector, BoardLayout, DetectorScratch, GrayImage};
use crate::traits::{DeviceError, MarkerDetector};
use crate::types::{Intrinsics, MarkerDetection};
use crate::ugv::latest::{latest, AliveGuard, LatestReader, LatestWriter};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Most boards reported per frame (the `detect` buffer's capacity).
pub const MAX_BOARDS: usize = 8;

/// Why a colour source gave no frame.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum SourceError {
    /// This frame is lost (timeout, corrupt buffer); the next may come.
    #[error("frame lost: {0}")]
    Lost(&'static str),
    /// The stream has ended (device gone); the thread stops.
    #[error("stream closed: {0}")]
    Closed(&'static str),
}

/// Grey frames of the colour stream, stamped on the control clock.
pub trait ColorSource: Send {
    /// Colour-stream intrinsics (with distortion) at the size of the frames it gives.
    fn intrinsics(&self) -> Intrinsics;
    /// Waits for the next frame and writes it into `out` (resized as needed); its capture stamp.
    fn next_frame(&mut self, out: &mut GrayImage) -> Result<Duration, SourceError>;
}

/// Parameters of the detector thread.
#[derive(Clone, Debug)]
pub struct ArucoStreamConfig {
    pub detector: ArucoDetector,
    /// Registry id reported for a board -> its printed layout.
    pub boards: Vec<(u32, BoardLayout)>,
    /// A board pose whose corner reprojection RMS is above this is rejected, px.
    pub max_rms_px: f64,
    /// Newest frame older than this at `detect` time: `NoData`.
    pub max_frame_age: Duration,
    /// Consecutive lost frames after which the thread gives up (0 = never).
    pub max_consecutive_lost: u32,
    /// Frames arriving sooner than this after the last one detected on are skipped (counted):
    /// the mission polls at `[camera] detection_hz`, so detecting every 30 fps frame would only
    /// burn a core. `Duration::ZERO` = every frame.
    pub min_period: Duration,
}

/// What the thread did (all monotonic counts, read with `snapshot`).
#[derive(Debug, Default)]
pub struct ArucoCounters {
    pub frames: AtomicU64,
    pub frames_lost: AtomicU64,
    /// Frames not detected on ([`ArucoStreamConfig::min_period`]).
    pub frames_skipped: AtomicU64,
    pub frames_with_boards: AtomicU64,
    pub boards_reported: AtomicU64,
    pub poses_rejected: AtomicU64,
    /// More registered boards in one frame than [`MAX_BOARDS`] (the rest dropped).
    pub boards_dropped: AtomicU64,
    pub polls_without_new_frame: AtomicU64,
    pub polls_stale: AtomicU64,
    pub detect_us_max: AtomicU64,
    pub detect_us_last: AtomicU64,
}

/// Plain copy of [`ArucoCounters`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct ArucoStats {
    pub frames: u64,
    pub frames_lost: u64,
    pub frames_skipped: u64,
    pub frames_with_boards: u64,
    pub boards_reported: u64,
    pub poses_rejected: u64,
    pub boards_dropped: u64,
    pub polls_without_new_frame: u64,
    pub polls_stale: u64,
    pub detect_us_max: u64,
    pub detect_us_last: u64,
}

impl ArucoCounters {
    pub fn snapshot(&self) -> ArucoStats {
        let g = |a: &AtomicU64| a.load(Ordering::Relaxed);
        ArucoStats {
            frames: g(&self.frames),
            frames_lost: g(&self.frames_lost),
            frames_skipped: g(&self.frames_skipped),
            frames_with_boards: g(&self.frames_with_boards),
            boards_reported: g(&self.boards_reported),
            poses_rejected: g(&self.poses_rejected),
            boards_dropped: g(&self.boards_dropped),
            polls_without_new_frame: g(&self.polls_without_new_frame),
            polls_stale: g(&self.polls_stale),
            detect_us_max: g(&self.detect_us_max),
            detect_us_last: g(&self.detect_us_last),
        }
    }
}

/// One processed frame's detections (Copy: it crosses the lock-free cell by value).
#[derive(Clone, Copy, Debug)]
struct FrameDetections {
    seq: u64,
    stamp: Duration,
    n: usize,
    items: [MarkerDetection; MAX_BOARDS],
}

/// The real-hardware marker detector. Dropping it stops and joins its thread.
pub struct ArucoMarkerDetector {
    latest: LatestReader<FrameDetections>,
    counters: Arc<ArucoCounters>,
    alive: Arc<AtomicBool>,
    shutdown: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
    last_seq: u64,
    max_frame_age: Duration,
}

impl ArucoMarkerDetector {
    /// Starts the `aruco` thread on `source`.
    pub fn start<S: ColorSource + 'static>(
        mut source: S,
        cfg: ArucoStreamConfig,
    ) -> std::io::Result<ArucoMarkerDetector> {
        let (w, r) = latest();
        let counters = Arc::new(ArucoCounters::default());
        let alive = Arc::new(AtomicBool::new(true));
        let shutdown = Arc::new(AtomicBool::new(false));
        let (c, al, sd) = (counters.clone(), alive.clone(), shutdown.clone());
        let max_frame_age = cfg.max_frame_age;
        let thread = std::thread::Builder::new()
            .name("aruco".into())
            .spawn(move || {
                let _guard = AliveGuard(al);
                run(&mut source, &cfg, &w, &c, &sd);
            })?;
        Ok(ArucoMarkerDetector {
            latest: r,
            counters,
            alive,
            shutdown,
            thread: Some(thread),
            last_seq: 0,
            max_frame_age,
        })
    }

    pub fn stats(&self) -> ArucoStats {
        self.counters.snapshot()
    }

    pub fn counters(&self) -> Arc<ArucoCounters> {
        self.counters.clone()
    }

    /// The thread is running (false once the source closed, it gave up, or it panicked).
    pub fn io_alive(&self) -> bool {
        self.alive.load(Ordering::Acquire)
    }

    /// Ends the thread (after the frame it is waiting for) and joins it.
    pub fn shutdown(&mut self) {
        self.shutdown.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for ArucoMarkerDetector {
    fn drop(&mut self) {
        self.shutdown();
    }
}

impl MarkerDetector for ArucoMarkerDetector {
    fn detect(
        &mut self,
        now: Duration,
        out: &mut heapless::Vec<MarkerDetection, 8>,
    ) -> Result<(), DeviceError> {
        out.clear();
        let newest = self.latest.get();
        let Some(f) = newest.filter(|f| f.seq != self.last_seq) else {
            if !self.io_alive() {
                return Err(DeviceError::NotConnected("aruco thread ended"));
            }
            self.counters
                .polls_without_new_frame
                .fetch_add(1, Ordering::Relaxed);
            return Err(DeviceError::NoData);
        };
        self.last_seq = f.seq;
        if now.saturating_sub(f.stamp) > self.max_frame_age {
            self.counters.polls_stale.fetch_add(1, Ordering::Relaxed);
            return Err(DeviceError::NoData);
        }
        for d in &f.items[..f.n] {
            let _ = out.push(*d);
        }
        Ok(())
    }
}

fn run<S: ColorSource>(
    source: &mut S,
    cfg: &ArucoStreamConfig,
    out: &LatestWriter<FrameDetections>,
    c: &ArucoCounters,
    shutdown: &AtomicBool,
) {
    let intr = source.intrinsics();
    let mut img = GrayImage::new(intr.width as usize, intr.height as usize, 0);
    let mut scratch = DetectorScratch::default();
    let mut seq = 0u64;
    let mut lost_in_a_row = 0u32;
    let mut last_detected: Option<Duration> = None;
    while !shutdown.load(Ordering::Acquire) {
        let stamp = match source.next_frame(&mut img) {
            Ok(s) => s,
            Err(SourceError::Closed(why)) => {
                tracing::warn!("aruco: colour stream closed: {why}");
                return;
            }
            Err(SourceError::Lost(why)) => {
                c.frames_lost.fetch_add(1, Ordering::Relaxed);
                lost_in_a_row += 1;
                if cfg.max_consecutive_lost > 0 && lost_in_a_row >= cfg.max_consecutive_lost {
                    tracing::warn!(
                        "aruco: {lost_in_a_row} frames lost in a row ({why}): giving up"
                    );
                    return;
                }
                continue;
            }
        };
        lost_in_a_row = 0;
        c.frames.fetch_add(1, Ordering::Relaxed);
        if last_detected.is_some_and(|t| stamp.saturating_sub(t) < cfg.min_period) {
            c.frames_skipped.fetch_add(1, Ordering::Relaxed);
            continue;
        }
        last_detected = Some(stamp);
        let t0 = Instant::now();
        let found = cfg.detector.detect_with(&img, &mut scratch);
        let mut f = FrameDetections {
            seq: seq + 1,
            stamp,
            n: 0,
            items: [MarkerDetection {
                id: 0,
                t_c_m: nalgebra::Isometry3::identity(),
                stamp,
            }; MAX_BOARDS],
        };
        for (id, layout) in &cfg.boards {
            if !found.iter().any(|m| layout.contains(m.id)) {
                continue;
            }
            match estimate_board_pose(layout, &found, &intr) {
                Ok(p) if p.rms_px <= cfg.max_rms_px => {
                    if f.n < MAX_BOARDS {
                        f.items[f.n] = MarkerDetection {
                            id: *id,
                            t_c_m: p.t_c_m,
                            stamp,
                        };
                        f.n += 1;
                    } else {
                        c.boards_dropped.fetch_add(1, Ordering::Relaxed);
                    }
                }
                _ => {
                    c.poses_rejected.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
        let us = t0.elapsed().as_micros() as u64;
        c.detect_us_last.store(us, Ordering::Relaxed);
        c.detect_us_max.fetch_max(us, Ordering::Relaxed);
        if f.n > 0 {
            c.frames_with_boards.fetch_add(1, Ordering::Relaxed);
            c.boards_reported.fetch_add(f.n as u64, Ordering::Relaxed);
        }
        seq += 1;
        out.publish(f);
    }
}
