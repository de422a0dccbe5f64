//! `phenotool ugv`: UGV field diagnostics over CAN (issue 4), using the same transports, codec
//! and link as the controller (`hal::ugv`).

use anyhow::{bail, Context};
use hal::ugv::agilex::{self, AgxMessage};
use hal::ugv::{open_bus, UgvLink, UgvLinkConfig};
use hal::{RealClock, Ugv, UgvCommand};
use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Hard bounds for hand-driven motion.
const MAX_DURATION_S: f64 = 10.0;
const MAX_LINEAR_MPS: f64 = 1.0;
const MAX_ANGULAR_RADPS: f64 = 1.0;

#[derive(clap::Subcommand)]
pub enum UgvCmd {
    /// Decode and print every UGV frame on the bus with its age since the previous one.
    /// Passive: sends nothing.
    Monitor {
        /// socketcan:IFACE | cannelloni:LOCAL_PORT:REMOTE_ADDR
        #[arg(long)]
        bus: String,
        /// Stop after this many seconds (default: run until Ctrl-C).
        #[arg(long)]
        duration_s: Option<f64>,
        /// Print only a per-id summary once a second.
        #[arg(long)]
        summary: bool,
    },
    /// Send one typed command through the UGV link.
    Send {
        #[arg(long)]
        bus: String,
        #[command(subcommand)]
        what: SendWhat,
    },
}

#[derive(clap::Subcommand)]
pub enum SendWhat {
    /// 0x421 control mode: CAN command mode (default) or standby.
    Mode {
        #[arg(long)]
        standby: bool,
    },
    /// Zero motion (0x111 all zero, a few frames).
    Stop,
    /// 0x441: clear all errors.
    ClearErrors,
    /// 0x111 motion at 20 ms for a bounded duration (<= 10 s), then stop.
    Motion {
        #[arg(long, allow_hyphen_values = true)]
        linear_mps: f64,
        #[arg(long, allow_hyphen_values = true, default_value_t = 0.0)]
        angular_radps: f64,
        #[arg(long)]
        duration_s: f64,
    },
}

fn describe(m: &AgxMessage) -> String {
    match m {
        AgxMessage::SystemState(s) => format!(
            "0x211 system  state={:?} mode={} battery={:.1}V errors={:#06x} rc={}",
            s.vehicle_state,
            s.control_mode,
            s.battery_v(),
            s.error_bits,
            s.rolling_count
        ),
        AgxMessage::MotionState(m) => format!(
            "0x221 motion  linear={:.3}m/s angular={:.3}rad/s lateral={}mm/s steer={}mrad",
            m.linear_mps(),
            m.angular_radps(),
            m.lateral_mm_s,
            m.steering_mrad
        ),
        AgxMessage::Odometry(o) => {
            format!("0x311 odom    left={}mm right={}mm", o.left_mm, o.right_mm)
        }
        AgxMessage::MotionCommand(m) => format!(
            "0x111 cmd     linear={:.3}m/s angular={:.3}rad/s",
            m.linear_mps(),
            m.angular_radps()
        ),
        AgxMessage::ModeCommand(b) => format!("0x421 mode    {b:#04x}"),
        AgxMessage::ClearErrors(b) => format!("0x441 clear   {b:#04x}"),
    }
}

/// `println!` that ends the monitor quietly when stdout is closed (e.g. piped into `head`).
macro_rules! out {
    ($($t:tt)*) => {{
        use std::io::Write;
        if writeln!(std::io::stdout().lock(), $($t)*).is_err() {
            return Ok(());
        }
    }};
}

