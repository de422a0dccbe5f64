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
}

impl Default for CameraConfig {
    fn default() -> Self {
        CameraConfig {
            intrinsics: IntrinsicsConfig::default(),
            t_f_c: PoseConfig::from_xyz_rpy_deg([0.0, -0.07, 0.045], [0.0, 0.0, 0.0]),
            t_ccolor_cdepth: PoseConfig::IDENTITY,
            fps: 30,
            detection_hz: 3.0,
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
        v.section("intrinsics", |v| {
            let k = &self.intrinsics;
            v.range("width", k.width, 1, 8192);
            v.range("height", k.height, 1, 8192);
            v.positive_f("fx", k.fx, 1e5);
            v.positive_f("fy", k.fy, 1e5);
            v.range_f("cx", k.cx, 0.0, f64::from(k.width));
            v.range_f("cy", k.cy, 0.0, f64::from(k.height));
            v.range_arr("distortion", &k.distortion, -10.0, 10.0);
        });
        self.t_f_c.validate(v, "t_f_c");
        self.t_ccolor_cdepth.validate(v, "t_ccolor_cdepth");
        v.range("fps", self.fps, 1, 300);
        v.positive_f("detection_hz", self.detection_hz, 300.0);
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
        });
    }
}
