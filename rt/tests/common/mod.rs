//! Shared helpers of the rt integration tests: a small, fast simulated-row config.

#![allow(dead_code)]

use rt::config::Config;
use rt::run::{run, RtHook, RunRequest, RunResult};
use std::path::PathBuf;

/// A fast test row: `plants` plants, low camera resolution, virtual clock
/// (`Config::small_test_row`; its poses and keep-out boxes are the config defaults).
pub fn test_config(plants: u32, seed: u64) -> Config {
    Config::small_test_row(plants, seed)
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
