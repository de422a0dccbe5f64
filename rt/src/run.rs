//! `phenobot run`: wires config, rig, pool, queues and the four threads (rt, planner, camera,
//! logger), runs the mission to its end and returns what the report needs.

use crate::camera_thread::spawn_camera;
use crate::config::{ClockKind, Config, HalKind};
use crate::exec::os::{self, RtRequest, RtSetupReport};
use crate::exec::{Executor, SkipPolicy, TickStats};
use crate::logger::{spawn_logger, LoggerStats};
use crate::mission::{Mission, MissionCounters};
use crate::planner_thread::record::PlantRecord;
use crate::planner_thread::{spawn_planner, PlannerWorker};
use crate::pool::CloudPool;
use crate::queues::Links;
use crate::rig::{sim_rig, PlantTruthSummary, RigError};
use crate::rt_loop::RtLoop;
use crate::setup;
use crate::telemetry::Telemetry;
use crossbeam::queue::ArrayQueue;
use hal::{Clock, RealClock, VirtualClock};
use planner::Channels;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Instant;

/// Why a run could not start or finish.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Rig(#[from] RigError),
    #[error("the virtual clock needs hal = \"sim\"")]
    VirtualNeedsSim,
    #[error("i/o: {0}")]
    Io(#[from] std::io::Error),
    #[error("a worker thread panicked: {0}")]
    Thread(&'static str),
}

/// Hook called on the rt thread right before (`true`) and after (`false`) the fixed-rate loop
/// (tests use it to count allocations made by the tick only).
pub type RtHook = fn(bool);

/// What to run.
pub struct RunRequest {
    pub cfg: Config,
    /// The run folder (created).
    pub out_dir: PathBuf,
    pub rt_hook: Option<RtHook>,
}

/// What a run produced.
#[derive(Debug)]
pub struct RunResult {
    pub records: Vec<PlantRecord>,
    pub truth: Vec<PlantTruthSummary>,
    pub plant_names: Vec<String>,
    pub stats: TickStats,
    pub counters: MissionCounters,
    pub rt_setup: RtSetupReport,
    pub log: LoggerStats,
    pub log_path: PathBuf,
    pub mission_s: f64,
    pub wall_s: f64,
    pub pool_exhausted: u64,
    pub virtual_clock: bool,
    pub rate_hz: u32,
}

fn skip_policy(cfg: &Config) -> SkipPolicy {
    match cfg.executor.skip_policy {
        crate::config::SkipPolicy::SkipMissed => SkipPolicy::SkipMissed,
        crate::config::SkipPolicy::CatchUp => SkipPolicy::CatchUp,
        crate::config::SkipPolicy::Realign => SkipPolicy::Realign,
    }
}

/// Runs one mission; `on_line` gets the console lines (phase changes) from the logger thread.
pub fn run(req: RunRequest, on_line: Box<dyn FnMut(&str) + Send>) -> Result<RunResult, RunError> {
    let cfg = req.cfg;
    let t_wall = Instant::now();
    std::fs::create_dir_all(&req.out_dir)?;
    let virtual_clock = cfg.clock == ClockKind::Virtual;
    let rig = match cfg.hal {
        HalKind::Sim => {
            let max = if cfg.mission.max_plants > 0 {
                cfg.mission.max_plants as usize
            } else {
                usize::MAX
            };
            sim_rig(&setup::hal_sim_config(&cfg), cfg.sim.seed, max)?
        }
        HalKind::Real => return Err(RigError::NotWired("real").into()),
        HalKind::Loopback => return Err(RigError::NotWired("loopback").into()),
    };
    if virtual_clock && cfg.hal != HalKind::Sim {
        return Err(RunError::VirtualNeedsSim);
    }
    let t_f_c = rig.t_f_c;
    let params = setup::mission_params(&cfg, rig.registry.clone(), t_f_c);
    let env = setup::envelope(&cfg, t_f_c);
    let wd = setup::watchdogs(&cfg);
    let settings = setup::planner_settings(
        &cfg,
        t_f_c,
        Some(req.out_dir.clone()),
        virtual_clock,
        cfg.hal == HalKind::Sim,
    );
    let ik = setup::ik_solver(&cfg);

    // Everything preallocated here.
    let frame_points = (cfg.pools.frame_capacity_points as usize).max(1);
    let pool = Arc::new(CloudPool::new(
        cfg.pools.cloud_frames as usize,
        frame_points,
        Channels::ALL,
    ));
    let links = Arc::new(Links::new(cfg.pools.job_queue as usize, 2));
    let telemetry = Arc::new(ArrayQueue::<Telemetry>::new(
        (cfg.logging_queue_len()).max(64),
    ));
    let (tx, rx) = std::sync::mpsc::channel::<PlantRecord>();

    let log_path = req.out_dir.join(&cfg.logging.file_name);
    let config_toml = cfg.to_toml_string().unwrap_or_default();
    let logger = spawn_logger(
        log_path.clone(),
        config_toml,
        telemetry.clone(),
        links.clone(),
        on_line,
    )?;
    let camera = spawn_camera(rig.camera, links.clone(), pool.clone())?;
    let planner = spawn_planner(
        PlannerWorker::new(settings, ik, Some(tx)),
        links.clone(),
        pool.clone(),
        cfg.executor.rt.planner_nice,
    )?;

    let rt_req = RtRequest {
        fifo_priority: cfg
            .executor
            .rt
            .sched_fifo
            .then_some(cfg.executor.rt.priority),
        mlockall: cfg.executor.rt.mlockall,
        cpu: cfg.executor.rt.rt_cpus.first().copied(),
    };
    let rate = cfg.executor.rate_hz;
    let policy = skip_policy(&cfg);
    let hook = req.rt_hook;
    let (mut arm, mut ugv, mut det) = (rig.arm, rig.ugv, rig.detector);
    let links_rt = links.clone();
    let pool_rt = pool.clone();
    let tel_rt = telemetry.clone();
    let rt = std::thread::Builder::new()
        .name("rt".into())
        .spawn(move || {
            let setup_report = os::apply(&rt_req);
            let clock: Box<dyn Clock> = if virtual_clock {
                Box::new(VirtualClock::new())
            } else {
                Box::new(RealClock::new())
            };
            let mut ex = Executor::new(&*clock, f64::from(rate), policy);
            let mut body = RtLoop {
                mission: Mission::new(params, env, wd, virtual_clock),
                arm: &mut *arm,
                ugv: &mut *ugv,
                detector: &mut *det,
                links: &links_rt,
                pool: &pool_rt,
                telemetry: &tel_rt,
                virtual_clock,
            };
            let _ = tel_rt.push(Telemetry::Phase {
                t: clock.now(),
                plant: None,
                marker_id: None,
                phase: crate::mission::phase::Phase::Init,
                note: crate::telemetry::Note::None,
            });
            if let Some(h) = hook {
                h(true);
            }
            ex.run(&mut body);
            if let Some(h) = hook {
                h(false);
            }
            let counters = body.mission.counters;
            let mission_s = clock.now().as_secs_f64();
            (ex.stats, counters, setup_report, mission_s)
        })?;
    let (stats, counters, rt_setup, mission_s) = rt.join().map_err(|_| RunError::Thread("rt"))?;
    if !virtual_clock {
        let _ = telemetry.push(Telemetry::Ticks {
            t: std::time::Duration::from_secs_f64(mission_s),
            ticks: stats.ticks,
            overruns: stats.overruns,
            skipped: stats.skipped_ticks,
            work_p99_ns: stats.work.percentile_ns(0.99),
            work_max_ns: stats.work.max_ns(),
            late_p99_ns: stats.lateness.percentile_ns(0.99),
            late_max_ns: stats.lateness.max_ns(),
        });
    }
    // Let the workers finish what is queued (FinishPlant of the last plant), then stop them.
    while links.planner_in_flight.load(Ordering::Acquire) != 0 {
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    links.shutdown.store(true, Ordering::Release);
    planner.join().map_err(|_| RunError::Thread("planner"))?;
    camera.join().map_err(|_| RunError::Thread("camera"))?;
    let log = logger.join().map_err(|_| RunError::Thread("logger"))?;
    let mut records: Vec<PlantRecord> = rx.try_iter().collect();
    records.sort_by_key(|r| r.plant);
    Ok(RunResult {
        records,
        truth: rig.truth,
        plant_names: rig.plant_names,
        stats,
        counters,
        rt_setup,
        log,
        log_path,
        mission_s,
        wall_s: t_wall.elapsed().as_secs_f64(),
        pool_exhausted: pool.exhaustion_count(),
        virtual_clock,
        rate_hz: rate,
    })
}

/// Run folder name for a config (`output.dir[/run-<seed>-<n>]`).
pub fn run_dir(cfg: &Config, out: Option<&Path>) -> PathBuf {
    match out {
        Some(p) => p.to_path_buf(),
        None if cfg.output.run_subdir => {
            let t = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or(0);
            cfg.output.dir.join(format!("run-{t}-seed{}", cfg.sim.seed))
        }
        None => cfg.output.dir.clone(),
    }
}

trait LogQueueLen {
    fn logging_queue_len(&self) -> usize;
}

impl LogQueueLen for Config {
    fn logging_queue_len(&self) -> usize {
        self.pools.log_queue as usize
    }
}
