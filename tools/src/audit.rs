//! `phenotool audit LOG [--config F]`: timing audit of a flight log (issue 7 "Timing audit").
//!
//! Prints tick lateness and work percentiles (p50 / p99 / p99.9 / max), deadline misses and
//! overruns, per-job planner durations against their budgets, per-phase mission durations and
//! fault counts. Exits non-zero when a configured budget is violated, so CI can gate on it:
//! * tick work p99.9 > `executor.tick_work_budget_us`;
//! * more than `--allow-misses` ticks woke later than `executor.deadline_miss_us` (with
//!   `--excuse-host-stalls`, not counting those the sleep canary was held in too:
//!   [`crate::stall_attribution`]);
//! * a planner job's wall time > `--job-tolerance` x its `budgets.<job>.ms` (jobs are anytime and
//!   stop at their budget; the tolerance absorbs the last quantum) or its quanta > the quanta budget
//!   x the tolerance;
//! * dropped telemetry records or corrupt records in the log.
//!
//! The budgets come from `--config F` or else from the log's own `EffectiveConfig` record.

use crate::stall_attribution::StallAttribution;
use anyhow::Context;
use rt::config::Config;
use rt::flightlog::{FlightLogReader, HistogramRecord, LogError, Record, TickHistograms};
use rt::mission::phase::{Phase, GROUP_NAMES, N_GROUPS};
use rt::queues::{JobKind, JobStatus};
use rt::telemetry::Telemetry;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// The flight log (`flight.log` of a run folder).
    pub log: PathBuf,
    /// Budgets from this config instead of the log's effective config.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Deadline misses tolerated before the audit fails.
    #[arg(long, default_value_t = 0)]
    pub allow_misses: u64,
    /// A planner job may exceed its budget by this factor before the audit fails.
    #[arg(long, default_value_t = 1.25)]
    pub job_tolerance: f64,
    /// Print the audit as one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    /// Tick timing gate: `absolute` (work p99.9 against `executor.tick_work_budget_us`,
    /// deadline misses against `--allow-misses`) or `relative` (lateness p99 within
    /// `--lateness-ratio` x the bare sleep loop measured in the same run — for shared machines
    /// without real-time guarantees, where absolute figures measure the machine, not the code).
    #[arg(long, value_enum, default_value_t = TimingGate::Absolute)]
    pub timing: TimingGate,
    #[arg(long, default_value_t = 2.0)]
    pub lateness_ratio: f64,
    /// Deadline misses the sleep canary was held in too (released together: the machine, not
    /// the tick; see the audit's "late wakes" line) do not count against `--allow-misses`.
    /// For virtual machines and shared CI hosts; the robot's own computer should pass without.
    #[arg(long)]
    pub excuse_host_stalls: bool,
}

/// With `--excuse-host-stalls`: the deadline-miss violation counts only the rt thread's own
/// late wakes ([`crate::stall_attribution`]). Logs without late-wake times are left as they are.
pub fn excuse_host_stalls(a: &mut AuditReport, allow_misses: u64, deadline_miss_us: u32) {
    let Some(s) = a.ticks.as_ref().and_then(|t| t.stalls.as_ref()) else {
        return;
    };
    let own = s.own;
    let host = s.host_stalls;
    a.violations.retain(|v| !v.contains("ticks woke >="));
    if own > allow_misses {
        a.violations.push(format!(
            "{own} ticks woke >= executor.deadline_miss_us {deadline_miss_us} us late, not counting \
             {host} host stalls (allowed {allow_misses})"
        ));
    }
}

/// See [`Args::timing`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum TimingGate {
    Absolute,
    Relative,
}

/// Replaces the absolute tick-timing violations by the relative one (see [`Args::timing`]).
/// The baseline is the sleep canary that ran beside the rt thread for the whole mission when
/// the log has it (same load), else the pre-mission bare sleep loop.
/// Lateness below 1 ms at p99 is never a relative violation (a near-zero baseline).
pub fn relative_timing(a: &mut AuditReport, ratio: f64) {
    a.violations
        .retain(|v| !(v.starts_with("tick work p99.9") || v.contains("ticks woke >=")));
    if let Some(t) = &a.ticks {
        if let Some((name, b)) = t.timing_baseline() {
            let limit = (ratio * b.p99_us).max(1000.0);
            if t.lateness.p99_us > limit {
                a.violations.push(format!(
                    "tick lateness p99 {:.1} us > {ratio} x {name} p99 {:.1} us",
                    t.lateness.p99_us, b.p99_us
                ));
            }
        }
    }
}

/// Percentiles of one distribution, microseconds.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Percentiles {
    pub n: u64,
    pub p50_us: f64,
    pub p99_us: f64,
    pub p999_us: f64,
    pub max_us: f64,
}

