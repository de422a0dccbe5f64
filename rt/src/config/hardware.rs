//! Hardware endpoints and calibrations: CAN (AgileX V2), TM5-900 Modbus + Listen Node, camera
//! intrinsics and hand-eye `T_F_C` (§3.2, §6.6), and the marker registry (§2, §3.13).

use super::pose::PoseConfig;
use super::validate::Validator;
use serde::{Deserialize, Serialize};
use std::net::SocketAddr;

/// CAN transport to the UGV.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum CanTransportKind {
    /// Kernel SocketCAN interface (`can0`, `vcan0`).
    #[default]
    Socketcan,
    /// Cannelloni CAN-over-UDP (no kernel CAN needed; tunnelling to a remote bus).
    Cannelloni,
}

/// `[can]`: the AgileX protocol V2 link (CAN 2.0B, 500 kbit/s).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CanConfig {
    pub transport: CanTransportKind,
    /// SocketCAN interface name (transport = "socketcan").
    pub iface: String,
    /// Cannelloni local UDP bind address (transport = "cannelloni"; port 0 = ephemeral).
    pub cannelloni_local: SocketAddr,
    /// Cannelloni remote peer address.
    pub cannelloni_remote: SocketAddr,
    /// Expected bus bitrate (documentation + check; set with `ip link`).
    pub bitrate: u32,
    /// 0x111 motion command repeat period (vehicle-side watchdog is 500 ms).
    pub command_period_ms: u32,
    /// Reconnect back-off for the transport (initial, max).
    pub reconnect_backoff_ms: [u32; 2],
}

impl Default for CanConfig {
    fn default() -> Self {
        CanConfig {
            transport: CanTransportKind::Socketcan,
            iface: "can0".into(),
            cannelloni_local: SocketAddr::from(([127, 0, 0, 1], 0)),
            cannelloni_remote: SocketAddr::from(([127, 0, 0, 1], 20000)),
            bitrate: 500_000,
            command_period_ms: 20,
            reconnect_backoff_ms: [100, 2000],
        }
    }
}

/// `[tm]`: TM5-900 Modbus TCP status reader and TMflow Listen Node.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TmConfig {
    /// Modbus TCP server of the controller (port 502).
    pub modbus_addr: SocketAddr,
    pub modbus_unit_id: u8,
    /// Status poll rate (input registers 7001-7036, discrete inputs 7201/7202).
    pub poll_hz: u32,
    /// Listen Node (TCP 5890).
    pub listen_node_addr: SocketAddr,
    pub connect_timeout_ms: u32,
    pub request_timeout_ms: u32,
    /// Reconnect back-off (initial, max), doubling.
    pub reconnect_backoff_ms: [u32; 2],
    /// Listen Node resend attempts for an unacknowledged script (never re-sends a script the
    /// controller acknowledged: no duplicated motion).
    pub listen_retry_max: u32,
}

impl Default for TmConfig {
    fn default() -> Self {
        TmConfig {
            modbus_addr: SocketAddr::from(([192, 168, 10, 2], 502)),
            modbus_unit_id: 1,
            poll_hz: 100,
            listen_node_addr: SocketAddr::from(([192, 168, 10, 2], 5890)),
            connect_timeout_ms: 2000,
            request_timeout_ms: 200,
            reconnect_backoff_ms: [200, 5000],
            listen_retry_max: 2,
        }
    }
}

/// Pinhole intrinsics + Brown–Conrady distortion (§3.1, §6.6).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IntrinsicsConfig {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// (k1, k2, p1, p2, k3)
    pub distortion: [f64; 5],
}

impl Default for IntrinsicsConfig {
    /// The thesis IR-camera calibration (Eq 7.1–7.2) at 1280x720.
    fn default() -> Self {
        IntrinsicsConfig {
            width: 1280,
            height: 720,
            fx: 618.968_284_22,
            fy: 616.903_511_54,
            cx: 665.643_805_79,
            cy: 359.475_441_61,
            distortion: [-3.42e-2, 2.167e-2, -6.86e-5, 7.06e-3, -1.1e-2],
        }
    }
}

impl IntrinsicsConfig {
    pub fn to_hal(&self) -> hal::Intrinsics {
        hal::Intrinsics {
            width: self.width,
            height: self.height,
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
            distortion: self.distortion,
        }
    }
}

