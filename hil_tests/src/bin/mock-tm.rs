//! `mock-tm`: run the mock TM5-900 peer (Modbus TCP + Listen Node) on 127.0.0.1.
//!
//! `mock-tm [--config mock_tm.toml] [--faults plan.toml] [--modbus 127.0.0.1:5020]
//!          [--listen 127.0.0.1:5890] [--duration-s 60]`

use clap::Parser;
use hil_tests::{FaultPlan, MockTm, MockTmConfig};
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Parser, Debug)]
#[command(about = "Mock TM5-900 peer: Modbus TCP status server + Listen Node (loopback only)")]
struct Args {
    /// TOML file with a `MockTmConfig` (all keys optional).
    #[arg(long)]
    config: Option<PathBuf>,
    /// TOML fault plan (`[[event]]` tables).
    #[arg(long)]
    faults: Option<PathBuf>,
    /// Modbus TCP bind address (overrides the config).
    #[arg(long)]
    modbus: Option<std::net::SocketAddr>,
    /// Listen Node bind address (overrides the config).
    #[arg(long)]
    listen: Option<std::net::SocketAddr>,
    /// Exit after this many seconds (default: run until killed).
    #[arg(long)]
    duration_s: Option<f64>,
}

fn main() {
    let a = Args::parse();
    let mut cfg = match &a.config {
        Some(p) => match std::fs::read_to_string(p)
            .map_err(|e| e.to_string())
            .and_then(|t| toml::from_str::<MockTmConfig>(&t).map_err(|e| e.to_string()))
        {
            Ok(c) => c,
            Err(e) => {
                eprintln!("mock-tm: config {}: {e}", p.display());
                std::process::exit(2);
            }
        },
        None => MockTmConfig::default(),
    };
    if let Some(m) = a.modbus {
        cfg.modbus_addr = m;
    }
    if let Some(l) = a.listen {
        cfg.listen_addr = l;
    }
    let plan = match &a.faults {
        Some(p) => match FaultPlan::load(p) {
            Ok(p) => p,
            Err(e) => {
                eprintln!("mock-tm: {e}");
                std::process::exit(2);
            }
        },
        None => FaultPlan::none(),
    };
    let h = match MockTm::spawn(cfg, plan) {
        Ok(h) => h,
        Err(e) => {
            eprintln!("mock-tm: {e}");
            std::process::exit(1);
        }
    };
    println!(
        "mock-tm: modbus {} listen-node {}",
        h.modbus_addr, h.listen_addr
    );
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
            let q = h.joints_rad().map(f64::to_degrees);
            println!(
                "mock-tm: t={:.1}s modbus_req={} scripts_ok={} cperr={} tag={} q_deg={:.1?}",
                (now - t0).as_secs_f64(),
                h.stats.modbus_requests.get(),
                h.stats.ln_scripts_ok.get(),
                h.stats.ln_cperr_replies.get(),
                h.completed_tag(),
                q
            );
        }
        if end.is_some_and(|e| now >= e) {
            break;
        }
    }
    println!(
        "mock-tm: done; {} motions, {} scripts",
        h.motions().len(),
        h.scripts().len()
    );
    h.shutdown();
}