impl Percentiles {
    fn of_hist(h: &HistogramRecord) -> Self {
        Percentiles {
            n: h.n,
            p50_us: h.percentile_ns(0.5) as f64 / 1e3,
            p99_us: h.percentile_ns(0.99) as f64 / 1e3,
            p999_us: h.percentile_ns(0.999) as f64 / 1e3,
            max_us: h.max_ns as f64 / 1e3,
        }
    }
    fn of_samples(v: &mut [f64]) -> Self {
        if v.is_empty() {
            return Percentiles::default();
        }
        v.sort_by(f64::total_cmp);
        let q = |p: f64| v[((p * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
        Percentiles {
            n: v.len() as u64,
            p50_us: q(0.5),
            p99_us: q(0.99),
            p999_us: q(0.999),
            max_us: v[v.len() - 1],
        }
    }
}

/// Tick timing section.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct TickAudit {
    /// `"histograms"` (whole run) or `"periodic"` (only the last periodic summary: the run did
    /// not end cleanly; p50/p99.9 unknown, reported as p99).
    pub source: String,
    pub rate_hz: u32,
    pub ticks: u64,
    pub overruns: u64,
    pub skipped: u64,
    pub lateness: Percentiles,
    pub work: Percentiles,
    /// Tick work as rt-thread CPU time (no preemption); `None` when the log has none.
    pub work_cpu: Option<Percentiles>,
    pub deadline_misses: u64,
    /// The bare sleep loop on the rt thread just before the mission.
    pub bare_sleep_lateness: Option<Percentiles>,
    /// The sleep canary beside the rt thread over the whole mission.
    pub canary_lateness: Option<Percentiles>,
    /// The canary's fixed work quantum (the same instructions every tick), CPU time when the
    /// log has it, else wall time (see `canary_work_clock`): the machine's own work-time spread.
    pub canary_work: Option<Percentiles>,
    /// `"cpu"` or `"wall"`: the clock of `canary_work`.
    pub canary_work_clock: Option<String>,
    /// Steps of that quantum.
    pub canary_quantum_steps: Option<u32>,
    /// Hypervisor steal time of the whole machine during the mission (ms), when logged.
    pub steal_ms: Option<f64>,
    /// Late wakes attributed to the machine or the tick, when the log lists their times.
    pub stalls: Option<StallAttribution>,
    /// The costliest ticks with their mission phase, costliest first (real-clock logs).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub slowest: Vec<rt::report::SlowTickReport>,
}

impl TickAudit {
    /// The lateness baseline of the relative gate: the canary if the run had one.
    pub fn timing_baseline(&self) -> Option<(&'static str, &Percentiles)> {
        match (&self.canary_lateness, &self.bare_sleep_lateness) {
            (Some(c), _) => Some(("sleep-canary", c)),
            (None, Some(b)) => Some(("bare-sleep", b)),
            (None, None) => None,
        }
    }
}

/// One planner job kind.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct JobAudit {
    pub kind: String,
    pub count: u64,
    pub done: u64,
    pub budget_exhausted: u64,
    pub failed: u64,
    /// Jobs that panicked (caught on the planner thread; their plant closed `planner_fault`).
    pub panicked: u64,
    pub wall: Percentiles,
    pub quanta_max: u64,
    pub budget_ms: u64,
    pub budget_quanta: u64,
    pub over_budget: u64,
}

/// Mission time per phase group.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct PhaseAudit {
    pub group: String,
    pub total_s: f64,
    pub entries: u64,
}

/// The whole audit.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct AuditReport {
    /// `virtual` / `real` (from the log's RunInfo).
    pub clock: String,
    pub records: u64,
    pub truncated_tail: bool,
    pub corrupt_stretches: u64,
    pub undecodable: u64,
    pub ticks: Option<TickAudit>,
    pub jobs: Vec<JobAudit>,
    pub phases: Vec<PhaseAudit>,
    pub faults: BTreeMap<String, u64>,
    pub mission_s: f64,
    pub violations: Vec<String>,
}

fn kind_name(k: JobKind) -> String {
    format!("{k:?}")
}