/// `[camera]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraConfig {
    pub intrinsics: IntrinsicsConfig,
    /// Hand-eye `T_F_C` (flange -> colour optical frame), §3.2.
    pub t_f_c: PoseConfig,
    /// Factory extrinsic colour -> depth optical frame (§1.4 note); identity if the cloud is
    /// published in the colour frame.
    pub t_ccolor_cdepth: PoseConfig,
    /// Camera frame rate.
    pub fps: u32,
    /// Marker detection rate at the closer view (~3 Hz in the thesis).
    pub detection_hz: f64,
    /// ArUco detection on the colour stream (`hal = "real"`; the simulation reports its boards
    /// through its noise model).
    pub aruco: ArucoConfig,
    /// The RealSense D435's V4L2 streams (`hal = "real"`).
    pub d435: D435Config,
}

/// `[camera.d435]`: the D435 read through Video4Linux2 (`hal::d435`). The colour stream is
/// `[camera] intrinsics` (YUYV at its width x height, `fps`); the depth stream is `Z16` at
/// `depth_intrinsics`' size.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct D435Config {
    /// Depth node (`v4l2-ctl --list-devices`: the D435's `Z16 ` node).
    pub depth_device: std::path::PathBuf,
    /// Colour node (the `YUYV` node).
    pub color_device: std::path::PathBuf,
    /// Depth-stream intrinsics (`rs-enumerate-devices -c`, or the factory calibration).
    pub depth_intrinsics: IntrinsicsConfig,
    /// Metres per depth unit (D435 default 0.001).
    pub depth_scale_m: f64,
    /// Depths kept, m.
    pub depth_range_m: [f64; 2],
    /// Longest wait for a frame.
    pub frame_timeout_ms: u32,
    /// The colour frame paired with a depth frame is at most this much older.
    pub max_color_lag_ms: u32,
}

impl Default for D435Config {
    fn default() -> Self {
        D435Config {
            depth_device: "/dev/video0".into(),
            color_device: "/dev/video4".into(),
            depth_intrinsics: IntrinsicsConfig {
                width: 848,
                height: 480,
                fx: 421.0,
                fy: 421.0,
                cx: 424.0,
                cy: 240.0,
                distortion: [0.0; 5],
            },
            depth_scale_m: 0.001,
            depth_range_m: [0.105, 2.0],
            frame_timeout_ms: 500,
            max_color_lag_ms: 100,
        }
    }
}

impl D435Config {
    pub(crate) fn validate(&self, v: &mut Validator) {
        v.non_empty("depth_device", &self.depth_device.to_string_lossy());
        v.non_empty("color_device", &self.color_device.to_string_lossy());
        if self.depth_device == self.color_device {
            v.fail(
                "color_device",
                self.color_device.display(),
                "must differ from depth_device (the D435 has a node per stream)",
            );
        }
        v.section("depth_intrinsics", |v| {
            validate_intrinsics(&self.depth_intrinsics, v)
        });
        v.positive_f("depth_scale_m", self.depth_scale_m, 0.1);
        v.ordered_pair("depth_range_m", self.depth_range_m);
        v.range_arr("depth_range_m", &self.depth_range_m, 0.0, 20.0);
        v.range("frame_timeout_ms", self.frame_timeout_ms, 1, 60_000);
        v.range("max_color_lag_ms", self.max_color_lag_ms, 1, 60_000);
    }
}

fn validate_intrinsics(k: &IntrinsicsConfig, v: &mut Validator) {
    v.range("width", k.width, 1, 8192);
    v.range("height", k.height, 1, 8192);
    v.positive_f("fx", k.fx, 1e5);
    v.positive_f("fy", k.fy, 1e5);
    v.range_f("cx", k.cx, 0.0, f64::from(k.width));
    v.range_f("cy", k.cy, 0.0, f64::from(k.height));
    v.range_arr("distortion", &k.distortion, -10.0, 10.0);
}

/// `[camera.aruco]`: the real-hardware board detector (`hal::aruco`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ArucoConfig {
    /// OpenCV dictionary the boards were printed from.
    pub dictionary: String,
    /// Adaptive-threshold window sizes, px (odd, 3..=255).
    pub threshold_windows_px: Vec<u32>,
    /// Shortest marker side in the image, px.
    pub min_side_px: f64,
    /// A board pose whose corner reprojection RMS is above this is rejected, px.
    pub max_rms_px: f64,
    /// A newest frame older than this is no detection.
    pub max_frame_age_ms: u32,
}

impl Default for ArucoConfig {
    fn default() -> Self {
        let d = hal::aruco::DetectorParams::default();
        ArucoConfig {
            dictionary: "DICT_4X4_50".into(),
            threshold_windows_px: d.window_px.iter().map(|&w| w as u32).collect(),
            min_side_px: d.min_side_px,
            max_rms_px: 1.0,
            max_frame_age_ms: 500,
        }
    }
}

