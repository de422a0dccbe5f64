//! `phenobot run`: wires config, rig, pool, queues and the four threads (rt, planner, camera,
//! logger), runs the mission to its end and returns what the report needs.

use crate::camera_thread::{spawn_camera, CameraFaults, FaultyCamera};
use crate::config::{ClockKind, Config, HalKind, SimCameraStream};
use crate::console::console_line;
use crate::exec::os::{self, RtRequest, RtSetupReport};
use crate::exec::{Executor, Histogram, SkipPolicy, TickStats};
use crate::flightlog::{
    CanaryWork, DriverCounters, FlightLogOptions, FlightLogger, HistogramRecord, LateWakeList,
    LateWakesRecord, LogError, LogStats, Record, RunInfo, RunSummary, SlowTicksRecord,
    TelemetryObserver, TickHistograms,
};
use crate::loopback_rig::{loopback_rig, LoopbackFaults};
use crate::mission::{Mission, MissionCounters};
use crate::planner_thread::record::PlantRecord;
use crate::planner_thread::{spawn_planner, PlannerWorker};
use crate::pool::CloudPool;
use crate::queues::{Links, PlantStatus};
use crate::real_rig::real_rig;
use crate::report::{
    write_report, AccuracySummary, ReportContext, ReportError, ReportFiles, RunReport,
    TimingReport, Truth,
};
use crate::rig::{sim_rig, PlantTruthSummary, Rig, RigError};
use crate::rt_loop::RtLoop;
use crate::setup;
use crate::telemetry::Telemetry;
use crossbeam::queue::ArrayQueue;
use hal::{Clock, RealClock, VirtualClock};
use planner::Channels;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Why a run could not start or finish.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Rig(#[from] RigError),
    #[error("the virtual clock needs hal = \"sim\"")]
    VirtualNeedsSim,
    #[error("i/o: {0}")]
    Io(#[from] std::io::Error),
    #[error(transparent)]
    Log(#[from] LogError),
    #[error(transparent)]
    Report(#[from] ReportError),
    #[error("a worker thread panicked: {0}")]
    Thread(&'static str),
    #[error(transparent)]
    Config(#[from] crate::config::ConfigError),
    /// `executor.rt.require` is set and the OS refused a requested real-time step: nothing
    /// moved.
    #[error("executor.rt.require = true and the real-time set-up was refused: {0}")]
    RtRefused(String),
}

/// Longest wait at the end of a row for the planner to answer what is queued (the last plant's
/// record and files).
const DRAIN_AT_END_OF_ROW: Duration = Duration::from_secs(120);
/// The same after a stop request: the SafeStop has waited up to 5 s already, and the unit's
/// `TimeoutStopSec` (30 s) must leave time to write the report.
const DRAIN_AFTER_STOP: Duration = Duration::from_secs(10);

/// Hook called on the rt thread right before (`true`) and after (`false`) the fixed-rate loop
/// (tests use it to count allocations made by the tick only).
pub type RtHook = fn(bool);

/// What to run.
pub struct RunRequest {
    pub cfg: Config,
    /// The run folder (created).
    pub out_dir: PathBuf,
    pub rt_hook: Option<RtHook>,
    /// Scripted peer faults for `hal = "loopback"` (HIL scenarios).
    pub loopback_faults: LoopbackFaults,
    /// Camera faults (HIL scenario 8).
    pub camera_faults: CameraFaults,
    /// Builds the rig instead of `cfg.hal`'s (tests: the `hal = "real"` rig on scripted camera
    /// streams and mock peers).
    pub rig_factory: Option<RigFactory>,
    /// Raised from outside (SIGTERM / SIGINT, [`crate::stop_signal`]; tests): the mission
    /// SafeStops and the run ends with what was done.
    pub stop: Option<&'static AtomicBool>,
    /// Fault injection (HIL scenario 16): this planner job of this plant panics
    /// ([`PlannerWorker::with_injected_panic`]).
    pub planner_panic: Option<(crate::queues::JobKind, crate::queues::PlantIdx)>,
    /// Fault injection (HIL scenario 20): the first rt tick at or after this mission time
    /// panics, as a bug in the mission step would.
    pub mission_panic_at: Option<Duration>,
}

/// See [`RunRequest::rig_factory`].
pub type RigFactory = Box<dyn FnOnce(&Config, Arc<dyn Clock>) -> Result<Rig, RigError> + Send>;

impl RunRequest {
    pub fn new(cfg: Config, out_dir: impl Into<PathBuf>) -> Self {
        RunRequest {
            cfg,
            out_dir: out_dir.into(),
            rt_hook: None,
            loopback_faults: LoopbackFaults::default(),
            camera_faults: CameraFaults::default(),
            rig_factory: None,
            stop: None,
            planner_panic: None,
            mission_panic_at: None,
        }
    }
}

/// What a run produced (the report files are already written into the run folder).
#[derive(Debug)]
pub struct RunResult {
    /// The planner thread's per-plant records, by plant index.
    pub records: Vec<PlantRecord>,
    /// `report.json` as written.
    pub report: RunReport,
    pub files: ReportFiles,
    /// Whole-run tick histograms (also the last-but-one flight-log record).
    pub ticks: TickHistograms,
    pub truth: Vec<PlantTruthSummary>,
    pub plant_names: Vec<String>,
    pub stats: TickStats,
    pub counters: MissionCounters,
    pub rt_setup: RtSetupReport,
    pub log: LogStats,
    pub log_path: PathBuf,
    pub mission_s: f64,
    pub wall_s: f64,
    pub pool_exhausted: u64,
    /// Frames back in the pool once the workers stopped (= `pools.cloud_frames` unless a frame
    /// was lost with a job; a planner left behind at the end may still hold one).
    pub pool_free_at_end: usize,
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

fn hal_name(h: HalKind) -> &'static str {
    match h {
        HalKind::Sim => "sim",
        HalKind::Real => "real",
        HalKind::Loopback => "loopback",
    }
}

/// The console observer: phase lines to `on_line`.
fn observer(on_line: SharedLine) -> TelemetryObserver {
    let mut last_group = None;
    Box::new(move |t: &Telemetry| {
        if let Some(line) = console_line(t, &mut last_group) {
            say(&on_line, &line);
        }
    })
}

/// The console line sink, shared by the logger's observer and the start-up lines of [`run`]
/// (never touched by the rt thread).
type SharedLine = Arc<std::sync::Mutex<Box<dyn FnMut(&str) + Send>>>;

fn say(on_line: &SharedLine, line: &str) {
    if let Ok(mut f) = on_line.lock() {
        f(line);
    }
}

/// Every counted fault of the run, by name (the `faults` of the summary and the report).
fn fault_counts(
    c: &MissionCounters,
    links: &Links,
    pool: &CloudPool,
    st: &TickStats,
) -> BTreeMap<String, u64> {
    let mut f = BTreeMap::new();
    f.insert("telemetry_dropped".to_string(), c.telemetry_dropped);
    f.insert("safety_refusals".to_string(), c.safety_refusals);
    f.insert("arm_stop_refused".to_string(), c.arm_stop_refused);
    f.insert(
        "safe_stop_job_abandoned".to_string(),
        c.safe_stop_job_abandoned,
    );
    f.insert("watchdog_trips".to_string(), c.watchdog_trips);
    f.insert(
        "job_queue_full".to_string(),
        c.job_queue_full
            .max(links.jobs_full.load(Ordering::Relaxed)),
    );
    f.insert(
        "capture_queue_full".to_string(),
        c.capture_queue_full
            .max(links.captures_full.load(Ordering::Relaxed)),
    );
    f.insert("capture_failures".to_string(), c.capture_failures);
    f.insert("stale_results".to_string(), c.stale_results);
    f.insert(
        "camera_panics".to_string(),
        links.camera_panics.load(Ordering::Relaxed),
    );
    // Every job panic the planner thread caught.
    f.insert(
        "planner_panics".to_string(),
        links.planner_panics.load(Ordering::Relaxed),
    );
    f.insert("pool_exhausted".to_string(), pool.exhaustion_count());
    f.insert("tick_overruns".to_string(), st.overruns);
    f.insert("ticks_skipped".to_string(), st.skipped_ticks);
    f
}

/// Runs one mission and writes its outputs (flight log, `report.json`, `report.md`, figures,
/// clouds) into `req.out_dir`; `on_line` gets the console lines (phase changes).
pub fn run(req: RunRequest, on_line: Box<dyn FnMut(&str) + Send>) -> Result<RunResult, RunError> {
    let cfg = req.cfg;
    let on_line: SharedLine = Arc::new(std::sync::Mutex::new(on_line));
    // Nothing starts (no peer, no thread, no motion) on a config that does not validate.
    cfg.validate()?;
    // Every thread but the rt thread on `other_cpus`: set on this thread before any is
    // spawned, so the logger, camera, planner and driver threads inherit it (the rt thread
    // then pins itself to `rt_cpus`).
    let other_cpus = if cfg.executor.rt.other_cpus.is_empty() {
        os::StepResult::Skipped
    } else {
        os::pin_calling_thread(&cfg.executor.rt.other_cpus)
    };
    let t_wall = Instant::now();
    std::fs::create_dir_all(&req.out_dir)?;
    let virtual_clock = cfg.clock == ClockKind::Virtual;
    if virtual_clock && cfg.hal != HalKind::Sim {
        return Err(RunError::VirtualNeedsSim);
    }
    // One clock for the mission, the drivers' timestamps and the watchdog ages.
    let clock: Arc<dyn Clock> = if virtual_clock {
        Arc::new(VirtualClock::new())
    } else {
        Arc::new(RealClock::new())
    };
    let mut rig = if let Some(factory) = req.rig_factory {
        factory(&cfg, clock.clone())?
    } else {
        match cfg.hal {
            HalKind::Sim => {
                let max = if cfg.mission.max_plants > 0 {
                    cfg.mission.max_plants as usize
                } else {
                    usize::MAX
                };
                sim_rig(&setup::hal_sim_config(&cfg), cfg.sim.seed, max)?
            }
            HalKind::Real => real_rig(&cfg, clock.clone())?,
            HalKind::Loopback => loopback_rig(&cfg, clock.clone(), req.loopback_faults)?,
        }
    };
    let t_f_c = rig.t_f_c;
    let params = setup::mission_params(&cfg, rig.registry.clone(), t_f_c);
    let env = setup::envelope(&cfg, t_f_c);
    let wd = setup::watchdogs(&cfg);
    let settings = setup::planner_settings(
        &cfg,
        t_f_c,
        Some(req.out_dir.clone()),
        virtual_clock,
        // Simulated frames (sim, and the loopback rig's simulated camera) carry ground-truth
        // labels; the D435 path (hal = real, loopback with d435_frames) writes none.
        match cfg.hal {
            HalKind::Sim => true,
            HalKind::Loopback => cfg.sim.camera_stream == SimCameraStream::Model,
            HalKind::Real => false,
        },
    );
    let ik = setup::ik_solver(&cfg);
    let ctx = ReportContext {
        names: rig.plant_names.clone(),
        truth: rig
            .truth
            .iter()
            .map(|t| {
                (
                    t.marker_id,
                    Truth {
                        height_m: t.height_m,
                        nodes: t.nodes as u32,
                        leaf_count: t.leaf_count as u32,
                        nodes_seen: None,
                    },
                )
            })
            .collect(),
    };

    // Everything preallocated here.
    let frame_points = (cfg.pools.frame_capacity_points as usize).max(1);
    let pool = Arc::new(CloudPool::new(
        cfg.pools.cloud_frames as usize,
        frame_points,
        Channels::ALL,
    ));
    let links = Arc::new(Links::new(
        cfg.pools.job_queue as usize,
        cfg.pools.result_queue as usize,
        2,
    ));
    let telemetry = Arc::new(ArrayQueue::<Telemetry>::new(
        (cfg.pools.log_queue as usize).max(64),
    ));
    let (tx, rx) = std::sync::mpsc::channel::<PlantRecord>();

    let log_path = req.out_dir.join(&cfg.logging.file_name);
    let log = FlightLogger::spawn_observed(
        &log_path,
        telemetry.clone(),
        FlightLogOptions::from_config(&cfg.logging),
        Some(observer(on_line.clone())),
    )?;
    log.log(Record::EffectiveConfig(
        cfg.to_toml_string().unwrap_or_default(),
    ));
    let mut camera_faults = req.camera_faults;
    if cfg.hal != HalKind::Real && cfg.sim.empty_frame_prob > 0.0 {
        camera_faults.empty_prob = cfg.sim.empty_frame_prob;
        camera_faults.seed = cfg.sim.seed;
    }
    let death_at = camera_faults.thread_death_at;
    let source = if camera_faults.is_empty() {
        rig.camera
    } else {
        Box::new(FaultyCamera {
            inner: rig.camera,
            faults: camera_faults,
        })
    };
    let camera = spawn_camera(source, links.clone(), pool.clone(), death_at)?;
    let mut worker =
        PlannerWorker::new(settings, ik, Some(tx)).with_plant_log(log.handle(), ctx.clone());
    if cfg.safety.ik_prefer_reachable {
        worker = worker.with_envelope(env.clone(), params.q_init, params.move_speed_frac);
    }
    if let Some((kind, plant)) = req.planner_panic {
        worker = worker.with_injected_panic(kind, plant);
    }
    let planner = spawn_planner(
        worker,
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
    let baseline_ticks = if virtual_clock {
        0
    } else {
        u64::from(cfg.executor.bare_sleep_baseline_ticks)
    };
    let policy = skip_policy(&cfg);
    // Wake-ups this late are kept with their times for the audit: the rt thread's deadline
    // misses, and the canary's wakes down to a fifth of that (`tools::stall_attribution`).
    let late_wake = Duration::from_micros(u64::from(cfg.executor.deadline_miss_us));
    let canary_late_wake = late_wake / 5;
    let hook = req.rt_hook;
    let mission_panic_at = req.mission_panic_at;
    let ticks_period = Duration::from_millis(u64::from(cfg.executor.summary_period_ms));
    let (mut arm, mut ugv, mut det) = (rig.arm, rig.ugv, rig.detector);
    let links_rt = links.clone();
    let pool_rt = pool.clone();
    let tel_rt = telemetry.clone();
    let clock_rt = clock.clone();
    // The rt thread reports its OS set-up, then waits for `go` (the RunInfo record is logged in
    // between, so it precedes every telemetry record).
    let (setup_tx, setup_rx) = std::sync::mpsc::channel::<RtSetupReport>();
    let (go_tx, go_rx) = std::sync::mpsc::channel::<bool>();
    let rt = std::thread::Builder::new()
        .name("rt".into())
        .spawn(move || {
            let setup_report = os::apply(&rt_req);
            let _ = setup_tx.send(setup_report);
            if go_rx.recv() != Ok(true) {
                // The start was refused (`executor.rt.require`): no tick, nothing moves.
                return (
                    TickStats::default(),
                    MissionCounters::default(),
                    0.0,
                    None,
                    None,
                );
            }
            let clock = clock_rt;
            // Lateness baseline: a bare absolute-deadline sleep loop on this thread, with the
            // same priority and CPU, before the mission (real clock only).
            let bare = (baseline_ticks > 0).then(|| {
                crate::exec::bare_sleep_lateness(&*clock, f64::from(rate), baseline_ticks)
            });
            let t_start = clock.now();
            let mut ex = Executor::new(&*clock, f64::from(rate), policy)
                .with_late_wakes(late_wake, crate::exec::late_wakes::LATE_WAKES_CAP);
            let mut body = RtLoop {
                mission: Mission::new(params, env, wd, virtual_clock),
                arm: &mut *arm,
                ugv: &mut *ugv,
                detector: &mut *det,
                links: &links_rt,
                pool: &pool_rt,
                telemetry: &tel_rt,
                virtual_clock,
                ticks_period,
                next_ticks_log: ticks_period,
                panic_at: mission_panic_at,
            };
            let _ = tel_rt.push(Telemetry::Phase {
                t: t_start,
                plant: None,
                marker_id: None,
                phase: crate::mission::phase::Phase::Init,
                note: crate::telemetry::Note::None,
            });
            if let Some(h) = hook {
                h(true);
            }
            // A mission step that panics (a bug) must not leave the devices running unwatched or
            // lose the run's report: the panic is caught here, the UGV and the arm are told to
            // stop, the log gets a `MissionPanic` note and the run ends `mission_panic`.
            let ran = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| ex.run(&mut body)));
            let panicked = ran.err().map(|e| {
                let _ = body.ugv.command(hal::UgvCommand::Stop);
                let _ = body.arm.command(hal::ArmCommand::StopAndClear);
                let _ = tel_rt.push(Telemetry::Phase {
                    t: clock.now(),
                    plant: None,
                    marker_id: None,
                    phase: crate::mission::phase::Phase::Done,
                    note: crate::telemetry::Note::MissionPanic,
                });
                crate::queues::panic_text(&*e)
            });
            if let Some(h) = hook {
                h(false);
            }
            let counters = body.mission.counters;
            let mission_s = clock.now().as_secs_f64();
            (ex.stats, counters, mission_s, bare, panicked)
        })?;
    let rt_setup = setup_rx.recv().map_err(|_| RunError::Thread("rt"))?;
    say(
        &on_line,
        &format!("{rt_setup}, other threads' CPUs {other_cpus}"),
    );
    let refused = [
        ("SCHED_FIFO", &rt_setup.fifo),
        ("mlockall", &rt_setup.mlockall),
        ("CPU affinity", &rt_setup.affinity),
        ("other threads' CPUs", &other_cpus),
    ]
    .into_iter()
    .filter(|(_, r)| matches!(r, os::StepResult::Refused(_)))
    .map(|(k, r)| format!("{k} {r}"))
    .collect::<Vec<_>>();
    if cfg.executor.rt.require && !refused.is_empty() {
        let _ = go_tx.send(false);
        let _ = rt.join();
        links.shutdown.store(true, Ordering::Release);
        let _ = planner.join();
        let _ = camera.join();
        return Err(RunError::RtRefused(refused.join(", ")));
    }
    log.log(Record::RunInfo(RunInfo {
        version: env!("CARGO_PKG_VERSION").to_string(),
        hal: hal_name(cfg.hal).to_string(),
        clock: if virtual_clock { "virtual" } else { "real" }.to_string(),
        seed: (cfg.hal == HalKind::Sim).then_some(cfg.sim.seed),
        rate_hz: rate,
        rt_setup: vec![
            format!("SCHED_FIFO {}", rt_setup.fifo),
            format!("mlockall {}", rt_setup.mlockall),
            format!("CPU affinity {}", rt_setup.affinity),
            format!("other threads' CPUs {other_cpus}"),
        ],
        started_unix_ms: (!virtual_clock).then(|| {
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_millis() as u64)
                .unwrap_or(0)
        }),
    }));
    let _ = go_tx.send(true);
    // The sleep canary (real clock): the lateness baseline under the mission's own load.
    let canary_stop = Arc::new(AtomicBool::new(false));
    let with_canary = !virtual_clock && cfg.executor.bare_sleep_concurrent;
    let steal_at_start = with_canary.then(crate::exec::steal::steal_time).flatten();
    let canary = with_canary
        .then(|| {
            let (clock, stop) = (clock.clone(), canary_stop.clone());
            std::thread::Builder::new()
                .name("sleep-canary".into())
                .spawn(move || {
                    // One SCHED_FIFO level below the rt thread (same CPU): the canary's work
                    // quantum never delays a tick; the rt thread preempts it.
                    let _ = os::apply(&RtRequest {
                        mlockall: false,
                        fifo_priority: rt_req.fifo_priority.map(|p| (p - 1).max(1)),
                        ..rt_req
                    });
                    crate::exec::run_sleep_canary(
                        &*clock,
                        f64::from(rate),
                        policy,
                        canary_late_wake,
                        &stop,
                    )
                })
        })
        .transpose()?;
    // Driver counters into the log once a second while the mission runs (real clock only:
    // a simulated rig has no drivers).
    let log_counters = |t: Duration| {
        for c in &rig.counters {
            log.log_at(
                t,
                Record::DriverCounters(DriverCounters {
                    t,
                    driver: c.driver.clone(),
                    counters: (c.read)(),
                }),
            );
        }
    };
    let mut next_counters = Duration::from_secs(1);
    let mut last_logged = Duration::ZERO;
    while !rt.is_finished() {
        std::thread::sleep(Duration::from_millis(20));
        if req.stop.is_some_and(|f| f.load(Ordering::Acquire)) {
            links.stop_requested.store(true, Ordering::Release);
        }
        let now = clock.now();
        if !rig.counters.is_empty() && !virtual_clock && now >= next_counters {
            log_counters(now);
            last_logged = now;
            next_counters = now + Duration::from_secs(1);
        }
    }
    let (stats, counters, mission_s, bare, mission_panic) =
        rt.join().map_err(|_| RunError::Thread("rt"))?;
    if let Some(m) = &mission_panic {
        say(
            &on_line,
            &format!(
                "the mission step panicked ({m}): UGV and arm told to stop, the run ends here"
            ),
        );
    }
    canary_stop.store(true, Ordering::Relaxed);
    let canary = match canary {
        Some(h) => Some(h.join().map_err(|_| RunError::Thread("sleep-canary"))?),
        None => None,
    };
    let steal_ms = match (steal_at_start, crate::exec::steal::steal_time()) {
        (Some(a), Some(b)) => Some(b.saturating_sub(a).as_secs_f64() * 1e3),
        _ => None,
    };
    // Let the workers finish what is queued (FinishPlant of the last plant), then stop them.
    // Bounded: a planner job that never ends (a stop during a long job) must not keep the
    // report from being written; what it would have answered is then missing from the report.
    let drain = if links.stop_requested.load(Ordering::Acquire) || mission_panic.is_some() {
        DRAIN_AFTER_STOP
    } else {
        DRAIN_AT_END_OF_ROW
    };
    let drain_until = Instant::now() + drain;
    while links.planner_in_flight.load(Ordering::Acquire) != 0
        && !links.shutdown.load(Ordering::Acquire)
        && Instant::now() < drain_until
    {
        std::thread::sleep(Duration::from_millis(1));
    }
    links.shutdown.store(true, Ordering::Release);
    let join_until = Instant::now() + Duration::from_secs(1);
    while !planner.is_finished() && Instant::now() < join_until {
        std::thread::sleep(Duration::from_millis(1));
    }
    // A worker that died does not take the report with it: the run ends `worker_lost`, with
    // every record written so far and one for the plant it left open.
    let mut lost: Vec<&'static str> = Vec::new();
    let planner_done = planner.is_finished();
    if planner_done {
        if planner.join().is_err() {
            lost.push("planner");
        }
    } else {
        say(
            &on_line,
            "planner thread still busy at the end of the run: left behind (its last answers are not in the report)",
        );
    }
    if camera.join().is_err() {
        lost.push("camera");
    }
    for w in &lost {
        say(
            &on_line,
            &format!("the {w} thread died (its panic is above): the run ended there"),
        );
    }
    let mut records: Vec<PlantRecord> = rx.try_iter().collect();
    if planner_done {
        records.extend(records_left_in_queue(
            &links,
            &pool,
            &req.out_dir,
            &log,
            &ctx,
        ));
    }
    records.sort_by_key(|r| r.plant);

    let ticks = tick_histograms(
        rate,
        &stats,
        bare.as_ref(),
        canary.as_ref().map(|c| &c.lateness),
    );
    let mut faults = fault_counts(&counters, &links, &pool, &stats);
    for c in &rig.counters {
        for (k, v) in (c.read)() {
            faults.insert(format!("{}.{k}", c.driver), v);
        }
    }
    let plants_done = records
        .iter()
        .filter(|r| r.status == PlantStatus::Done)
        .count() as u32;
    let ended = if mission_panic.is_some() {
        "mission_panic"
    } else if !lost.is_empty() {
        "worker_lost"
    } else if links.stop_requested.load(Ordering::Acquire) {
        "stop_requested"
    } else if records.iter().any(|r| r.status == PlantStatus::Aborted) {
        "aborted"
    } else {
        "end_of_row"
    };
    let t_end = Duration::from_secs_f64(mission_s);
    // The closing records go last, after any periodic counters logged while the rt thread ended
    // and after the last telemetry: 1 ns past both, so the logger never places them before
    // telemetry stamped `t_end` (at equal times the order depended on whether the logger had
    // already drained that telemetry when these were sent: logs differed run to run).
    let t_close = t_end.max(last_logged) + Duration::from_nanos(1);
    log_counters(t_close);
    // Wall-clock figures are not deterministic: on the virtual clock the log gets the tick
    // counts only (the report keeps the measured histograms), so logs stay byte-identical.
    let logged_ticks = if virtual_clock {
        TickHistograms {
            lateness: HistogramRecord::default(),
            work: HistogramRecord::default(),
            work_cpu: HistogramRecord::default(),
            ..ticks.clone()
        }
    } else {
        ticks.clone()
    };
    log.log_at(t_close, Record::TickHistograms(Box::new(logged_ticks)));
    let slow_ticks = SlowTicksRecord::from_exec(&stats.slow_ticks);
    if let Some(c) = &canary {
        log.log_at(
            t_close,
            Record::CanaryWork(Box::new(CanaryWork {
                quantum_steps: crate::exec::canary::CANARY_QUANTUM_STEPS,
                work: HistogramRecord::from_exec(&c.work),
                work_cpu: HistogramRecord::from_exec(&c.work_cpu),
                steal_ms,
            })),
        );
    }
    if !virtual_clock {
        log.log_at(
            t_close,
            Record::LateWakes(Box::new(LateWakesRecord {
                rt: LateWakeList::from_exec(&stats.late_wakes),
                canary: canary
                    .as_ref()
                    .map(|c| LateWakeList::from_exec(&c.late_wakes)),
            })),
        );
        log.log_at(t_close, Record::SlowTicks(Box::new(slow_ticks.clone())));
    }
    log.log_at(
        t_close,
        Record::Summary(RunSummary {
            t: t_end,
            plants: records.len() as u32,
            plants_done,
            ticks: stats.ticks,
            overruns: stats.overruns,
            skipped: stats.skipped_ticks,
            telemetry_dropped: counters.telemetry_dropped,
            faults: faults.iter().map(|(k, v)| (k.clone(), *v)).collect(),
            ended: ended.to_string(),
            wall_s: (!virtual_clock).then(|| t_wall.elapsed().as_secs_f64()),
        }),
    );
    let log_stats = log.finish()?;
    // The drivers stopped with the rt thread; now the mock peers may go.
    drop(std::mem::take(&mut rig.guards));

    let plants: Vec<_> = records.iter().map(|r| ctx.plant_report(r)).collect();
    let report = RunReport {
        version: env!("CARGO_PKG_VERSION").to_string(),
        hal: hal_name(cfg.hal).to_string(),
        clock: if virtual_clock { "virtual" } else { "real" }.to_string(),
        seed: (cfg.hal == HalKind::Sim).then_some(cfg.sim.seed),
        accuracy: AccuracySummary::compute(&plants, cfg.planner.sea.eta_sp_th),
        timing: Some(TimingReport::from_histograms(&ticks).with_slow_ticks(&slow_ticks)),
        plants,
        faults,
        ended: ended.to_string(),
    };
    let files = write_report(&req.out_dir, &report, Some(&ticks), cfg.output.figures)?;
    Ok(RunResult {
        records,
        report,
        files,
        ticks,
        truth: rig.truth,
        plant_names: rig.plant_names,
        stats,
        counters,
        rt_setup,
        log: log_stats,
        log_path,
        mission_s,
        wall_s: t_wall.elapsed().as_secs_f64(),
        pool_exhausted: pool.exhaustion_count(),
        pool_free_at_end: pool.free_frames(),
        virtual_clock,
        rate_hz: rate,
    })
}

/// The flight log's tick histograms of a run.
/// Plant records whose job no planner served (the planner thread died, or ended with jobs still
/// queued): each is written from the rt summary alone, into the flight log and the report. Frames
/// of unserved merge jobs go back to the pool. Called once the planner thread has finished.
fn records_left_in_queue(
    links: &Links,
    pool: &CloudPool,
    out_dir: &Path,
    log: &FlightLogger,
    ctx: &ReportContext,
) -> Vec<PlantRecord> {
    let mut out = Vec::new();
    while let Some(msg) = links.jobs.pop() {
        match msg.job {
            crate::queues::Job::FinishPlant { summary } => {
                let rec = crate::planner_thread::record::build(
                    summary,
                    None,
                    Some(out_dir),
                    false,
                    false,
                );
                log.log_at(
                    summary.ended + Duration::from_nanos(1),
                    Record::Plant(Box::new(ctx.plant_report(&rec))),
                );
                out.push(rec);
            }
            crate::queues::Job::FilterAndMerge { frame, .. } => pool.release(frame),
            _ => {}
        }
    }
    out
}

fn tick_histograms(
    rate_hz: u32,
    st: &TickStats,
    bare: Option<&Histogram>,
    canary: Option<&Histogram>,
) -> TickHistograms {
    TickHistograms {
        rate_hz,
        ticks: st.ticks,
        overruns: st.overruns,
        skipped: st.skipped_ticks,
        lateness: HistogramRecord::from_exec(&st.lateness),
        work: HistogramRecord::from_exec(&st.work),
        work_cpu: HistogramRecord::from_exec(&st.work_cpu),
        bare_sleep: bare.map(HistogramRecord::from_exec),
        bare_sleep_concurrent: canary.map(HistogramRecord::from_exec),
    }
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
