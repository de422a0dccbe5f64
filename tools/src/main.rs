//! `phenotool`: offline analysis, benchmarks, field diagnostics and timing audits for phenobot.

use clap::{Parser, Subcommand};

mod analyze;
mod aruco;
mod audit;
mod bench;
mod bench_aruco;
mod bench_core;
mod bench_ik;
mod bench_plant;
mod d435;
mod dump;
mod eval_rows;
mod eval_seg;
mod sim_frame;
mod stall_attribution;
mod tm;
mod ugv;

#[derive(Parser)]
#[command(
    name = "phenotool",
    version,
    about = "phenobot offline tools and field diagnostics"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Time one planner operation on cloud files; prints one JSON line.
    #[command(subcommand)]
    Bench(bench::BenchCmd),
    /// ArUco pose accuracy and detection time against distance on rendered images; one JSON line.
    BenchAruco(bench_aruco::Args),
    /// IK success rate, accuracy and solve-time percentiles; prints one JSON line.
    BenchIk(bench_ik::Args),
    /// ArUco detection and board pose on a camera image; prints one JSON line.
    Aruco(aruco::Args),
    /// D435 bring-up: capture with the controller's camera path, save a colour image and a cloud.
    #[command(subcommand)]
    D435(d435::D435Cmd),
    /// Run the offline plant pipeline on one merged plant cloud.
    Analyze(analyze::Args),
    /// Render one simulated camera frame to PLY.
    SimFrame(sim_frame::Args),
    /// TM5-900 diagnostics (Modbus status, Listen Node scripts).
    #[command(subcommand)]
    Tm(tm::TmCmd),
    /// UGV diagnostics over CAN (monitor, send).
    #[command(subcommand)]
    Ugv(ugv::UgvCmd),
    /// Timing audit of a flight log; non-zero exit on budget violations.
    Audit(audit::Args),
    /// Print flight-log records as JSON lines.
    Dump(dump::Args),
    /// Confusion matrix of the rt planner's organ segmentation on a ground-truth-labelled cloud.
    EvalSeg(eval_seg::Args),
    /// Issue-6 accuracy pooled over the plants of several simulated runs' report.json.
    EvalRows(eval_rows::Args),
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.cmd {
        Cmd::Bench(c) => bench::run(c),
        Cmd::BenchIk(a) => bench_ik::run(a),
        Cmd::BenchAruco(a) => bench_aruco::run(a),
        Cmd::Aruco(a) => aruco::run(a),
        Cmd::D435(c) => d435::run(c),
        Cmd::Analyze(a) => analyze::run(a),
        Cmd::SimFrame(a) => sim_frame::run(a),
        Cmd::Tm(c) => tm::run(c),
        Cmd::Ugv(c) => ugv::run(c),
        Cmd::Audit(a) => audit::run(a),
        Cmd::Dump(a) => dump::run(a),
        Cmd::EvalSeg(a) => eval_seg::run(a),
        Cmd::EvalRows(a) => eval_rows::run(a),
    }
}
