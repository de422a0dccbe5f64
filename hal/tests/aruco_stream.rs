//! The threaded ArUco marker detector (`hal::aruco::stream`) on rendered frames: the registered
//! board comes out under its registry id with its pose, each frame once, stale frames and a
//! closed stream are typed, lost frames and rejected poses are counted, and the control-thread
//! side (`detect`) allocates nothing (counting allocator, this thread only).

#![allow(unsafe_code)]

use hal::aruco::render::{render_board, Scene};
use hal::aruco::{
    ArucoDetector, ArucoMarkerDetector, ArucoStreamConfig, BoardLayout, ColorSource,
    DetectorParams, Dictionary, GrayImage, SourceError,
};
use hal::traits::{DeviceError, MarkerDetector};
use hal::types::{Intrinsics, MarkerDetection};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

struct Counting;
static ALLOCS: AtomicUsize = AtomicUsize::new(0);
thread_local! {
    static COUNT_HERE: Cell<bool> = const { Cell::new(false) };
}

fn counting() -> bool {
    COUNT_HERE.try_with(|c| c.get()).unwrap_or(false)
}

// SAFETY: forwards every call unchanged to the system allocator; only counts on the side.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        if counting() {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(l) }
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        if counting() {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        if counting() {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static A: Counting = Counting;

fn intr() -> Intrinsics {
    Intrinsics {
        width: 424,
        height: 240,
        fx: 205.0,
        fy: 205.0,
        cx: 212.0,
        cy: 120.0,
        distortion: [0.0; 5],
    }
}

fn layout() -> BoardLayout {
    BoardLayout {
        markers_x: 2,
        markers_y: 2,
        marker_length_m: 0.03,
        separation_m: 0.006,
        first_id: 4,
    }
}

fn board_pose() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.01, -0.01, 0.3),
        UnitQuaternion::from_euler_angles(std::f64::consts::PI + 0.2, 0.3, 0.4),
    )
}

/// Frames of a rendered board every `period`; frames listed in `lose` are lost; after `frames`
/// frames the stream closes. Stamps are on a local monotonic clock shared with the test.
struct Rendered {
    img: GrayImage,
    period: Duration,
    t0: Instant,
    k: u64,
    frames: u64,
    lose: Vec<u64>,
}

impl Rendered {
    fn new(frames: u64, lose: Vec<u64>, t0: Instant) -> Rendered {
        let dict = Dictionary::predefined("DICT_4X4_50").unwrap();
        let img = render_board(&dict, &layout(), &intr(), &board_pose(), &Scene::default());
        Rendered {
            img,
            period: Duration::from_millis(20),
            t0,
            k: 0,
            frames,
            lose,
        }
    }
}

impl ColorSource for Rendered {
    fn intrinsics(&self) -> Intrinsics {
        intr()
    }
    fn next_frame(&mut self, out: &mut GrayImage) -> Result<Duration, SourceError> {
        std::thread::sleep(self.period);
        self.k += 1;
        if self.k > self.frames {
            return Err(SourceError::Closed("test stream ended"));
        }
        if self.lose.contains(&self.k) {
            return Err(SourceError::Lost("test loses this frame"));
        }
        out.clone_from(&self.img);
        Ok(self.t0.elapsed())
    }
}

fn config(max_rms_px: f64) -> ArucoStreamConfig {
    ArucoStreamConfig {
        detector: ArucoDetector::new(
            Dictionary::predefined("DICT_4X4_50").unwrap(),
            DetectorParams::default(),
        ),
        boards: vec![(17, layout()), (18, BoardLayout::single(30, 0.05))],
        max_rms_px,
        max_frame_age: Duration::from_millis(500),
        max_consecutive_lost: 0,
        min_period: Duration::ZERO,
    }
}

fn wait_for<F: FnMut() -> bool>(mut f: F) {
    let t = Instant::now();
    while !f() {
        assert!(t.elapsed() < Duration::from_secs(20), "timed out");
        std::thread::sleep(Duration::from_millis(2));
    }
}

