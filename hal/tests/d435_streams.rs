//! The D435 backend above the device (`hal::d435`): Z16 + YUYV frames to a coloured cloud in
//! the colour frame, the camera over scripted streams (timeouts, corrupt frames, no colour, a
//! closed stream, a panicking colour thread), the colour stream feeding the ArUco thread, and opening a missing device.

use hal::aruco::render::{render_board, Scene};
use hal::aruco::{
    ArucoDetector, ArucoMarkerDetector, ArucoStreamConfig, BoardLayout, ColorSource,
    DetectorParams, Dictionary,
};
use hal::d435::convert::{rgb_to_yuyv, yuyv_rgb, DepthToCloud};
use hal::d435::v4l2::V4l2Stream;
use hal::d435::{ColorHub, D435Camera, D435Counters, D435Options, FrameStream, StreamError};
use hal::traits::{DepthCamera, DeviceError, MarkerDetector};
use hal::types::{Intrinsics, MarkerDetection};
use hal::{Clock, RealClock};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion};
use std::collections::VecDeque;
use std::sync::Arc;
use std::time::{Duration, Instant};

fn intr(w: u32, h: u32, f: f64) -> Intrinsics {
    Intrinsics {
        width: w,
        height: h,
        fx: f,
        fy: f,
        cx: (w as f64 - 1.0) / 2.0,
        cy: (h as f64 - 1.0) / 2.0,
        distortion: [0.0; 5],
    }
}

/// A flat wall `z_m` in front of the depth camera, in depth units of 1 mm.
fn wall_z16(i: &Intrinsics, z_m: f64) -> Vec<u8> {
    let raw = (z_m / 0.001).round() as u16;
    let mut v = Vec::new();
    for k in 0..i.width * i.height {
        // a hole (no depth) every 7th pixel
        let r = if k % 7 == 3 { 0 } else { raw };
        v.extend_from_slice(&r.to_le_bytes());
    }
    v
}

/// Left half red, right half green.
fn halves_yuyv(i: &Intrinsics) -> Vec<u8> {
    let (w, h) = (i.width as usize, i.height as usize);
    let rgb: Vec<[u8; 3]> = (0..w * h)
        .map(|k| {
            if k % w < w / 2 {
                [200, 30, 30]
            } else {
                [30, 200, 30]
            }
        })
        .collect();
    let mut out = vec![0; 2 * w * h];
    rgb_to_yuyv(&rgb, &mut out);
    out
}

#[test]
fn depth_frames_become_coloured_points_in_the_colour_frame() {
    let d = intr(64, 48, 60.0);
    let c = intr(80, 60, 60.0);
    // the colour camera 15 mm to the depth camera's left: p_c = p_d + (0.015, 0, 0)
    let t_c_d = Isometry3::translation(0.015, 0.0, 0.0);
    let conv = DepthToCloud::new(d, c, t_c_d, 0.001, [0.1, 3.0]);
    let z16 = wall_z16(&d, 0.8);
    let yuyv = halves_yuyv(&c);
    let mut pts = vec![Point3::origin(); 64 * 48];
    let mut cols = vec![[0u8; 3]; 64 * 48];
    let n = conv.convert(&z16, &yuyv, &mut pts, &mut cols).unwrap();
    let holes = (0..64 * 48).filter(|k| k % 7 == 3).count();
    assert_eq!(
        n,
        64 * 48 - holes,
        "every pixel with depth lands in the wider colour view"
    );
    for (p, col) in pts[..n].iter().zip(&cols[..n]) {
        assert!((p.z - 0.8).abs() < 1e-6, "{p}");
        // colour by where the point projects in the colour image
        let u = 60.0 * p.x as f64 / p.z as f64 + 39.5;
        if u < 39.0 {
            assert!(
                col[0] > 150 && col[1] < 80,
                "left is red: {col:?} at u {u:.1}"
            );
        } else if u > 40.5 {
            assert!(
                col[1] > 150 && col[0] < 80,
                "right is green: {col:?} at u {u:.1}"
            );
        }
    }
    let xs: Vec<f32> = pts[..n].iter().map(|p| p.x).collect();
    let mean_x = xs.iter().sum::<f32>() / n as f32;
    assert!(
        (mean_x - 0.015).abs() < 2e-3,
        "shifted by the extrinsic: mean x {mean_x}"
    );
    // out of range, capacity, wrong sizes
    let far = DepthToCloud::new(d, c, t_c_d, 0.001, [0.1, 0.5]);
    assert_eq!(far.convert(&z16, &yuyv, &mut pts, &mut cols), Some(0));
    assert_eq!(
        conv.convert(&z16, &yuyv, &mut pts[..100], &mut cols[..100]),
        Some(100)
    );
    assert_eq!(conv.convert(&z16[..10], &yuyv, &mut pts, &mut cols), None);
    assert!(yuyv_rgb(&yuyv, 80, 0, 0)[0] > 150);
}