impl ArucoConfig {
    pub(crate) fn validate(&self, v: &mut Validator) {
        match hal::aruco::Dictionary::predefined(&self.dictionary) {
            Ok(_) => {}
            Err(e) => v.fail(
                "dictionary",
                format!("{:?}", self.dictionary),
                e.to_string(),
            ),
        }
        if self.threshold_windows_px.is_empty()
            || self.threshold_windows_px.len() > 8
            || self
                .threshold_windows_px
                .iter()
                .any(|w| *w < 3 || *w > 255 || w % 2 == 0)
        {
            v.fail(
                "threshold_windows_px",
                format!("{:?}", self.threshold_windows_px),
                "must hold 1..=8 odd window sizes in 3..=255",
            );
        }
        v.range_f("min_side_px", self.min_side_px, 4.0, 2000.0);
        v.positive_f("max_rms_px", self.max_rms_px, 20.0);
        v.range("max_frame_age_ms", self.max_frame_age_ms, 1, 60_000);
    }

    /// The detector for this section (validated first).
    pub fn detector(&self) -> Result<hal::aruco::ArucoDetector, hal::aruco::ArucoError> {
        let dict = hal::aruco::Dictionary::predefined(&self.dictionary)?;
        let params = hal::aruco::DetectorParams {
            window_px: self
                .threshold_windows_px
                .iter()
                .map(|&w| w as usize)
                .collect(),
            min_side_px: self.min_side_px,
            ..Default::default()
        };
        Ok(hal::aruco::ArucoDetector::new(dict, params))
    }
}

impl Default for CameraConfig {
    fn default() -> Self {
        CameraConfig {
            intrinsics: IntrinsicsConfig::default(),
            t_f_c: PoseConfig::from_xyz_rpy_deg([0.0, -0.07, 0.045], [0.0, 0.0, 0.0]),
            t_ccolor_cdepth: PoseConfig::IDENTITY,
            fps: 30,
            detection_hz: 3.0,
            aruco: ArucoConfig::default(),
            d435: D435Config::default(),
        }
    }
}

/// One `[[markers]]` entry of the marker registry: `id -> plant, T_M_P`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MarkerEntry {
    /// ArUco board id.
    pub id: u32,
    /// Plant name used in reports.
    pub plant: String,
    /// `T_M_P`: plant root frame in the board frame (measured by hand), Eq 6.8.
    pub t_m_p: PoseConfig,
    /// `T_M_M'`: board -> gravity-aligned helper frame (identity for a horizontal board).
    #[serde(default)]
    pub t_m_mprime: PoseConfig,
    /// The printed board (`hal::aruco::BoardLayout`: markers_x, markers_y, marker_length_m,
    /// separation_m, first_id; `{M}` at its centre, z out of the face). Needed with
    /// `hal = "real"`, where the pose comes from detecting it; the simulation draws its own.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub board: Option<hal::aruco::BoardLayout>,
}

impl CanConfig {
    pub(crate) fn validate(&self, v: &mut Validator) {
        if self.transport == CanTransportKind::Socketcan {
            v.non_empty("iface", &self.iface);
            if self.iface.len() > 15 {
                v.fail(
                    "iface",
                    format!("{:?}", self.iface),
                    "interface names are at most 15 bytes",
                );
            }
        }
        const RATES: [u32; 8] = [
            10_000, 20_000, 50_000, 125_000, 250_000, 500_000, 800_000, 1_000_000,
        ];
        if !RATES.contains(&self.bitrate) {
            v.fail(
                "bitrate",
                self.bitrate,
                format!("must be one of {RATES:?} (AgileX V2: 500000)"),
            );
        }
        v.range("command_period_ms", self.command_period_ms, 1, 400);
        backoff(v, "reconnect_backoff_ms", self.reconnect_backoff_ms);
    }
}

impl TmConfig {
    pub(crate) fn validate(&self, v: &mut Validator) {
        v.range("poll_hz", self.poll_hz, 1, 1000);
        v.range("connect_timeout_ms", self.connect_timeout_ms, 1, 60_000);
        v.range("request_timeout_ms", self.request_timeout_ms, 1, 60_000);
        backoff(v, "reconnect_backoff_ms", self.reconnect_backoff_ms);
        v.range(
            "listen_retry_max",
            self.listen_retry_max,
            0,
            hal::tm::LISTEN_RETRY_MAX_LIMIT,
        );
    }

