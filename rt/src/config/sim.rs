//! `[sim]`: the simulated greenhouse row (hal::sim). Own section until the sim helper's
//! `hal::sim::SimConfig` lands; then this embeds / converts to it.

use super::validate::Validator;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    /// World seed (plants, noise). `phenobot run --seed` overrides it.
    pub seed: u64,
    /// Plants in the row. `phenobot run --plants` overrides it.
    pub plants: u32,
    /// Slot spacing along the row.
    pub plant_spacing_m: f64,
    /// Plant heights are drawn from this range.
    pub plant_height_m: [f64; 2],
    /// Give plants leaves in front of the stem (the Stage-2 case); `false` = none in front.
    pub occluding_leaves: bool,
    /// Simulated camera resolution (D435 depth mode).
    pub camera_width: u32,
    pub camera_height: u32,
    /// Depth noise scale of the stereo model (1 = D435-like).
    pub depth_noise_scale: f64,
    /// Marker pose noise scale (1 = Table 7.7-like far/close std).
    pub marker_noise_scale: f64,
    /// Probability that a capture returns an empty frame (fault injection, 0 = never).
    pub empty_frame_prob: f64,
    /// How the mission sees the simulated world (see [`SimCameraStream`]).
    pub camera_stream: SimCameraStream,
}

/// The camera and marker detector the mission gets in front of the simulated world.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum SimCameraStream {
    /// The simulated depth camera's clouds and the simulated detector's board poses (its noise
    /// model, Table 7.7), straight into the mission.
    #[default]
    Model,
    /// `hal = "loopback"` only: the D435's colour (YUYV) and depth (Z16) frames rendered from
    /// the world at the mock peers' pose (`hil_tests::sim_d435`) and read by the `hal = "real"`
    /// camera path — `hal::d435` conversion and colour thread, the ArUco thread decoding the
    /// boards from the pixels. The config's `[camera]` intrinsics, `t_ccolor_cdepth`,
    /// `[camera.d435]` streams and `[camera.aruco] dictionary` are replaced by the simulated
    /// camera's; the rest of `[camera.aruco]` / `[camera.d435]` applies.
    D435Frames,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            seed: 1,
            plants: 8,
            plant_spacing_m: 0.5,
            plant_height_m: [0.55, 0.75],
            occluding_leaves: true,
            camera_width: 424,
            camera_height: 240,
            depth_noise_scale: 1.0,
            marker_noise_scale: 1.0,
            empty_frame_prob: 0.0,
            camera_stream: SimCameraStream::Model,
        }
    }
}

impl SimConfig {
    pub(crate) fn validate(&self, v: &mut Validator) {
        v.range("plants", self.plants, 1, 1000);
        v.positive_f("plant_spacing_m", self.plant_spacing_m, 10.0);
        v.range_arr("plant_height_m", &self.plant_height_m, 0.05, 3.0);
        if self.plant_height_m[0] > self.plant_height_m[1] {
            v.fail(
                "plant_height_m",
                format!("[{}, {}]", self.plant_height_m[0], self.plant_height_m[1]),
                "must be [low, high] with low <= high",
            );
        }
        v.range("camera_width", self.camera_width, 16, 1920);
        v.range("camera_height", self.camera_height, 16, 1080);
        v.range_f("depth_noise_scale", self.depth_noise_scale, 0.0, 100.0);
        v.range_f("marker_noise_scale", self.marker_noise_scale, 0.0, 100.0);
        v.range_f("empty_frame_prob", self.empty_frame_prob, 0.0, 1.0);
    }
}