/// Frames or errors, played in order; then `Closed`.
struct Script {
    bytes: usize,
    items: VecDeque<Result<Vec<u8>, StreamError>>,
    repeat_last: Option<Vec<u8>>,
    period: Duration,
}

impl FrameStream for Script {
    fn describe(&self) -> String {
        "script".into()
    }
    fn frame_bytes(&self) -> usize {
        self.bytes
    }
    fn next(&mut self, _timeout: Duration, out: &mut [u8]) -> Result<(), StreamError> {
        std::thread::sleep(self.period);
        match self.items.pop_front() {
            Some(Ok(f)) => {
                out.copy_from_slice(&f);
                Ok(())
            }
            Some(Err(e)) => Err(e),
            None => match &self.repeat_last {
                Some(f) => {
                    out.copy_from_slice(f);
                    Ok(())
                }
                None => Err(StreamError::Closed("script ended".into())),
            },
        }
    }
}

/// 100 ms frame timeout, colour at most 200 ms older than depth.
fn opts() -> D435Options {
    D435Options {
        frame_timeout: Duration::from_millis(100),
        max_color_lag: Duration::from_millis(200),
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
fn the_camera_pairs_depth_with_recent_colour_and_types_every_failure() {
    let d = intr(32, 24, 30.0);
    let c = intr(32, 24, 30.0);
    let clock: Arc<dyn Clock> = Arc::new(RealClock::new());
    let counters = Arc::new(D435Counters::default());
    let colour = Script {
        bytes: 2 * 32 * 24,
        items: VecDeque::from(vec![Err(StreamError::Corrupt), Err(StreamError::Timeout)]),
        repeat_last: Some(halves_yuyv(&c)),
        period: Duration::from_millis(5),
    };
    let hub = Arc::new(
        ColorHub::start(
            colour,
            c,
            clock.clone(),
            Duration::from_millis(100),
            counters,
        )
        .unwrap(),
    );
    wait_for(|| hub.stats().color_frames >= 2);
    let z = wall_z16(&d, 1.0);
    let depth = Script {
        bytes: 2 * 32 * 24,
        items: VecDeque::from(vec![
            Ok(z.clone()),
            Err(StreamError::Timeout),
            Err(StreamError::Corrupt),
            Ok(z.clone()),
        ]),
        repeat_last: None,
        period: Duration::ZERO,
    };
    let conv = DepthToCloud::new(d, c, Isometry3::identity(), 0.001, [0.1, 3.0]);
    let mut cam = D435Camera::new(depth, hub.clone(), conv, clock.clone(), opts()).unwrap();
    let mut pts = vec![Point3::origin(); 32 * 24];
    let mut cols = vec![[0u8; 3]; 32 * 24];
    let m = cam.capture(clock.now(), &mut pts, &mut cols).unwrap();
    assert_eq!(
        m.n_points,
        32 * 24 - (0..32 * 24).filter(|k| k % 7 == 3).count()
    );
    assert_eq!(m.seq, 1);
    assert_eq!(
        cam.capture(clock.now(), &mut pts, &mut cols),
        Err(DeviceError::Capture("no depth frame within the timeout"))
    );
    assert_eq!(
        cam.capture(clock.now(), &mut pts, &mut cols),
        Err(DeviceError::Capture("depth frame corrupt"))
    );
    assert!(cam.capture(clock.now(), &mut pts, &mut cols).is_ok());
    assert_eq!(
        cam.capture(clock.now(), &mut pts, &mut cols),
        Err(DeviceError::NotConnected("d435 depth stream"))
    );
    let s = cam.stats();
    assert_eq!(
        (s.depth_frames, s.depth_timeouts, s.depth_corrupt),
        (2, 1, 1)
    );
    assert_eq!((s.color_corrupt, s.color_timeouts), (1, 1));
    // a frame size that does not match the intrinsics is refused at start
    let wrong = Script {
        bytes: 10,
        items: VecDeque::new(),
        repeat_last: None,
        period: Duration::ZERO,
    };
    let conv = DepthToCloud::new(d, c, Isometry3::identity(), 0.001, [0.1, 3.0]);
    assert!(matches!(
        D435Camera::new(wrong, hub, conv, clock, opts()),
        Err(StreamError::Open(_))
    ));
}

#[test]
fn without_colour_a_capture_fails_and_a_dead_colour_stream_is_not_connected() {
    let d = intr(16, 12, 15.0);
    let clock: Arc<dyn Clock> = Arc::new(RealClock::new());
    let colour = Script {
        bytes: 2 * 16 * 12,
        items: VecDeque::from(vec![Err(StreamError::Timeout), Err(StreamError::Timeout)]),
        repeat_last: None,
        period: Duration::from_millis(30),
    };
    let hub = Arc::new(
        ColorHub::start(
            colour,
            d,
            clock.clone(),
            Duration::from_millis(100),
            Arc::default(),
        )
        .unwrap(),
    );
    let depth = Script {
        bytes: 2 * 16 * 12,
        items: VecDeque::new(),
        repeat_last: Some(wall_z16(&d, 0.5)),
        period: Duration::ZERO,
    };
    let conv = DepthToCloud::new(d, d, Isometry3::identity(), 0.001, [0.1, 3.0]);
    let mut cam = D435Camera::new(depth, hub.clone(), conv, clock.clone(), opts()).unwrap();
    let mut pts = vec![Point3::origin(); 16 * 12];
    assert_eq!(
        cam.capture(clock.now(), &mut pts, &mut []),
        Err(DeviceError::Capture("no recent colour frame"))
    );
    wait_for(|| !hub.io_alive());
    assert_eq!(
        cam.capture(clock.now(), &mut pts, &mut []),
        Err(DeviceError::NotConnected("d435 colour stream"))
    );
    assert_eq!(cam.stats().captures_without_color, 2);
}

#[test]
fn the_colour_stream_feeds_the_aruco_thread() {
    let c = Intrinsics {
        width: 424,
        height: 240,
        fx: 205.0,
        fy: 205.0,
        cx: 212.0,
        cy: 120.0,
        distortion: [0.0; 5],
    };
    let dict = Dictionary::predefined("DICT_4X4_50").unwrap();
    let layout = BoardLayout {
        markers_x: 2,
        markers_y: 1,
        marker_length_m: 0.04,
        separation_m: 0.01,
        first_id: 20,
    };
    let t = Isometry3::from_parts(
        Translation3::new(0.0, 0.01, 0.35),
        UnitQuaternion::from_euler_angles(std::f64::consts::PI + 0.3, -0.2, 0.1),
    );
    let grey = render_board(&dict, &layout, &c, &t, &Scene::default());
    // grey as YUYV: luma = grey, neutral chroma
    let yuyv: Vec<u8> = grey.data.iter().flat_map(|&g| [g, 128]).collect();
    let clock: Arc<dyn Clock> = Arc::new(RealClock::new());
    let stream = Script {
        bytes: yuyv.len(),
        items: VecDeque::new(),
        repeat_last: Some(yuyv),
        period: Duration::from_millis(15),
    };
    let hub = ColorHub::start(
        stream,
        c,
        clock.clone(),
        Duration::from_millis(100),
        Arc::default(),
    )
    .unwrap();
    let cfg = ArucoStreamConfig {
        detector: ArucoDetector::new(dict, DetectorParams::default()),
        boards: vec![(5, layout)],
        max_rms_px: 1.0,
        max_frame_age: Duration::from_millis(500),
        max_consecutive_lost: 0,
        min_period: Duration::ZERO,
    };
    let mut det = ArucoMarkerDetector::start(hub.source(Duration::from_millis(200)), cfg).unwrap();
    let mut out = heapless::Vec::<MarkerDetection, 8>::new();
    wait_for(|| det.detect(clock.now(), &mut out).is_ok() && !out.is_empty());
    assert_eq!(out[0].id, 5);
    let e_mm = (out[0].t_c_m.translation.vector - t.translation.vector).norm() * 1e3;
    assert!(e_mm < 1.0, "{e_mm:.3} mm");
}

/// A colour stream that gives `frames` frames, then panics inside `next` (a driver bug).
struct PanicsAfter {
    bytes: usize,
    frames: usize,
}

impl FrameStream for PanicsAfter {
    fn describe(&self) -> String {
        "panicking colour stream".into()
    }
    fn frame_bytes(&self) -> usize {
        self.bytes
    }
    fn next(&mut self, _timeout: Duration, out: &mut [u8]) -> Result<(), StreamError> {
        std::thread::sleep(Duration::from_millis(10));
        assert!(self.frames > 0, "colour stream test panic (expected)");
        self.frames -= 1;
        out.fill(100);
        Ok(())
    }
}

/// A panic on the colour thread ends the stream as a close does: the ArUco side's source
/// wakes with `Closed` (well before its 10 s timeout) and the camera reports `NotConnected`,
/// not "no recent colour frame" forever.
#[test]
fn a_panicking_colour_thread_reads_as_a_closed_stream() {
    let d = intr(16, 12, 15.0);
    let clock: Arc<dyn Clock> = Arc::new(RealClock::new());
    let hub = Arc::new(
        ColorHub::start(
            PanicsAfter {
                bytes: 2 * 16 * 12,
                frames: 3,
            },
            d,
            clock.clone(),
            Duration::from_millis(100),
            Arc::default(),
        )
        .unwrap(),
    );
    let mut source = hub.source(Duration::from_secs(10));
    let mut grey = hal::aruco::GrayImage::new(16, 12, 0);
    let t0 = Instant::now();
    let mut frames = 0;
    let end = loop {
        match source.next_frame(&mut grey) {
            Ok(_) => frames += 1,
            Err(e) => break e,
        }
    };
    assert!(
        matches!(end, hal::aruco::SourceError::Closed(_)),
        "{end:?} after {frames} frames"
    );
    assert!((1..=3).contains(&frames), "{frames} frames");
    assert!(
        t0.elapsed() < Duration::from_secs(5),
        "woken, not timed out"
    );
    assert!(!hub.io_alive());
    let depth = Script {
        bytes: 2 * 16 * 12,
        items: VecDeque::new(),
        repeat_last: Some(wall_z16(&d, 0.5)),
        period: Duration::ZERO,
    };
    let conv = DepthToCloud::new(d, d, Isometry3::identity(), 0.001, [0.1, 3.0]);
    let mut cam = D435Camera::new(depth, hub.clone(), conv, clock.clone(), opts()).unwrap();
    let mut pts = vec![Point3::origin(); 16 * 12];
    // once its last frame is older than the pairing allows (200 ms)
    std::thread::sleep(Duration::from_millis(250));
    assert_eq!(
        cam.capture(clock.now(), &mut pts, &mut []),
        Err(DeviceError::NotConnected("d435 colour stream"))
    );
}

#[test]
fn a_missing_video_device_is_an_open_error_naming_it() {
    let e = V4l2Stream::open(
        std::path::Path::new("/dev/video-phenobot-absent"),
        *b"Z16 ",
        848,
        480,
        30,
    )
    .err()
    .expect("no such device here");
    match e {
        StreamError::Open(s) => assert!(s.contains("/dev/video-phenobot-absent"), "{s}"),
        other => panic!("{other:?}"),
    }
}
