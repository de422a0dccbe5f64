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
        /// Run folder (default: output.dir/<run name>).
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
    /// Read a flight log and summarise it (record counts, phases, plants).
    Replay { log: PathBuf },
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
        Cmd::Replay { log } => cmd_replay(log),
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
    let req = rt::run::RunRequest {
        cfg: cfg.clone(),
        out_dir: dir.clone(),
        rt_hook: None,
    };
    match rt::run::run(req, on_line) {
        Ok(res) => {
            if tty {
                println!();
            }
            println!("{}", res.rt_setup);
            match rt::outputs::write_outputs(&cfg, &dir, &res) {
                Ok(summary) => println!("{summary}"),
                Err(e) => eprintln!("writing outputs: {e}"),
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("phenobot run: {e}");
            ExitCode::FAILURE
        }
    }
}

fn cmd_replay(log: PathBuf) -> ExitCode {
    let bytes = match std::fs::read(&log) {
        Ok(b) => b,
        Err(e) => {
            eprintln!("{}: {e}", log.display());
            return ExitCode::from(2);
        }
    };
    let recs = rt::logger::read_log(&bytes);
    println!("{}", rt::outputs::log_summary(&recs));
    ExitCode::SUCCESS
}