/// Audits decoded records against `cfg`'s budgets.
pub fn audit(
    records: &[Record],
    errors: &[LogError],
    cfg: &Config,
    allow_misses: u64,
    job_tolerance: f64,
) -> AuditReport {
    let mut a = AuditReport {
        records: records.len() as u64,
        ..Default::default()
    };
    for e in errors {
        match e {
            LogError::Truncated { .. } => a.truncated_tail = true,
            LogError::Corrupt { .. } => a.corrupt_stretches += 1,
            _ => a.undecodable += 1,
        }
    }
    let mut hists: Option<&TickHistograms> = None;
    let mut canary_work: Option<&rt::flightlog::CanaryWork> = None;
    let mut late_wakes: Option<&rt::flightlog::LateWakesRecord> = None;
    let mut slow_ticks: Option<&rt::flightlog::SlowTicksRecord> = None;
    let mut last_ticks: Option<Telemetry> = None;
    let mut jobs: BTreeMap<String, (JobAudit, Vec<f64>)> = BTreeMap::new();
    let mut phase_total = [0f64; N_GROUPS];
    let mut phase_entries = [0u64; N_GROUPS];
    let mut last_phase: Option<(Phase, std::time::Duration)> = None;
    let mut last_t = std::time::Duration::ZERO;
    let mut counters: BTreeMap<String, u64> = BTreeMap::new();
    let group_index = |p: Phase| {
        let name = format!("{:?}", p.group()).to_lowercase();
        GROUP_NAMES
            .iter()
            .position(|g| *g == name)
            .unwrap_or(N_GROUPS - 1)
    };
    for r in records {
        match r {
            Record::RunInfo(i) => a.clock = i.clock.clone(),
            Record::TickHistograms(h) => hists = Some(&**h),
            Record::CanaryWork(c) => canary_work = Some(&**c),
            Record::LateWakes(w) => late_wakes = Some(&**w),
            Record::SlowTicks(w) => slow_ticks = Some(&**w),
            Record::Telemetry(t) => {
                last_t = last_t.max(rt::flightlog::telemetry_time(t));
                match *t {
                    Telemetry::Ticks { .. } => last_ticks = Some(*t),
                    Telemetry::Job {
                        kind,
                        status,
                        quanta,
                        wall_us,
                        ..
                    } => {
                        let b = cfg.budgets.for_job(kind);
                        let e = jobs.entry(kind_name(kind)).or_insert_with(|| {
                            (
                                JobAudit {
                                    kind: kind_name(kind),
                                    budget_ms: b.ms,
                                    budget_quanta: b.quanta,
                                    ..Default::default()
                                },
                                Vec::new(),
                            )
                        });
                        e.0.count += 1;
                        match status {
                            JobStatus::Done => e.0.done += 1,
                            JobStatus::BudgetExhausted => e.0.budget_exhausted += 1,
                            JobStatus::Failed => e.0.failed += 1,
                            JobStatus::Panicked => e.0.panicked += 1,
                        }
                        e.0.quanta_max = e.0.quanta_max.max(quanta);
                        e.1.push(wall_us as f64);
                        let over_ms =
                            b.ms > 0 && wall_us as f64 > job_tolerance * b.ms as f64 * 1e3;
                        let over_q =
                            b.quanta > 0 && quanta as f64 > job_tolerance * b.quanta as f64;
                        if over_ms || over_q {
                            e.0.over_budget += 1;
                        }
                    }
                    Telemetry::Phase { t, phase, .. } => {
                        if let Some((p, t0)) = last_phase {
                            let g = group_index(p);
                            phase_total[g] += t.saturating_sub(t0).as_secs_f64();
                        }
                        phase_entries[group_index(phase)] += 1;
                        last_phase = Some((phase, t));
                    }
                    Telemetry::Counters {
                        pool_exhausted,
                        jobs_full,
                        captures_full,
                        telemetry_dropped,
                        safety_refusals,
                        watchdog_trips,
                        ..
                    } => {
                        for (k, v) in [
                            ("pool_exhausted", pool_exhausted),
                            ("jobs_full", jobs_full),
                            ("captures_full", captures_full),
                            ("telemetry_dropped", telemetry_dropped),
                            ("safety_refusals", safety_refusals),
                            ("watchdog_trips", watchdog_trips),
                        ] {
                            let e = counters.entry(k.to_string()).or_insert(0);
                            *e = (*e).max(v);
                        }
                    }
                    _ => {}
                }
            }
            Record::DriverCounters(d) => {
                for (k, v) in &d.counters {
                    let e = counters.entry(format!("{}.{}", d.driver, k)).or_insert(0);
                    *e = (*e).max(*v);
                }
            }
            Record::Summary(s) => {
                for (k, v) in &s.faults {
                    let e = counters.entry(k.clone()).or_insert(0);
                    *e = (*e).max(*v);
                }
                let e = counters.entry("telemetry_dropped".into()).or_insert(0);
                *e = (*e).max(s.telemetry_dropped);
                last_t = last_t.max(s.t);
            }
            _ => {}
        }
    }
    if let Some((p, t0)) = last_phase {
        phase_total[group_index(p)] += last_t.saturating_sub(t0).as_secs_f64();
    }
    a.mission_s = last_t.as_secs_f64();
    let miss_ns = u64::from(cfg.executor.deadline_miss_us) * 1000;
    // The canary's CPU-time histogram when the log has one, else its wall-time one.
    let canary_hist = canary_work.map(|c| {
        if c.work_cpu.n > 0 {
            (&c.work_cpu, "cpu")
        } else {
            (&c.work, "wall")
        }
    });
    a.ticks = if let Some(h) = hists {
        Some(TickAudit {
            source: "histograms".into(),
            rate_hz: h.rate_hz,
            ticks: h.ticks,
            overruns: h.overruns,
            skipped: h.skipped,
            lateness: Percentiles::of_hist(&h.lateness),
            work: Percentiles::of_hist(&h.work),
            work_cpu: (h.work_cpu.n > 0).then(|| Percentiles::of_hist(&h.work_cpu)),
            deadline_misses: h.lateness.count_at_least_ns(miss_ns),
            bare_sleep_lateness: h.bare_sleep.as_ref().map(Percentiles::of_hist),
            canary_lateness: h.bare_sleep_concurrent.as_ref().map(Percentiles::of_hist),
            canary_work: canary_hist.map(|(h, _)| Percentiles::of_hist(h)),
            canary_work_clock: canary_hist.map(|(_, clock)| clock.to_string()),
            canary_quantum_steps: canary_work.map(|c| c.quantum_steps),
            steal_ms: canary_work.and_then(|c| c.steal_ms),
            stalls: late_wakes.map(|w| {
                // The tick's own work: its thread CPU time where logged (a stall that hits
                // inside a tick stretches its wall time, not its CPU time).
                let own_work = if h.work_cpu.n > 0 {
                    &h.work_cpu
                } else {
                    &h.work
                };
                crate::stall_attribution::attribute(
                    w,
                    std::time::Duration::from_nanos(own_work.max_ns),
                )
            }),
            slowest: slow_ticks.map_or_else(Vec::new, |w| {
                w.ticks
                    .iter()
                    .map(rt::report::SlowTickReport::from)
                    .collect()
            }),
        })
    } else if let Some(Telemetry::Ticks {
        ticks,
        overruns,
        skipped,
        work_p99_ns,
        work_max_ns,
        late_p99_ns,
        late_max_ns,
        ..
    }) = last_ticks
    {
        let p = |p99: u64, max: u64| Percentiles {
            n: ticks,
            p50_us: f64::NAN,
            p99_us: p99 as f64 / 1e3,
            p999_us: f64::NAN,
            max_us: max as f64 / 1e3,
        };
        Some(TickAudit {
            source: "periodic".into(),
            rate_hz: cfg.executor.rate_hz,
            ticks,
            overruns,
            skipped,
            lateness: p(late_p99_ns, late_max_ns),
            work: p(work_p99_ns, work_max_ns),
            work_cpu: None,
            deadline_misses: u64::from(late_max_ns >= miss_ns),
            bare_sleep_lateness: None,
            canary_lateness: None,
            canary_work: None,
            canary_work_clock: None,
            canary_quantum_steps: None,
            steal_ms: None,
            stalls: None,
            slowest: Vec::new(),
        })
    } else {
        None
    };
    a.jobs = jobs
        .into_values()
        .map(|(mut j, mut w)| {
            j.wall = Percentiles::of_samples(&mut w);
            j
        })
        .collect();
    a.phases = (0..N_GROUPS)
        .filter(|g| phase_entries[*g] > 0)
        .map(|g| PhaseAudit {
            group: GROUP_NAMES[g].to_string(),
            total_s: phase_total[g],
            entries: phase_entries[g],
        })
        .collect();
    a.faults = counters;

    // violations
    if let Some(t) = &a.ticks {
        let budget = f64::from(cfg.executor.tick_work_budget_us);
        let w = if t.work.p999_us.is_nan() {
            t.work.p99_us
        } else {
            t.work.p999_us
        };
        if w > budget {
            a.violations.push(format!(
                "tick work p99.9 {w:.1} us > executor.tick_work_budget_us {budget}"
            ));
        }
        if t.deadline_misses > allow_misses {
            a.violations.push(format!(
                "{} ticks woke >= executor.deadline_miss_us {} us late (allowed {allow_misses})",
                t.deadline_misses, cfg.executor.deadline_miss_us
            ));
        }
    } else {
        a.violations
            .push("no tick timing in the log (no TickHistograms / Ticks records)".into());
    }
    for j in &a.jobs {
        if j.over_budget > 0 {
            a.violations.push(format!(
                "planner job {}: {} of {} runs over {job_tolerance} x budget (ms {}, quanta {}); max {:.1} ms",
                j.kind,
                j.over_budget,
                j.count,
                j.budget_ms,
                j.budget_quanta,
                j.wall.max_us / 1e3
            ));
        }
    }
    if let Some(d) = a.faults.get("telemetry_dropped").filter(|d| **d > 0) {
        a.violations
            .push(format!("{d} telemetry records dropped (log queue full)"));
    }
    if a.corrupt_stretches > 0 || a.undecodable > 0 {
        a.violations.push(format!(
            "log damage: {} corrupt stretches, {} undecodable records",
            a.corrupt_stretches, a.undecodable
        ));
    }
    a
}

