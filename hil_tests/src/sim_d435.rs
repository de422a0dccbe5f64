//! The D435's two V4L2 streams as the robot's computer would receive them — colour `YUYV` and
//! depth `Z16` frames — rendered from the simulated greenhouse at the pose the mock peers hold
//! (`SimShared`: the joints the mock TM5-900 moved to, the UGV pose the mock UGV drove to).
//! Fed to `hal::d435` (the production depth-to-cloud conversion and colour thread) and, through
//! it, to the production ArUco thread, they let the `hal = "real"` rig walk a simulated row
//! with nothing simulated above the byte level of the camera: the boards are decoded from the
//! rendered pixels (the world draws them as `DICT_4X4_50` markers), not reported by the
//! simulated detector's noise model.
//!
//! The depth stream renders at the simulated camera's resolution and intrinsics
//! (`hal::sim::d435_intrinsics`, no distortion), the colour stream at [`COLOUR_SCALE`] times
//! that ([`colour_camera`]; the D435's colour sensor out-resolves its depth one too, and
//! ArUco poses of a single marker need the pixels), from the same optical centre: the rt
//! config's intrinsics must be those, with `T_Ccolor_Cdepth` = identity and `depth_scale_m` =
//! 0.001 (`rt::loopback_rig::d435_frames_camera` sets them).

use hal::d435::convert::rgb_to_yuyv;
use hal::d435::{FrameStream, StreamError};
use hal::sim::{CameraMount, SimDepthCamera, SimShared, SimWorld};
use nalgebra::Point3;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Which of the D435's streams.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SimStreamKind {
    /// `YUYV`, every pixel lit (no depth dropouts), background grey where nothing is in range,
    /// with sensor noise (each channel +-[`COLOUR_NOISE_LEVELS`], uniform) so that consecutive
    /// frames of a still scene differ as a real sensor's do.
    Colour,
    /// `Z16` in millimetres: the simulated depth sensor's returns (noise, dropouts), 0 = none.
    Depth,
}

/// One simulated D435 stream: frames at `fps`, each rendered at the pose of that moment.
pub struct SimD435Stream {
    kind: SimStreamKind,
    cam: SimDepthCamera,
    shared: Arc<SimShared>,
    period: Duration,
    next_due: Option<Instant>,
    width: usize,
    height: usize,
    points: Vec<Point3<f32>>,
    rgb: Vec<[u8; 3]>,
    noise_state: u64,
    /// Frames delivered.
    pub frames: u64,
}

/// Colour resolution / depth resolution of the simulated D435.
pub const COLOUR_SCALE: u32 = 2;

/// The simulated colour camera of a depth camera config: [`COLOUR_SCALE`] times its size (same
/// field of view and optical centre).
pub fn colour_camera(depth: &hal::sim::CameraConfig) -> hal::sim::CameraConfig {
    let mut c = depth.clone();
    c.width = depth.width * COLOUR_SCALE;
    c.height = depth.height * COLOUR_SCALE;
    c
}

/// Grey of colour pixels that see nothing in range (the greenhouse behind the row).
pub const BACKGROUND_RGB: [u8; 3] = [96, 100, 104];

/// Half-width of the colour stream's uniform per-channel noise, grey levels (std ~1.7).
pub const COLOUR_NOISE_LEVELS: i32 = 3;

impl SimD435Stream {
    /// A stream of `kind` from `world` through `mount` (the true hand-eye and kinematics) at
    /// the pose in `shared`, with the simulated depth camera's settings `cam_cfg` (the colour
    /// stream renders at [`colour_camera`] of it); `seed` drives the noise.
    pub fn new(
        kind: SimStreamKind,
        world: Arc<SimWorld>,
        shared: Arc<SimShared>,
        mount: CameraMount,
        cam_cfg: &hal::sim::CameraConfig,
        fps: u32,
        seed: u64,
    ) -> SimD435Stream {
        let cam_cfg = match kind {
            SimStreamKind::Colour => colour_camera(cam_cfg),
            SimStreamKind::Depth => cam_cfg.clone(),
        };
        let cam_cfg = &cam_cfg;
        let cam = SimDepthCamera::new(world, shared.clone(), mount, cam_cfg, seed);
        let (width, height) = (cam_cfg.width as usize, cam_cfg.height as usize);
        SimD435Stream {
            kind,
            cam,
            shared,
            period: Duration::from_secs_f64(1.0 / f64::from(fps.max(1))),
            next_due: None,
            width,
            height,
            points: vec![Point3::origin(); width * height],
            rgb: vec![[0; 3]; width * height],
            noise_state: seed ^ 0x9E37_79B9_7F4A_7C15,
            frames: 0,
        }
    }
}

impl FrameStream for SimD435Stream {
    fn describe(&self) -> String {
        let f = match self.kind {
            SimStreamKind::Colour => "YUYV",
            SimStreamKind::Depth => "Z16",
        };
        format!("simulated D435 {f} {}x{}", self.width, self.height)
    }

    fn frame_bytes(&self) -> usize {
        2 * self.width * self.height
    }

    /// Waits for the stream's next frame time (as a camera does; `Timeout` when that is more
    /// than `timeout` away), then renders the world at the pose of that moment.
    fn next(&mut self, timeout: Duration, out: &mut [u8]) -> Result<(), StreamError> {
        if out.len() != self.frame_bytes() {
            return Err(StreamError::Corrupt);
        }
        let now = Instant::now();
        let due = self.next_due.unwrap_or(now);
        if due > now {
            if due - now > timeout {
                std::thread::sleep(timeout);
                return Err(StreamError::Timeout);
            }
            std::thread::sleep(due - now);
        }
        // a late reader drops the frames it missed (the camera does not queue them up)
        let mut next = due + self.period;
        let after = Instant::now();
        while next <= after {
            next += self.period;
        }
        self.next_due = Some(next);
        let t_g_c = self
            .cam
            .mount()
            .t_g_c_true(&self.shared.t_g_u(), &self.shared.q_rad.read());
        let failed = |e: hal::traits::DeviceError| StreamError::Closed(e.to_string());
        match self.kind {
            SimStreamKind::Colour => {
                self.cam
                    .render_color_from(&t_g_c, &mut self.rgb, BACKGROUND_RGB)
                    .map_err(failed)?;
                let span = 2 * COLOUR_NOISE_LEVELS as u64 + 1;
                for px in self.rgb.iter_mut() {
                    for c in px.iter_mut() {
                        let d =
                            (splitmix(&mut self.noise_state) % span) as i32 - COLOUR_NOISE_LEVELS;
                        *c = (*c as i32 + d).clamp(0, 255) as u8;
                    }
                }
                rgb_to_yuyv(&self.rgb, out);
            }
            SimStreamKind::Depth => {
                let n = self
                    .cam
                    .render_from(&t_g_c, &mut self.points, &mut [])
                    .map_err(failed)?;
                out.fill(0);
                for (p, t) in self.points[..n].iter().zip(self.cam.last_truth()) {
                    let mm = (p.z * 1000.0).round().clamp(0.0, f32::from(u16::MAX)) as u16;
                    let i = 2 * t.pixel as usize;
                    out[i..i + 2].copy_from_slice(&mm.to_le_bytes());
                }
            }
        }
        self.frames += 1;
        Ok(())
    }
}

/// SplitMix64 step (the colour noise: deterministic per stream seed, no dependency).
fn splitmix(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}