#[test]
fn registered_board_is_reported_once_per_frame_without_allocating_on_the_caller() {
    let t0 = Instant::now();
    let mut det =
        ArucoMarkerDetector::start(Rendered::new(40, vec![3, 4], t0), config(1.0)).unwrap();
    let mut out = heapless::Vec::<MarkerDetection, 8>::new();
    let mut got = Vec::new();
    let mut no_data = 0;
    let mut polls = 0;
    wait_for(|| {
        COUNT_HERE.with(|c| c.set(true));
        let r = det.detect(t0.elapsed(), &mut out);
        COUNT_HERE.with(|c| c.set(false));
        polls += 1;
        match r {
            Ok(()) => got.push(out.clone()),
            Err(DeviceError::NoData) => no_data += 1,
            Err(e) => panic!("{e}"),
        }
        got.len() >= 10
    });
    assert_eq!(
        ALLOCS.load(Ordering::Relaxed),
        0,
        "detect allocated on the control thread"
    );
    for frame in &got {
        assert_eq!(frame.len(), 1, "one registered board per frame: {frame:?}");
        let d = frame[0];
        assert_eq!(d.id, 17, "the registry id, not a marker id");
        let e_mm = (d.t_c_m.translation.vector - board_pose().translation.vector).norm() * 1e3;
        let e_deg = d
            .t_c_m
            .rotation
            .angle_to(&board_pose().rotation)
            .to_degrees();
        assert!(e_mm < 1.0 && e_deg < 1.0, "{e_mm:.3} mm {e_deg:.3} deg");
    }
    // every frame once: strictly increasing stamps
    assert!(got.windows(2).all(|w| w[1][0].stamp > w[0][0].stamp));
    assert!(
        no_data > 0,
        "polls faster than frames see NoData between frames ({polls} polls)"
    );
    let s = det.stats();
    assert_eq!(s.frames_lost, 2);
    assert!(s.frames_with_boards >= 10 && s.boards_reported == s.frames_with_boards);
    assert_eq!(s.poses_rejected, 0);
    assert!(s.polls_without_new_frame >= no_data as u64);
    det.shutdown();
    assert!(!det.io_alive());
}

#[test]
fn a_closed_stream_is_not_connected_and_stale_frames_are_no_data() {
    let t0 = Instant::now();
    let mut det = ArucoMarkerDetector::start(Rendered::new(3, vec![], t0), config(1.0)).unwrap();
    wait_for(|| !det.io_alive());
    let mut out = heapless::Vec::<MarkerDetection, 8>::new();
    // the last frame is still there, but far in the past by now
    let late = t0.elapsed() + Duration::from_secs(5);
    assert_eq!(det.detect(late, &mut out), Err(DeviceError::NoData));
    assert_eq!(det.stats().polls_stale, 1);
    assert_eq!(
        det.detect(late, &mut out),
        Err(DeviceError::NotConnected("aruco thread ended"))
    );
    assert!(out.is_empty());
}

#[test]
fn poses_above_the_rms_limit_are_rejected_and_counted() {
    let t0 = Instant::now();
    // an impossible limit: every pose is rejected, frames come with no board
    let mut det = ArucoMarkerDetector::start(Rendered::new(6, vec![], t0), config(0.0)).unwrap();
    wait_for(|| !det.io_alive());
    let s = det.stats();
    assert_eq!((s.frames, s.frames_with_boards), (6, 0));
    assert_eq!(s.poses_rejected, 6);
    let mut out = heapless::Vec::<MarkerDetection, 8>::new();
    assert_eq!(det.detect(t0.elapsed(), &mut out), Ok(()));
    assert!(
        out.is_empty(),
        "the frame was seen, with no registered board in it"
    );
}

#[test]
fn frames_sooner_than_min_period_are_skipped_and_counted() {
    let t0 = Instant::now();
    let mut cfg = config(1.0);
    cfg.min_period = Duration::from_millis(70);
    // 30 frames 20 ms apart (0.6 s): about one in four is detected on
    let det = ArucoMarkerDetector::start(Rendered::new(30, vec![], t0), cfg).unwrap();
    wait_for(|| !det.io_alive());
    let elapsed = t0.elapsed();
    let s = det.stats();
    assert_eq!(s.frames, 30);
    assert_eq!(s.frames_skipped + s.frames_with_boards, 30, "{s:?}");
    // detections are >= 70 ms apart, whatever the machine's load did to the frame spacing
    let most = 1 + (elapsed.as_millis() / 70) as u64;
    assert!(
        (2..=most).contains(&s.frames_with_boards) && s.frames_skipped > 0,
        "detected on {} of 30 frames in {elapsed:?} (at most {most})",
        s.frames_with_boards
    );
}