fn fmt_p(p: &Percentiles) -> String {
    let f = |x: f64| {
        if x.is_nan() {
            "-".to_string()
        } else {
            format!("{x:.1}")
        }
    };
    format!(
        "p50 {} | p99 {} | p99.9 {} | max {} us",
        f(p.p50_us),
        f(p.p99_us),
        f(p.p999_us),
        f(p.max_us)
    )
}

/// Human-readable audit.
pub fn render(a: &AuditReport) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "records: {}{}{}",
        a.records,
        if a.truncated_tail {
            " (truncated tail: the run did not end cleanly)"
        } else {
            ""
        },
        if a.corrupt_stretches > 0 {
            format!(", {} corrupt stretches skipped", a.corrupt_stretches)
        } else {
            String::new()
        }
    );
    let _ = writeln!(s, "mission time: {:.1} s", a.mission_s);
    if let Some(t) = &a.ticks {
        let _ = writeln!(
            s,
            "ticks ({}): {} at {} Hz, overruns {}, skipped {}, deadline misses {}",
            t.source, t.ticks, t.rate_hz, t.overruns, t.skipped, t.deadline_misses
        );
        let _ = writeln!(s, "  lateness  {}", fmt_p(&t.lateness));
        let _ = writeln!(s, "  work      {}", fmt_p(&t.work));
        if let Some(c) = &t.work_cpu {
            let _ = writeln!(s, "  work CPU  {} (rt-thread CPU time)", fmt_p(c));
        }
        if let Some(c) = &t.canary_work {
            let _ = writeln!(
                s,
                "  canary work {} (thread {} time of one fixed {}-step quantum per tick: the \
                 machine's own spread)",
                fmt_p(c),
                if t.canary_work_clock.as_deref() == Some("cpu") {
                    "CPU"
                } else {
                    "wall"
                },
                t.canary_quantum_steps.unwrap_or(0)
            );
        }
        if let Some(ms) = t.steal_ms {
            let _ = writeln!(
                s,
                "  hypervisor steal during the mission {ms:.0} ms (/proc/stat, all CPUs): time the \
                 host took the virtual CPUs, counted inside ticks as their own work"
            );
        }
        if let Some(b) = &t.bare_sleep_lateness {
            let _ = writeln!(s, "  bare sleep lateness (before the mission) {}", fmt_p(b));
        }
        if let Some(c) = &t.canary_lateness {
            let _ = writeln!(
                s,
                "  sleep canary lateness (during the mission) {}",
                fmt_p(c)
            );
        }
        if let Some(st) = &t.stalls {
            let _ = writeln!(
                s,
                "  late wakes >= deadline_miss_us: {} ({} released together with a sleep-canary \
                 stall: the machine; {} the rt thread's own){}",
                st.rt_late_wakes,
                st.host_stalls,
                st.own,
                st.not_attributed
                    .as_ref()
                    .map(|w| format!(" [not attributed: {w}]"))
                    .unwrap_or_default()
            );
            for (t_s, late_ms, host) in &st.worst {
                let _ = writeln!(
                    s,
                    "    due at {t_s:.3} s, {late_ms:.1} ms late{}",
                    if *host { " (host stall)" } else { "" }
                );
            }
        }
        if !t.slowest.is_empty() {
            let _ = writeln!(
                s,
                "  costliest ticks (rt-thread CPU time, else wall), by phase:"
            );
            for k in t.slowest.iter().take(5) {
                let phase = k.phase_label();
                let cpu = k
                    .work_cpu_us
                    .map_or("-".to_string(), |c| format!("{c:.1} us CPU, "));
                let _ = writeln!(
                    s,
                    "    tick {} at {:.3} s: {cpu}{:.1} us wall, {phase}",
                    k.index, k.at_s, k.work_us
                );
            }
        }
        if let Some((name, b)) = t.timing_baseline() {
            if b.p99_us > 0.0 {
                let _ = writeln!(
                    s,
                    "  lateness p99 / {name} p99 = {:.2} (issue 6 target <= 2)",
                    t.lateness.p99_us / b.p99_us
                );
            }
        }
    }
    if a.clock == "virtual" {
        let _ = writeln!(
            s,
            "  (virtual clock: wall-clock tick and job times are kept out of the log so it is \
             deterministic; report.json has the measured tick timing)"
        );
    }
    if !a.jobs.is_empty() {
        let _ = writeln!(s, "planner jobs (wall time; budget ms / quanta):");
        for j in &a.jobs {
            let _ = writeln!(
                s,
                "  {:<15} n {:>4} (done {}, budget-exhausted {}, failed {}, panicked {}) p50 {:.1} ms, max {:.1} ms, quanta max {} | budget {} ms / {} q | over {}",
                j.kind,
                j.count,
                j.done,
                j.budget_exhausted,
                j.failed,
                j.panicked,
                j.wall.p50_us / 1e3,
                j.wall.max_us / 1e3,
                j.quanta_max,
                j.budget_ms,
                j.budget_quanta,
                j.over_budget
            );
        }
    }
    if !a.phases.is_empty() {
        let _ = writeln!(s, "mission phases:");
        for p in &a.phases {
            let _ = writeln!(
                s,
                "  {:<13} {:>8.1} s ({} entries)",
                p.group, p.total_s, p.entries
            );
        }
    }
    let (mission, driver) = rt::report::split_driver_counters(&a.faults);
    if !mission.is_empty() {
        let _ = writeln!(s, "faults:");
        for (k, v) in mission {
            let _ = writeln!(s, "  {k}: {v}");
        }
    }
    if !driver.is_empty() {
        let _ = writeln!(
            s,
            "driver counters (faults, activity and *_last / *_max gauges):"
        );
        for (k, v) in driver {
            let _ = writeln!(s, "  {k}: {v}");
        }
    }
    if a.violations.is_empty() {
        let _ = writeln!(s, "audit: PASS");
    } else {
        let _ = writeln!(s, "audit: FAIL");
        for v in &a.violations {
            let _ = writeln!(s, "  violation: {v}");
        }
    }
    s
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let all = FlightLogReader::read_all(&args.log)
        .with_context(|| format!("reading {}", args.log.display()))?;
    let cfg = match &args.config {
        Some(p) => rt::config::load(p)?,
        None => all
            .records
            .iter()
            .find_map(|r| match r {
                Record::EffectiveConfig(s) => Some(Config::from_toml_str(s)),
                _ => None,
            })
            .unwrap_or_else(|| Ok(Config::default()))
            .context("the log's effective config does not validate; pass --config")?,
    };
    let mut a = audit(
        &all.records,
        &all.errors,
        &cfg,
        args.allow_misses,
        args.job_tolerance,
    );
    if args.excuse_host_stalls {
        excuse_host_stalls(&mut a, args.allow_misses, cfg.executor.deadline_miss_us);
    }
    if args.timing == TimingGate::Relative {
        relative_timing(&mut a, args.lateness_ratio);
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&a)?);
    } else {
        print!("{}", render(&a));
    }
    if a.violations.is_empty() {
        Ok(())
    } else {
        anyhow::bail!("{} budget violation(s)", a.violations.len())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn hists(work_us: u64, late_us: u64) -> TickHistograms {
        let mut l = rt::exec::Histogram::new();
        let mut w = rt::exec::Histogram::new();
        for k in 0..10_000u64 {
            l.record(Duration::from_micros(5 + k % 20));
            w.record(Duration::from_micros(3 + k % 10));
        }
        l.record(Duration::from_micros(late_us));
        w.record(Duration::from_micros(work_us));
        TickHistograms {
            rate_hz: 500,
            ticks: 10_001,
            overruns: 0,
            skipped: 0,
            lateness: HistogramRecord::from_exec(&l),
            work: HistogramRecord::from_exec(&w),
            work_cpu: HistogramRecord::from_exec(&w),
            bare_sleep: None,
            bare_sleep_concurrent: None,
        }
    }

    fn job(kind: JobKind, status: JobStatus, wall_us: u64) -> Record {
        Record::Telemetry(Telemetry::Job {
            t: Duration::from_millis(1),
            kind,
            status,
            quanta: 10,
            wall_us,
        })
    }

    #[test]
    fn clean_log_passes() {
        let cfg = Config::default();
        let recs = vec![
            Record::TickHistograms(Box::new(hists(20, 30))),
            job(JobKind::Segment, JobStatus::Done, 1_000_000),
        ];
        let a = audit(&recs, &[], &cfg, 0, 1.25);
        assert!(a.violations.is_empty(), "{:?}", a.violations);
        let t = a.ticks.unwrap();
        assert!(t.work.p50_us >= 7.0 && t.work.p50_us <= 9.0, "{:?}", t.work);
        assert_eq!(t.work.max_us, 20.0);
        assert_eq!(a.jobs[0].budget_ms, cfg.budgets.segment.ms);
    }

    #[test]
    fn budget_violations_fail_the_audit() {
        let mut cfg = Config::default();
        cfg.executor.tick_work_budget_us = 8;
        let recs = vec![
            Record::TickHistograms(Box::new(hists(20, 5_000))),
            // segment budget 5000 ms; 7 s is over 1.25x
            job(JobKind::Segment, JobStatus::BudgetExhausted, 7_000_000),
        ];
        let a = audit(&recs, &[], &cfg, 0, 1.25);
        let v = a.violations.join("\n");
        assert!(v.contains("tick work p99.9"), "{v}");
        assert!(v.contains("deadline_miss_us"), "{v}");
        assert!(v.contains("planner job Segment"), "{v}");
        assert_eq!(a.ticks.unwrap().deadline_misses, 1);
        assert_eq!(a.jobs[0].budget_exhausted, 1);
        // the late tick is tolerated when allowed
        let a = audit(&recs, &[], &cfg, 1, 10.0);
        assert_eq!(a.violations.len(), 1, "{:?}", a.violations);
    }

    #[test]
    fn the_canary_work_quantum_is_reported_beside_the_tick_work() {
        let cfg = Config::default();
        let mut cpu = rt::exec::Histogram::new();
        let mut wall = rt::exec::Histogram::new();
        for k in 0..2_000u64 {
            cpu.record(Duration::from_micros(if k < 1_990 { 4 } else { 150 }));
            wall.record(Duration::from_micros(if k < 1_990 { 5 } else { 900 }));
        }
        let canary = |cpu: &rt::exec::Histogram| {
            Record::CanaryWork(Box::new(rt::flightlog::CanaryWork {
                quantum_steps: 2048,
                work: HistogramRecord::from_exec(&wall),
                work_cpu: HistogramRecord::from_exec(cpu),
                steal_ms: Some(1234.0),
            }))
        };
        let recs = [
            Record::TickHistograms(Box::new(hists(20, 30))),
            canary(&cpu),
        ];
        let a = audit(&recs, &[], &cfg, 0, 1.25);
        let t = a.ticks.as_ref().unwrap();
        // CPU time when the log has it: p50 in the 4 us bucket, the tail in the 150 us one.
        let c = t.canary_work.as_ref().unwrap();
        assert!(
            c.p50_us <= 5.0 && c.p999_us >= 150.0 && c.max_us < 200.0,
            "{c:?}"
        );
        assert_eq!(t.canary_quantum_steps, Some(2048));
        assert_eq!(t.canary_work_clock.as_deref(), Some("cpu"));
        assert_eq!(t.steal_ms, Some(1234.0));
        assert!(render(&a).contains("steal during the mission 1234 ms"));
        assert!(render(&a).contains("canary work"), "{}", render(&a));
        // Without CPU time, the wall time.
        let recs = [
            Record::TickHistograms(Box::new(hists(20, 30))),
            canary(&rt::exec::Histogram::new()),
        ];
        let a = audit(&recs, &[], &cfg, 0, 1.25);
        let t = a.ticks.unwrap();
        assert!(t.canary_work.unwrap().max_us >= 900.0);
        assert_eq!(t.canary_work_clock.as_deref(), Some("wall"));
        // A log without the record (older runs, virtual clock) reports none.
        let recs = [Record::TickHistograms(Box::new(hists(20, 30)))];
        assert!(audit(&recs, &[], &cfg, 0, 1.25)
            .ticks
            .unwrap()
            .canary_work
            .is_none());
    }

    /// A lateness histogram whose p99 is about `p99_us` (1 % of 10,000 samples at that value).
    fn lateness_hist(p99_us: u64) -> HistogramRecord {
        let mut h = rt::exec::Histogram::new();
        for k in 0..10_000u64 {
            let us = if k < 9_850 { 20 } else { p99_us };
            h.record(Duration::from_micros(us));
        }
        HistogramRecord::from_exec(&h)
    }

    #[test]
    fn relative_gate_uses_the_canary_when_the_log_has_one() {
        let cfg = Config::default();
        let gate = |h: &TickHistograms| {
            let recs = [Record::TickHistograms(Box::new(h.clone()))];
            let mut a = audit(&recs, &[], &cfg, 100, 1.25);
            relative_timing(&mut a, 2.0);
            a.violations
        };
        let mut h = hists(20, 30);
        h.lateness = lateness_hist(4_000);
        // Quiet before the mission, busy during it: only the pre-mission loop -> violation.
        h.bare_sleep = Some(lateness_hist(900));
        let v = gate(&h);
        assert_eq!(v.len(), 1, "{v:?}");
        assert!(v[0].contains("bare-sleep"), "{v:?}");
        // The canary saw the same load as the rt thread: within 2x -> pass.
        h.bare_sleep_concurrent = Some(lateness_hist(3_000));
        let v = gate(&h);
        assert!(v.is_empty(), "{v:?}");
        // ... and the gate still fails a tick that is late on its own account.
        h.bare_sleep_concurrent = Some(lateness_hist(1_500));
        let v = gate(&h);
        assert_eq!(v.len(), 1, "{v:?}");
        assert!(v[0].contains("sleep-canary"), "{v:?}");
    }

    #[test]
    fn host_stalls_are_shown_and_only_excused_when_asked() {
        let cfg = Config::default();
        let ms = Duration::from_millis;
        let late = |canary_woke_ms: u64| {
            Record::LateWakes(Box::new(rt::flightlog::LateWakesRecord {
                rt: rt::flightlog::LateWakeList {
                    threshold: ms(1),
                    kept: vec![(ms(100), ms(5))],
                    total: 1,
                },
                canary: Some(rt::flightlog::LateWakeList {
                    threshold: Duration::from_micros(200),
                    kept: vec![(ms(101), ms(canary_woke_ms - 101))],
                    total: 1,
                }),
            }))
        };
        let gate = |recs: &[Record]| {
            let mut a = audit(recs, &[], &cfg, 0, 1.25);
            let strict = a.violations.clone();
            excuse_host_stalls(&mut a, 0, cfg.executor.deadline_miss_us);
            (strict, a)
        };
        // One tick woke 5 ms late (at 105 ms); the canary came out of the same stall at 105 ms.
        let (strict, a) = gate(&[
            Record::TickHistograms(Box::new(hists(20, 5_000))),
            late(105),
        ]);
        assert_eq!(strict.len(), 1, "{strict:?}");
        assert!(a.violations.is_empty(), "{:?}", a.violations);
        let st = a.ticks.as_ref().unwrap().stalls.as_ref().unwrap();
        assert_eq!((st.host_stalls, st.own), (1, 0));
        assert!(render(&a).contains("1 released together with a sleep-canary stall"));
        // The canary's stall ended 4 ms earlier: the late wake is the tick's own.
        let (_, a) = gate(&[
            Record::TickHistograms(Box::new(hists(20, 5_000))),
            late(102),
        ]);
        assert_eq!(a.violations.len(), 1, "{:?}", a.violations);
        assert!(a.violations[0].contains("not counting 0 host stalls"));
        // A stall inside a tick stretches its wall time (3 ms here), not its CPU time: the
        // attribution still holds.
        let mut h = hists(20, 5_000);
        let mut w = rt::exec::Histogram::new();
        w.record(Duration::from_millis(3));
        h.work = HistogramRecord::from_exec(&w);
        let (_, a) = gate(&[Record::TickHistograms(Box::new(h)), late(105)]);
        assert!(
            a.violations.iter().all(|v| !v.contains("ticks woke")),
            "{:?}",
            a.violations
        );
        // An older log without late-wake times keeps the strict count.
        let (_, a) = gate(&[Record::TickHistograms(Box::new(hists(20, 5_000)))]);
        assert_eq!(a.violations.len(), 1, "{:?}", a.violations);
    }

    #[test]
    fn the_costliest_ticks_are_listed_with_their_phase() {
        let cfg = Config::default();
        let us = Duration::from_micros;
        let entry =
            |index: u64, cpu_us: u64, before: Phase, after: Phase| rt::flightlog::SlowTickEntry {
                index,
                at: Duration::from_millis(2 * index),
                work: us(cpu_us + 40),
                work_cpu: Some(us(cpu_us)),
                phase_before: Some(before),
                phase_after: Some(after),
            };
        let recs = [
            Record::TickHistograms(Box::new(hists(20, 30))),
            Record::SlowTicks(Box::new(rt::flightlog::SlowTicksRecord {
                ticks: vec![
                    entry(28_071, 1_527, Phase::Stage2Merge, Phase::Stage2Rank),
                    entry(120, 230, Phase::DriveRow, Phase::DriveRow),
                ],
            })),
        ];
        let a = audit(&recs, &[], &cfg, 0, 1.25);
        let t = a.ticks.as_ref().unwrap();
        assert_eq!(t.slowest.len(), 2);
        assert_eq!(t.slowest[0].phase_after, "stage2_rank");
        let text = render(&a);
        assert!(
            text.contains("tick 28071 at 56.142 s: 1527.0 us CPU, 1567.0 us wall, stage2_merge -> stage2_rank"),
            "{text}"
        );
        assert!(
            text.contains("tick 120 at 0.240 s: 230.0 us CPU, 270.0 us wall, drive_row\n"),
            "{text}"
        );
        // a log without the record (virtual clock, older logs): nothing listed
        let a = audit(&recs[..1], &[], &cfg, 0, 1.25);
        assert!(a.ticks.unwrap().slowest.is_empty());
    }

    #[test]
    fn missing_timing_and_drops_are_violations() {
        let cfg = Config::default();
        let recs = vec![Record::Telemetry(Telemetry::Counters {
            t: Duration::from_secs(2),
            pool_exhausted: 0,
            jobs_full: 1,
            captures_full: 0,
            telemetry_dropped: 3,
            safety_refusals: 0,
            watchdog_trips: 2,
        })];
        let a = audit(&recs, &[], &cfg, 0, 1.25);
        assert_eq!(a.faults["watchdog_trips"], 2);
        assert_eq!(a.violations.len(), 2, "{:?}", a.violations);
        assert!((a.mission_s - 2.0).abs() < 1e-9);
        // A driver's own counters (activity, gauges) are listed apart from the mission's faults.
        let mut recs = recs;
        recs.push(Record::DriverCounters(rt::flightlog::DriverCounters {
            t: Duration::from_secs(2),
            driver: "aruco".into(),
            counters: vec![("detect_us_max".into(), 9000), ("frames".into(), 40)],
        }));
        let text = render(&audit(&recs, &[], &cfg, 0, 1.25));
        let at = |needle: &str| {
            text.find(needle)
                .unwrap_or_else(|| panic!("{needle}: {text}"))
        };
        assert!(at("faults:") < at("watchdog_trips: 2"));
        assert!(at("watchdog_trips: 2") < at("driver counters"));
        assert!(at("driver counters") < at("aruco.detect_us_max: 9000"));
    }

    #[test]
    fn phase_durations_accumulate_per_group() {
        let cfg = Config::default();
        let ph = |ms: u64, phase: Phase| {
            Record::Telemetry(Telemetry::Phase {
                t: Duration::from_millis(ms),
                plant: None,
                marker_id: None,
                phase,
                note: rt::telemetry::Note::None,
            })
        };
        let recs = vec![
            ph(0, Phase::DriveRow),
            ph(2000, Phase::Sweep),
            ph(5000, Phase::DriveRow),
            ph(6000, Phase::EndOfRow),
            Record::TickHistograms(Box::new(hists(5, 5))),
        ];
        let a = audit(&recs, &[], &cfg, 0, 1.25);
        let get = |g: &str| a.phases.iter().find(|p| p.group == g).unwrap().total_s;
        assert!((get("drive") - 3.0).abs() < 1e-9, "{:?}", a.phases);
        assert!((get("localization") - 3.0).abs() < 1e-9, "{:?}", a.phases);
    }
}
