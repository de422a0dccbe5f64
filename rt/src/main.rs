//! `phenobot`: the control process (issue 6). `phenobot run` walks a (simulated) row and
//! phenotypes every plant; see `--help`.

use clap::{Parser, Subcommand};
use rt::config::{self, ClockKind};
use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "phenobot",
    version,
    about = "Robotic visual-feedback phenotyping controller"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Run a mission (default: config/default.toml, a simulated row on the virtual clock).
    Run {
        #[arg(long)]
        config: Option<PathBuf>,
        /// Run folder (default: `output.dir/<run name>`).
        #[arg(long)]
        out: Option<PathBuf>,
        #[arg(long)]
        seed: Option<u64>,
        #[arg(long)]
        plants: Option<u32>,
        #[arg(long, value_parser = ["virtual", "real"])]
        clock: Option<String>,
    },
    /// Validate a config file: every violation as `key = value: rule`.
    CheckConfig { file: PathBuf },
    /// Rebuild a run's report from its flight log; for a simulated virtual-clock run also re-run
    /// the mission from the logged config and check every plant result is reproduced.
    Replay {
        log: PathBuf,
        /// Where the rebuilt report goes (default: `<log folder>/replay`).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Only rebuild the report, do not re-run the mission.
        #[arg(long)]
        no_rerun: bool,
    },
    /// Calibration tools.
    Calibrate {
        #[command(subcommand)]
        what: CalibrateCmd,
    },
}

#[derive(Subcommand)]
enum CalibrateCmd {
    /// Solve T_F_C from recorded (flange pose, board pose) pairs (ALGORITHMS.md §3.2).
    HandEye { samples: PathBuf },
}

fn default_config_path() -> PathBuf {
    let local = PathBuf::from("config/default.toml");
    if local.exists() {
        return local;
    }
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/default.toml"
    ))
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.cmd {
        Cmd::Run {
            config,
            out,
            seed,
            plants,
            clock,
        } => cmd_run(config, out, seed, plants, clock),
        Cmd::CheckConfig { file } => match config::check_config(&file) {
            Ok(summary) => {
                println!("{summary}");
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("{e}");
                ExitCode::from(2)
            }
        },
        Cmd::Replay { log, out, no_rerun } => cmd_replay(log, out, !no_rerun),
        Cmd::Calibrate {
            what: CalibrateCmd::HandEye { samples },
        } => match rt::calibrate::hand_eye_file(&samples) {
            Ok(text) => {
                println!("{text}");
                ExitCode::SUCCESS
            }
            Err(e) => {
                eprintln!("calibrate hand-eye: {e}");
                ExitCode::from(2)
            }
        },
    }
}

fn cmd_run(
    config_path: Option<PathBuf>,
    out: Option<PathBuf>,
    seed: Option<u64>,
    plants: Option<u32>,
    clock: Option<String>,
) -> ExitCode {
    let path = config_path.unwrap_or_else(default_config_path);
    let mut cfg = match config::load(&path) {
        Ok(c) => c,
        Err(e) => {
            eprintln!("{}: {e}", path.display());
            return ExitCode::from(2);
        }
    };
    if let Some(s) = seed {
        cfg.sim.seed = s;
    }
    if let Some(n) = plants {
        cfg.sim.plants = n;
        cfg.mission.max_plants = n;
    }
    if let Some(c) = clock {
        cfg.clock = if c == "real" {
            ClockKind::Real
        } else {
            ClockKind::Virtual
        };
    }
    if let Err(e) = cfg.validate() {
        eprintln!("{}: {e}", path.display());
        return ExitCode::from(2);
    }
    let dir = rt::run::run_dir(&cfg, out.as_deref());
    println!(
        "phenobot run: config {} | hal {:?} | clock {:?} | seed {} | {} Hz | out {}",
        path.display(),
        cfg.hal,
        cfg.clock,
        cfg.sim.seed,
        cfg.executor.rate_hz,
        dir.display()
    );
    let tty = std::io::stdout().is_terminal();
    let total = cfg.mission.max_plants.max(cfg.sim.plants);
    let mut done = 0u32;
    let on_line: Box<dyn FnMut(&str) + Send> = Box::new(move |line: &str| {
        if tty {
            print!("\r\x1b[2K");
        }
        println!("{line}");
        if line.contains(": to_travel") {
            done += 1;
        }
        if tty {
            let w = 30usize;
            let f = (done as usize * w) / (total.max(1) as usize);
            print!(
                "[{}{}] {done}/{total} plants",
                "#".repeat(f.min(w)),
                "-".repeat(w - f.min(w))
            );
            let _ = std::io::Write::flush(&mut std::io::stdout());
        }
    });
    let mut req = rt::run::RunRequest::new(cfg.clone(), dir.clone());
    // SIGTERM (systemctl stop) / SIGINT (Ctrl-C): SafeStop and end the run with its report
    // and flight log; a second signal kills the process.
    match rt::stop_signal::install() {
        Ok(flag) => req.stop = Some(flag),
        Err(e) => {
            eprintln!("phenobot run: no SIGTERM/SIGINT handler ({e}): a stop kills the process")
        }
    }
    match rt::run::run(req, on_line) {
        Ok(res) => {
            if tty {
                println!();
            }
            for e in &res.files.figure_errors {
                eprintln!("figure not written: {e}");
            }
            println!(
                "{}",
                rt::console::summary_line(&res.report, &res.files.json)
            );
            println!(
                "flight log {} ({} records, {} bytes)",
                res.log_path.display(),
                res.log.records,
                res.log.bytes
            );
            if matches!(res.report.ended.as_str(), "worker_lost" | "mission_panic") {
                // The report is written, but the run did not end on its own terms.
                eprintln!(
                    "phenobot run: a thread died; the run ended early (ended: {})",
                    res.report.ended
                );
                return ExitCode::FAILURE;
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("phenobot run: {e}");
            ExitCode::FAILURE
        }
    }
}

fn cmd_replay(log: PathBuf, out: Option<PathBuf>, rerun: bool) -> ExitCode {
    let out = out.unwrap_or_else(|| {
        log.parent()
            .map_or_else(|| PathBuf::from("replay"), |p| p.join("replay"))
    });
    match rt::replay::replay(&log, &out, rerun) {
        Ok(o) => {
            let l = &o.logged;
            println!(
                "{}: {} records ({} telemetry), {} plants, ended: {}{}",
                log.display(),
                l.records,
                l.telemetry,
                l.plants.len(),
                l.ended.as_deref().unwrap_or("killed (no summary record)"),
                if l.truncated { ", truncated tail" } else { "" }
            );
            for e in &l.read_errors {
                println!("  read: {e}");
            }
            println!(
                "report rebuilt from the log: {}",
                o.report_dir.join("report.json").display()
            );
            match o.rerun {
                Some((same, n)) => {
                    println!("re-run from the logged config: {same}/{n} plants reproduced exactly");
                    for m in &o.mismatches {
                        println!("  {m}");
                    }
                    if o.mismatches.is_empty() {
                        ExitCode::SUCCESS
                    } else {
                        ExitCode::FAILURE
                    }
                }
                None => {
                    if rerun {
                        println!("not re-run: only simulated virtual-clock runs are re-run (the log holds no camera frames)");
                    }
                    ExitCode::SUCCESS
                }
            }
        }
        Err(e) => {
            eprintln!("phenobot replay: {e}");
            ExitCode::from(2)
        }
    }
}
