//! Shared helpers of the rt integration tests: a small, fast simulated-row config.

#![allow(dead_code)]

use rt::config::Config;
use rt::run::{run, RtHook, RunRequest, RunResult};
use std::path::PathBuf;

/// A fast test row: `plants` plants, low camera resolution, virtual clock.
pub fn test_config(plants: u32, seed: u64) -> Config {
    let mut c = Config::default();
    c.sim.seed = seed;
    c.sim.plants = plants;
    c.mission.max_plants = plants;
    c.sim.camera_width = 212;
    c.sim.camera_height = 120;
    c.pools.frame_capacity_points = 212 * 120;
    c.pools.cloud_frames = 3;
    c.executor.rt.sched_fifo = false;
    c.executor.rt.mlockall = false;
    c.mission.write_clouds = false;
    c.output.run_subdir = false;
    // Search/travel pose looking ahead-down at the row (markers are seen while driving).
    c.safety.travel_pose_deg = [45.0, -30.0, 135.0, -45.0, 90.0, 0.0];
    // The sim arm base sits 0.18 m above the foam: a steeper wrist for the sweep, and the UGV
    // body box below the foam level of the simulated rig.
    c.localization.q_init_deg = [-90.0, -30.0, 135.0, -45.0, 90.0, 0.0];
    if let Some(b) = c.safety.keep_out.iter_mut().find(|b| b.name == "ugv_body") {
        b.max_m[2] = -0.25;
    }
    c
}

/// A fresh output folder under the target dir.
pub fn out_dir(name: &str) -> PathBuf {
    // Set by cargo at compile time for integration tests (`<target>/tmp`).
    let base = option_env!("CARGO_TARGET_TMPDIR")
        .map(PathBuf::from)
        .unwrap_or_else(std::env::temp_dir);
    let d = base.join(format!("rt-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Runs a mission, collecting console lines.
pub fn run_quiet(cfg: Config, dir: PathBuf, hook: Option<RtHook>) -> RunResult {
    let mut req = RunRequest::new(cfg, dir);
    req.rt_hook = hook;
    run(req, Box::new(|l: &str| eprintln!("{l}"))).expect("mission runs")
}