fn monitor(bus: &str, duration_s: Option<f64>, summary: bool) -> anyhow::Result<()> {
    let mut t = open_bus(bus).with_context(|| format!("opening {bus}"))?;
    out!("monitoring {}", t.describe());
    let t0 = Instant::now();
    let end = duration_s.map(|d| t0 + Duration::from_secs_f64(d.max(0.0)));
    let mut last_seen: BTreeMap<u32, Instant> = BTreeMap::new();
    let mut counts: BTreeMap<u32, u64> = BTreeMap::new();
    let mut rejected = 0u64;
    let mut next_summary = t0 + Duration::from_secs(1);
    let mut last_rc: Option<u8> = None;
    loop {
        if end.is_some_and(|e| Instant::now() >= e) {
            break;
        }
        match t.recv(Duration::from_millis(100)) {
            Ok(Some(f)) => {
                let now = Instant::now();
                let age = last_seen
                    .insert(f.id, now)
                    .map(|p| format!("{:>7.1} ms", (now - p).as_secs_f64() * 1e3))
                    .unwrap_or_else(|| "  first   ".into());
                *counts.entry(f.id).or_default() += 1;
                let text = match AgxMessage::decode(&f) {
                    Ok(m) => {
                        if let AgxMessage::SystemState(s) = &m {
                            if let Some(p) = last_rc {
                                if s.rolling_count != p.wrapping_add(1) {
                                    out!("  ! rolling count gap {p} -> {}", s.rolling_count);
                                }
                            }
                            last_rc = Some(s.rolling_count);
                        }
                        describe(&m)
                    }
                    Err(e) => {
                        rejected += 1;
                        format!("{:#05x} REJECTED {e} data={:02x?}", f.id, f.payload())
                    }
                };
                if !summary {
                    out!("{:>9.3}s  {age}  {text}", (now - t0).as_secs_f64());
                }
            }
            Ok(None) => {}
            Err(e) => {
                rejected += 1;
                out!("  ! transport: {e}");
            }
        }
        if Instant::now() >= next_summary {
            next_summary += Duration::from_secs(1);
            if summary {
                let now = Instant::now();
                let parts: Vec<String> = counts
                    .iter()
                    .map(|(id, n)| {
                        let age = last_seen[id].elapsed().as_secs_f64() * 1e3;
                        format!("{id:#05x}: n={n} age={age:.0}ms")
                    })
                    .collect();
                out!(
                    "{:>7.1}s  {}  rejected={rejected}",
                    (now - t0).as_secs_f64(),
                    parts.join("  ")
                );
            }
        }
    }
    out!("frames per id: {counts:x?}, rejected {rejected}");
    Ok(())
}

fn send(bus: &str, what: SendWhat) -> anyhow::Result<()> {
    let transport = open_bus(bus).with_context(|| format!("opening {bus}"))?;
    let cfg = UgvLinkConfig {
        enable_can_on_start: false,
        ..Default::default()
    };
    let mut link = UgvLink::start(transport, cfg, Arc::new(RealClock::new()))?;
    println!("link {}", link.describe());
    let cmd_err = |e: hal::traits::DeviceError| anyhow::anyhow!("command refused: {e}");
    match what {
        SendWhat::Mode { standby } => {
            if standby {
                // The link only speaks the typed commands; standby goes out as a raw frame.
                drop(link);
                let mut t = open_bus(bus)?;
                t.send(&AgxMessage::ModeCommand(agilex::MODE_STANDBY).encode())?;
                println!("sent 0x421 standby");
                return Ok(());
            }
            link.command(UgvCommand::EnableCanControl)
                .map_err(cmd_err)?;
        }
        SendWhat::Stop => link.command(UgvCommand::Stop).map_err(cmd_err)?,
        SendWhat::ClearErrors => link.command(UgvCommand::ClearErrors).map_err(cmd_err)?,
        SendWhat::Motion {
            linear_mps,
            angular_radps,
            duration_s,
        } => {
            if !(duration_s > 0.0 && duration_s <= MAX_DURATION_S) {
                bail!("duration_s must be in (0, {MAX_DURATION_S}]");
            }
            if !(linear_mps.abs() <= MAX_LINEAR_MPS && angular_radps.abs() <= MAX_ANGULAR_RADPS) {
                bail!(
                    "|linear| <= {MAX_LINEAR_MPS} m/s and |angular| <= {MAX_ANGULAR_RADPS} rad/s"
                );
            }
            let end = Instant::now() + Duration::from_secs_f64(duration_s);
            while Instant::now() < end {
                link.command(UgvCommand::Motion {
                    linear_mps,
                    angular_radps,
                })
                .map_err(cmd_err)?;
                std::thread::sleep(Duration::from_millis(50));
            }
            link.command(UgvCommand::Stop).map_err(cmd_err)?;
        }
    }
    // Let the link send (stop frames take 3 x 20 ms) and collect some feedback.
    std::thread::sleep(Duration::from_millis(150));
    if let Some(fb) = link.feedback() {
        println!("feedback {fb:?}");
    } else {
        println!("no feedback received");
    }
    link.shutdown();
    println!("stats {}", serde_json::to_string(&link.stats())?);
    Ok(())
}

pub fn run(cmd: UgvCmd) -> anyhow::Result<()> {
    match cmd {
        UgvCmd::Monitor {
            bus,
            duration_s,
            summary,
        } => monitor(&bus, duration_s, summary),
        UgvCmd::Send { bus, what } => send(&bus, what),
    }
}
