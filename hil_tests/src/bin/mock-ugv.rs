//! `mock-ugv`: run the mock AgileX-V2 UGV peer over cannelloni UDP on 127.0.0.1 (or on a
//! SocketCAN interface such as `vcan0` when present).
//!
//! `mock-ugv [--config mock_ugv.toml] [--faults plan.toml] [--bind 127.0.0.1:20000]
//!           [--peer 127.0.0.1:20001] [--socketcan vcan0] [--duration-s 60]`

use clap::Parser;
use hil_tests::{FaultPlan, MockError, MockUgv, MockUgvConfig};
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Parser, Debug)]
#[command(
    about = "Mock AgileX protocol-V2 UGV peer over cannelloni UDP or SocketCAN (loopback only)"
)]
struct Args {
    /// TOML file with a `MockUgvConfig` (all keys optional).
    #[arg(long)]
    config: Option<PathBuf>,
    /// TOML fault plan (`[[event]]` tables).
    #[arg(long)]
    faults: Option<PathBuf>,
    /// cannelloni UDP bind address (overrides the config).
    #[arg(long)]
    bind: Option<std::net::SocketAddr>,
    /// Send feedback here (default: to the sender of the newest datagram).
    #[arg(long)]
    peer: Option<std::net::SocketAddr>,
    /// Use this SocketCAN interface instead of UDP (skipped with a message when absent).
    #[arg(long)]
    socketcan: Option<String>,
    /// Exit after this many seconds (default: run until killed).
    #[arg(long)]
    duration_s: Option<f64>,
}

fn main() {
    let a = Args::parse();
    let mut cfg = match &a.config {
        Some(p) => match std::fs::read_to_string(p)
            .map_err(|e| e.to_string())
            .and_then(|t| toml::from_str::<MockUgvConfig>(&t).map_err(|e| e.to_string()))
        {
            Ok(c) => c,
            Err(e) => {
                eprintln!("mock-ugv: config {}: {e}", p.display());
                std::process::exit(2);
            }
        },
        None => MockUgvConfig::default(),
    };
    if let Some(b) = a.bind {
        cfg.bind_addr = b;
    }
    if a.peer.is_some() {
        cfg.peer_addr = a.peer;
    }
    if a.socketcan.is_some() {
        cfg.socketcan_iface = a.socketcan.clone();
    }
    let plan = match &a.faults {
        Some(p) => match FaultPlan::load(p) {
            Ok(p) => p,
            Err(e) => {
                eprintln!("mock-ugv: {e}");
                std::process::exit(2);
            }
        },
        None => FaultPlan::none(),
    };
    let iface = cfg.socketcan_iface.clone();
    let h = match MockUgv::spawn(cfg, plan) {
        Ok(h) => h,
        Err(MockError::Config(e)) if iface.is_some() => {
            eprintln!("mock-ugv: SKIP: {e} (no SocketCAN on this machine; use the cannelloni UDP transport)");
            return;
        }
        Err(e) => {
            eprintln!("mock-ugv: {e}");
            std::process::exit(1);
        }
    };
    match (h.addr, &iface) {
        (Some(a), _) => println!("mock-ugv: cannelloni udp {a}"),
        (None, Some(i)) => println!("mock-ugv: socketcan {i}"),
        (None, None) => {}
    }
    let t0 = Instant::now();
    let end = a
        .duration_s
        .map(|s| t0 + Duration::from_secs_f64(s.max(0.0)));
    let mut last_report = t0;
    loop {
        std::thread::sleep(Duration::from_millis(100));
        let now = Instant::now();
        if now - last_report >= Duration::from_secs(5) {
            last_report = now;
            let s = h.snapshot();
            println!(
                "mock-ugv: t={:.1}s state={:?} mode={} cmds={} fb_tx={} x={:.3} m v={:.3} m/s",
                (now - t0).as_secs_f64(),
                s.vehicle_state,
                s.control_mode,
                h.stats.motion_cmds.get(),
                h.stats.feedback_datagrams_tx.get(),
                s.drive.x_m,
                s.drive.linear_mps
            );
        }
        if end.is_some_and(|e| now >= e) {
            break;
        }
    }
    h.shutdown();
}