    /// The TM5 driver's config for this `[tm]` section (every key the driver has is mapped;
    /// the rest keep the driver defaults). `phenobot` validates `[tm]` first; the driver
    /// validates again when it starts.
    pub fn driver_config(&self) -> hal::tm::Tm5Config {
        hal::tm::Tm5Config {
            modbus_addr: self.modbus_addr.to_string(),
            unit_id: self.modbus_unit_id,
            poll_hz: f64::from(self.poll_hz),
            listen_node_addr: Some(self.listen_node_addr.to_string()),
            connect_timeout_ms: u64::from(self.connect_timeout_ms),
            request_timeout_ms: u64::from(self.request_timeout_ms),
            reconnect_min_ms: u64::from(self.reconnect_backoff_ms[0]),
            reconnect_max_ms: u64::from(self.reconnect_backoff_ms[1]),
            listen_retry_max: self.listen_retry_max,
            ..Default::default()
        }
    }
}

impl CameraConfig {
    pub(crate) fn validate(&self, v: &mut Validator) {
        v.section("intrinsics", |v| validate_intrinsics(&self.intrinsics, v));
        self.t_f_c.validate(v, "t_f_c");
        self.t_ccolor_cdepth.validate(v, "t_ccolor_cdepth");
        v.range("fps", self.fps, 1, 300);
        v.positive_f("detection_hz", self.detection_hz, 300.0);
        v.section("aruco", |v| self.aruco.validate(v));
        v.section("d435", |v| self.d435.validate(v));
    }
}

fn backoff(v: &mut Validator, field: &str, b: [u32; 2]) {
    if b[0] == 0 || b[0] > b[1] || b[1] > 600_000 {
        v.fail(
            field,
            format!("[{}, {}]", b[0], b[1]),
            "must be [initial, max] with 0 < initial <= max <= 600000",
        );
    }
}

pub(crate) fn validate_markers(markers: &[MarkerEntry], v: &mut Validator) {
    for (i, m) in markers.iter().enumerate() {
        v.section(&format!("markers[{i}]"), |v| {
            v.range("id", m.id, 0, 999);
            v.non_empty("plant", &m.plant);
            if markers[..i].iter().any(|o| o.id == m.id) {
                v.fail("id", m.id, "marker ids must be unique");
            }
            if markers[..i].iter().any(|o| o.plant == m.plant) {
                v.fail(
                    "plant",
                    format!("{:?}", m.plant),
                    "plant names must be unique",
                );
            }
            m.t_m_p.validate(v, "t_m_p");
            m.t_m_mprime.validate(v, "t_m_mprime");
            if let Some(b) = &m.board {
                v.section("board", |v| {
                    v.range("markers_x", b.markers_x, 1, 50);
                    v.range("markers_y", b.markers_y, 1, 50);
                    v.range_f("marker_length_m", b.marker_length_m, 0.005, 1.0);
                    v.range_f("separation_m", b.separation_m, 0.0, 1.0);
                    v.range("first_id", b.first_id, 0, 999);
                });
                let overlap = markers[..i].iter().filter_map(|o| o.board).any(|o| {
                    let end = |l: &hal::aruco::BoardLayout| u64::from(l.first_id) + u64::from(l.count());
                    u64::from(b.first_id) < end(&o) && u64::from(o.first_id) < end(b)
                });
                if overlap {
                    v.fail(
                        "board.first_id",
                        b.first_id,
                        "the marker ids of two boards must not overlap (a marker must name one board)",
                    );
                }
            }
        });
    }
}

/// With `hal = "real"`: every registry entry has its printed board, whose marker ids exist in
/// `[camera.aruco] dictionary`.
pub(crate) fn validate_real_boards(
    markers: &[MarkerEntry],
    aruco: &ArucoConfig,
    v: &mut Validator,
) {
    let size = hal::aruco::Dictionary::predefined(&aruco.dictionary)
        .map(|d| d.codes.len() as u32)
        .ok();
    for (i, m) in markers.iter().enumerate() {
        v.section(&format!("markers[{i}]"), |v| match (&m.board, size) {
            (None, _) => v.fail(
                "board",
                "(none)",
                "hal = \"real\" needs the printed board of every marker (board = { markers_x, markers_y, marker_length_m, separation_m, first_id })",
            ),
            (Some(b), Some(n)) if u64::from(b.first_id) + u64::from(b.count()) > u64::from(n) => v.fail(
                "board.first_id",
                b.first_id,
                format!(
                    "ids {}..{} do not all exist in {} ({n} markers)",
                    b.first_id,
                    u64::from(b.first_id) + u64::from(b.count()),
                    aruco.dictionary
                ),
            ),
            _ => {}
        });
    }
}
