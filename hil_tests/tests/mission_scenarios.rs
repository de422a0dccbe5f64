//! Issue 7 mission scenarios through `rt::run`: 1 (whole row over the loopback rig: the real
//! TM5 / UGV drivers against the mock peers), 2 at mission level (UGV peer dies mid-drive),
//! 8 (camera returns empty frames), 9 (planner budget exhausted) and 10 (process killed
//! mid-mission), 11-15 (stop requests, refused rt set-up), 16 (a planner job panics) and 17 (the
//! camera driver panics on a capture), 19 (a worker thread dies), 20 (the mission step panics).
//! Scenarios 2-7 at the driver level are in `driver_faults.rs`.
//!
//! Scenarios 8-10 run the simulated rig on the virtual clock (deterministic and fast); 1 runs in
//! real time. Every scenario checks: no panic, bounded waits, a complete flight log that shows
//! the fault.

use rt::config::{ClockKind, Config, HalKind};
use rt::flightlog::{FlightLogReader, LogError, Record};
use rt::queues::{JobKind, JobStatus};
use rt::report::PlantOutcome;
use rt::run::{run, RunRequest, RunResult};
use rt::telemetry::Telemetry;
use std::path::PathBuf;
use std::time::{Duration, Instant};

fn out_dir(name: &str) -> PathBuf {
    // Set by cargo at compile time for integration tests (`<target>/tmp`).
    let base = option_env!("CARGO_TARGET_TMPDIR")
        .map(PathBuf::from)
        .unwrap_or_else(std::env::temp_dir);
    let d = base.join(format!("hil-{name}"));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// A small simulated row on the virtual clock, without figures.
fn sim_config(plants: u32, seed: u64) -> Config {
    let mut c = Config::small_test_row(plants, seed);
    c.output.figures = false;
    c
}

fn run_req(req: RunRequest) -> RunResult {
    run(req, Box::new(|l: &str| eprintln!("{l}"))).expect("mission runs")
}

fn read_log(res: &RunResult) -> Vec<Record> {
    let all = FlightLogReader::read_all(&res.log_path).expect("flight log opens");
    assert!(all.errors.is_empty(), "log errors {:?}", all.errors);
    assert!(matches!(
        all.records.first(),
        Some(Record::EffectiveConfig(_))
    ));
    assert!(matches!(all.records.last(), Some(Record::Summary(_))));
    all.records
}

fn plant_records(recs: &[Record]) -> Vec<&rt::report::PlantReport> {
    recs.iter()
        .filter_map(|r| match r {
            Record::Plant(p) => Some(&**p),
            _ => None,
        })
        .collect()
}

/// Scenario 1: a whole row over loopback — every plant phenotyped; the results match the
/// in-process simulation of the same row (same seed) within tolerance. The log is kept in
/// `<target>/tmp/hil-loopback-row/flight.log` for `.ci/run`'s `phenotool audit`.
#[test]
fn s1_whole_row_over_loopback_matches_the_in_process_simulation() {
    let plants = 2;
    // executor.rt stays as in loopback.toml (SCHED_FIFO + mlockall requested; the log's RunInfo
    // says what was granted).
    let mut lb = loopback_config(plants);
    assert_eq!((lb.hal, lb.clock), (HalKind::Loopback, ClockKind::Real));
    // Shared CI machines starve the peers' threads now and then; the 100 ms default feedback
    // limit is exercised by scenario 2 against the driver directly.
    lb.watchdogs.ugv_feedback.limit_ms = 400;
    lb.watchdogs.arm_state.limit_ms = 1000;
    lb.executor.bare_sleep_baseline_ticks = 500;
    // The default camera resolution (not the fast tests' 212x120) for both runs: at 212x120 plant
    // 0's top leaf tip is seen or missed depending on whether Stage 2 runs, and a few cm of
    // real-time stop-position difference flips that (0.756 vs 0.667 m in one CI run).
    let full_res = |c: &mut Config| {
        let d = Config::default();
        c.sim.camera_width = d.sim.camera_width;
        c.sim.camera_height = d.sim.camera_height;
        c.pools.frame_capacity_points = d.sim.camera_width * d.sim.camera_height;
    };
    full_res(&mut lb);
    let dir = out_dir("loopback-row");
    let t0 = Instant::now();
    let res_lb = run_req(RunRequest::new(lb, dir.clone()));
    eprintln!("loopback row: {:.1} s wall", t0.elapsed().as_secs_f64());
    let mut sim = sim_config(plants, 1);
    full_res(&mut sim);
    let res_sim = run_req(RunRequest::new(sim, out_dir("loopback-row-sim")));

    let recs = read_log(&res_lb);
    let counters: Vec<_> = recs
        .iter()
        .filter_map(|r| match r {
            Record::DriverCounters(c) => Some(c),
            _ => None,
        })
        .collect();
    assert!(
        counters.iter().any(|c| c.driver == "tm5") && counters.iter().any(|c| c.driver == "ugv"),
        "driver counters of both real drivers are logged"
    );
    // A real-clock run lists its late wakes (rt thread and canary) for the audit's stall
    // attribution: every deadline miss the histogram counts is in the list's total.
    let late = recs
        .iter()
        .find_map(|r| match r {
            Record::LateWakes(w) => Some(&**w),
            _ => None,
        })
        .expect("a LateWakes record on the real clock");
    let hist = recs
        .iter()
        .find_map(|r| match r {
            Record::TickHistograms(h) => Some(&**h),
            _ => None,
        })
        .expect("tick histograms");
    // executor.deadline_miss_us is the default 1000; the canary lists down to a fifth of it.
    assert_eq!(late.rt.threshold, std::time::Duration::from_millis(1));
    let canary = late.canary.as_ref().expect("the sleep canary ran");
    assert_eq!(canary.threshold, std::time::Duration::from_micros(200));
    assert!(late.rt.total >= hist.lateness.count_at_least_ns(1_000_000));
    assert!(late.rt.kept.len() as u64 <= late.rt.total);
    assert!(late.rt.kept.iter().all(|(_, l)| *l >= late.rt.threshold));
    // The costliest ticks are listed with their phase; the first is the histogram's max.
    let slow = recs
        .iter()
        .find_map(|r| match r {
            Record::SlowTicks(s) => Some(&s.ticks),
            _ => None,
        })
        .expect("a SlowTicks record on the real clock");
    assert_eq!(slow.len(), rt::exec::slow_ticks::SLOW_TICKS_CAP);
    let cost = |t: &rt::flightlog::SlowTickEntry| t.work_cpu.unwrap_or(t.work);
    assert!(slow.windows(2).all(|w| cost(&w[0]) >= cost(&w[1])));
    assert!(slow
        .iter()
        .all(|t| t.phase_before.is_some() && t.phase_after.is_some()));
    let top_ns = cost(&slow[0]).as_nanos() as u64;
    let hist_max = if hist.work_cpu.n > 0 {
        hist.work_cpu.max_ns
    } else {
        hist.work.max_ns
    };
    assert_eq!(top_ns, hist_max, "{:?}", slow[0]);
    let tm_last = counters.iter().rev().find(|c| c.driver == "tm5").unwrap();
    let scripts_ok = tm_last
        .counters
        .iter()
        .find(|(k, _)| k == "ln_scripts_ok")
        .map_or(0, |(_, v)| *v);
    assert!(
        scripts_ok > 10,
        "the arm moved through Listen Node scripts ({scripts_ok} ok)"
    );

    let lb_plants = &res_lb.report.plants;
    let sim_plants = &res_sim.report.plants;
    assert_eq!(lb_plants.len(), plants as usize, "every plant reported");
    assert_eq!(plant_records(&recs).len(), plants as usize);
    for p in lb_plants {
        eprintln!(
            "loopback {} {:?} h={:?} truth={:?}",
            p.id, p.status, p.height_m, p.truth
        );
        assert_eq!(p.status, PlantOutcome::Done, "plant {} phenotyped", p.id);
        let s = sim_plants
            .iter()
            .find(|s| s.marker_id == p.marker_id)
            .expect("same plant in the simulation");
        assert_eq!(s.status, PlantOutcome::Done);
        let (hl, hs) = (p.height_m.unwrap(), s.height_m.unwrap());
        assert!(
            (hl - hs).abs() <= 0.03,
            "plant {}: height over loopback {hl:.3} m vs in-process {hs:.3} m",
            p.id
        );
        let t = p.truth.as_ref().unwrap();
        // Sanity only: accuracy is issue 6's (rt/tests/sim_row.rs, the default row). At this test
        // camera's 212x120, plant 0's top leaf tip (0.773 m) is missed when the stem is accepted
        // after Stage 1 (no Stage-2 views): 0.667 m, the in-process simulation reads the same.
        assert!(
            (hl - t.height_m).abs() <= 0.12,
            "plant {}: loopback height {hl:.3} vs truth {:.3}",
            p.id,
            t.height_m
        );
    }
    assert_eq!(res_lb.report.ended, "end_of_row");
}

/// A 1-plant loopback config from `config/loopback.toml` with the fast test camera.
fn loopback_config(plants: u32) -> Config {
    let file = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/loopback.toml");
    let mut lb = rt::config::load(file).expect("config/loopback.toml loads");
    let fast = sim_config(plants, 1);
    lb.sim = fast.sim.clone();
    lb.mission.max_plants = plants;
    lb.pools = fast.pools.clone();
    lb.mission.write_clouds = false;
    lb.output = fast.output.clone();
    lb
}

/// Scenario 2 at mission level: the UGV peer dies for 1 s while the UGV drives along the row.
/// The mission's feedback watchdog (default 100 ms limit, reaction SafeStop) trips, the UGV is
/// stopped and no drive is commanded while the peer is gone; when the feedback is back the
/// mission recovers and the row ends normally. Everything is in the flight log.
#[test]
fn s2_mission_ugv_peer_dies_mid_drive_safe_stop_then_resume() {
    let mut cfg = loopback_config(1);
    cfg.executor.bare_sleep_baseline_ticks = 0;
    assert_eq!(cfg.watchdogs.ugv_feedback.limit_ms, 100);
    // Driving starts ~3 s into the mission (arm to the travel pose first) and lasts ~3 s.
    let (at_ms, for_ms) = (4500u64, 1000u64);
    let mut req = RunRequest::new(cfg, out_dir("s2-mission"));
    req.loopback_faults.ugv = hil_tests::FaultPlan {
        events: vec![hil_tests::FaultEvent::at(
            at_ms,
            hil_tests::Fault::Disconnect {
                channel: hil_tests::Channel::Can,
            },
        )
        .for_ms(for_ms)],
    };
    let res = run_req(req);
    let recs = read_log(&res);
    let phases: Vec<(Duration, rt::mission::phase::Phase, rt::telemetry::Note)> = recs
        .iter()
        .filter_map(|r| match r {
            Record::Telemetry(Telemetry::Phase { t, phase, note, .. }) => Some((*t, *phase, *note)),
            _ => None,
        })
        .collect();
    use rt::mission::phase::Phase;
    // The trip caused by the dead peer (others may come from a loaded machine).
    let window = (
        // The peers start ~0.5-1 s before the mission clock (rig set-up), so the window is wide.
        Duration::from_millis(at_ms.saturating_sub(1500)),
        Duration::from_millis(at_ms + for_ms + 500),
    );
    let trip = phases
        .iter()
        .find(|(t, p, n)| {
            *p == Phase::SafeStop
                && matches!(
                    n,
                    rt::telemetry::Note::Watchdog(rt::watchdog::WatchdogTrip::UgvFeedback { .. })
                )
                && *t >= window.0
                && *t <= window.1
        })
        .copied()
        .expect("the feedback watchdog tripped while the peer was dead");
    eprintln!("SafeStop at {:.3} s: {:?}", trip.0.as_secs_f64(), trip.2);
    // After the trip: no drive until the peer is back (the next DriveRow comes after it).
    let resumed = phases
        .iter()
        .find(|(t, p, _)| *t > trip.0 && *p == Phase::DriveRow)
        .map(|(t, _, _)| *t);
    if let Some(r) = resumed {
        assert!(
            r >= Duration::from_millis(at_ms + for_ms) - Duration::from_millis(300),
            "drive resumed at {r:?} while the peer was still dead"
        );
    }
    // While the peer is dead the logged speed is its last (stale) report; once it is back and
    // before the mission drives again, the vehicle reports standing still (nothing commanded it:
    // SafeStop / ToTravel never send motion).
    let until = resumed.unwrap_or(Duration::MAX);
    let stopped = recs.iter().any(|r| {
        matches!(r, Record::Telemetry(Telemetry::Ugv { t, linear_mps, .. })
            if *t > trip.0 && *t < until && linear_mps.abs() < 0.01)
    });
    assert!(
        stopped,
        "the UGV reported standing still before the drive resumed"
    );
    assert!(
        res.report
            .faults
            .get("watchdog_trips")
            .copied()
            .unwrap_or(0)
            >= 1
    );
    assert_eq!(res.report.ended, "end_of_row", "the mission ended cleanly");
    assert_eq!(
        res.report.plants.len(),
        1,
        "the plant is reported, not lost"
    );
}

fn phases(recs: &[Record]) -> Vec<(Duration, rt::mission::phase::Phase, rt::telemetry::Note)> {
    recs.iter()
        .filter_map(|r| match r {
            Record::Telemetry(Telemetry::Phase { t, phase, note, .. }) => Some((*t, *phase, *note)),
            _ => None,
        })
        .collect()
}

/// Scenario 3 at mission level: the UGV reports e-stop (0x211 byte 0 = 1) for 1 s while driving.
/// In the tick that reads the frame the mission commands zero UGV motion and the arm's
/// `StopAndClearBuffer()` (SafeStop with the UGV fault note), and recovers after the e-stop clears.
#[test]
fn s3_mission_ugv_estop_safe_stops_in_the_same_tick() {
    let mut cfg = loopback_config(1);
    cfg.executor.bare_sleep_baseline_ticks = 0;
    cfg.watchdogs.ugv_feedback.limit_ms = 400; // only the e-stop is under test here
    let (at_ms, for_ms) = (4500u64, 1000u64);
    let mut req = RunRequest::new(cfg, out_dir("s3-mission"));
    req.loopback_faults.ugv = hil_tests::FaultPlan {
        events: vec![hil_tests::FaultEvent::at(at_ms, hil_tests::Fault::EStop).for_ms(for_ms)],
    };
    let res = run_req(req);
    let recs = read_log(&res);
    let ph = phases(&recs);
    use rt::mission::phase::Phase;
    let stop = ph
        .iter()
        .find(|(t, p, n)| {
            *p == Phase::SafeStop
                && *n == rt::telemetry::Note::UgvFault
                && *t >= Duration::from_millis(at_ms.saturating_sub(1500))
                && *t <= Duration::from_millis(at_ms + for_ms + 500)
        })
        .expect("SafeStop on the e-stop frame is logged");
    eprintln!("e-stop SafeStop at {:.3} s", stop.0.as_secs_f64());
    let ugv = res
        .report
        .faults
        .get("ugv.estop_events")
        .copied()
        .unwrap_or(0);
    assert!(ugv >= 1, "the link counted the e-stop ({ugv})");
    assert_eq!(res.report.ended, "end_of_row");
    assert_eq!(
        res.report.plants.len(),
        1,
        "the plant is reported, not lost"
    );
}

/// Scenario 4 at mission level: the Modbus server stalls for 2 s. The arm-state watchdog
/// (limit 200 ms, reaction `pause` in loopback.toml) pauses the mission, the driver reconnects
/// and the mission continues; the pause and the driver's timeouts are in the log.
#[test]
fn s4_mission_modbus_stall_pauses_then_continues() {
    let mut cfg = loopback_config(1);
    cfg.executor.bare_sleep_baseline_ticks = 0;
    cfg.watchdogs.ugv_feedback.limit_ms = 400; // only the arm state is under test here
    let (at_ms, for_ms) = (4500u64, 2000u64);
    let mut req = RunRequest::new(cfg, out_dir("s4-mission"));
    req.loopback_faults.tm = hil_tests::FaultPlan {
        events: vec![hil_tests::FaultEvent::at(
            at_ms,
            hil_tests::Fault::Stall {
                channel: hil_tests::Channel::Modbus,
            },
        )
        .for_ms(for_ms)],
    };
    let res = run_req(req);
    let recs = read_log(&res);
    let ph = phases(&recs);
    let pause = ph
        .iter()
        .find(|(t, _, n)| {
            matches!(
                n,
                rt::telemetry::Note::Watchdog(rt::watchdog::WatchdogTrip::ArmState { .. })
            ) && *t >= Duration::from_millis(at_ms.saturating_sub(1500))
                && *t <= Duration::from_millis(at_ms + for_ms + 500)
        })
        .expect("the arm-state watchdog pause is logged");
    eprintln!(
        "arm-state pause at {:.3} s: {:?}",
        pause.0.as_secs_f64(),
        pause.2
    );
    let timeouts = res
        .report
        .faults
        .get("tm5.modbus_timeouts")
        .copied()
        .unwrap_or(0)
        + res
            .report
            .faults
            .get("tm5.modbus_disconnects")
            .copied()
            .unwrap_or(0);
    assert!(timeouts >= 1, "the driver saw the stall");
    // The mission went on after the stall: a later phase change exists.
    assert!(
        ph.iter()
            .any(|(t, _, _)| *t > pause.0 + Duration::from_millis(for_ms)),
        "the mission continued after the stall"
    );
    assert_eq!(res.report.ended, "end_of_row");
    assert_eq!(
        res.report.plants.len(),
        1,
        "the plant is reported, not lost"
    );
}

/// A one-plant loopback row whose TM5 Modbus status reports a joint beyond its limit from
/// `at_ms` for `for_ms` (the UGV feedback watchdog relaxed to 400 ms: only the arm status is
/// under test).
fn joint_beyond_limit_request(name: &str, at_ms: u64, for_ms: u64) -> RunRequest {
    use hil_tests::{Channel, Corruption, Fault, FaultEvent, FaultPlan};
    let mut cfg = loopback_config(1);
    cfg.executor.bare_sleep_baseline_ticks = 0;
    cfg.watchdogs.ugv_feedback.limit_ms = 400;
    let mut req = RunRequest::new(cfg, out_dir(name));
    req.loopback_faults.tm = FaultPlan {
        events: vec![FaultEvent::at(
            at_ms,
            Fault::Corrupt {
                channel: Channel::Modbus,
                corruption: Corruption::JointBeyondLimit,
            },
        )
        .for_ms(for_ms)],
    };
    req
}

/// Issue 4 "out-of-range values are flagged", at mission level: for 1 s the mock TM's status
/// block reports J2 at 200 deg (limit +-180). The driver flags the samples
/// (`ArmState::out_of_range`, counter `range_flagged`), the mission SafeStops on the first one
/// (`ArmOutOfRange`: zero UGV motion + `StopAndClearBuffer()`), holds while they last — no phase
/// change, so no motion, until the window is over — and then recovers and ends the row.
#[test]
fn s4b_mission_joint_beyond_limit_safe_stops_until_the_status_is_sane() {
    use rt::mission::phase::Phase;
    let (at_ms, for_ms) = (4500u64, 1000u64);
    let req = joint_beyond_limit_request("s4b-mission", at_ms, for_ms);
    let res = run_req(req);
    let recs = read_log(&res);
    let ph = phases(&recs);
    let k = ph
        .iter()
        .position(|(t, p, n)| {
            *p == Phase::SafeStop
                && *n == rt::telemetry::Note::ArmOutOfRange
                && *t >= Duration::from_millis(at_ms.saturating_sub(1500))
                && *t <= Duration::from_millis(at_ms + for_ms + 500)
        })
        .expect("SafeStop on the out-of-range arm status is logged");
    let stop_t = ph[k].0;
    let next_t = ph.get(k + 1).map(|p| p.0).expect("the mission went on");
    eprintln!(
        "out-of-range SafeStop at {:.3} s, next phase at {:.3} s",
        stop_t.as_secs_f64(),
        next_t.as_secs_f64()
    );
    // Held (no phase change, so nothing commanded) through the window: the stop comes with the
    // first flagged sample, the next phase only after the samples are sane again (plus the
    // recovery hold); half the window is a bound a loaded machine cannot miss by lateness alone.
    assert!(
        next_t >= stop_t + Duration::from_millis(for_ms / 2),
        "the mission held while the status was out of range (stop {stop_t:?}, next {next_t:?})"
    );
    let flagged = res
        .report
        .faults
        .get("tm5.range_flagged")
        .copied()
        .unwrap_or(0);
    assert!(flagged >= 5, "the driver flagged the samples ({flagged})");
    assert_eq!(res.report.ended, "end_of_row");
    assert_eq!(
        res.report.plants.len(),
        1,
        "the plant is reported, not lost"
    );
}

/// Scenarios 5, 6 and 7 at mission level, in one mission: Modbus exception and truncated
/// replies, a Listen Node CPERR on a motion script (the driver resends it: `listen_retry_max`
/// from `[tm]`), and corrupt CAN traffic (unknown ids, wrong DLC, bad cannelloni version). Each
/// is rejected and counted by its driver (the counts are in the log's DriverCounters and in
/// report.json), nothing panics, the CPERR'd motion completes after the resend so the plant is
/// phenotyped, and the row ends normally.
#[test]
fn s5_s6_s7_mission_protocol_faults_are_counted_and_the_mission_goes_on() {
    use hil_tests::{Channel, Corruption, Fault, FaultEvent, FaultPlan};
    let mut cfg = loopback_config(1);
    cfg.executor.bare_sleep_baseline_ticks = 0;
    cfg.watchdogs.ugv_feedback.limit_ms = 400;
    // The faults all act before the plant's Stage 2; one Stage-2 round with one viewpoint per
    // region saves ~10 s of wall time (the plant now completes instead of ending on the 30 s
    // motion timeout).
    cfg.stage2.n_round_max = 1;
    cfg.stage2.k_vp = 1;
    let mut req = RunRequest::new(cfg, out_dir("s567-mission"));
    req.loopback_faults.tm = FaultPlan {
        events: vec![
            FaultEvent::at(3000, Fault::ModbusException { code: 4 }).times(5),
            FaultEvent::at(
                3500,
                Fault::Corrupt {
                    channel: Channel::Modbus,
                    corruption: Corruption::Truncated,
                },
            )
            .times(3),
            FaultEvent::at(5000, Fault::ListenNodeCperr { code: 2 }).times(1),
        ],
    };
    let can = |c: Corruption| {
        FaultEvent::at(
            4000,
            Fault::Corrupt {
                channel: Channel::Can,
                corruption: c,
            },
        )
        .times(5)
    };
    req.loopback_faults.ugv = FaultPlan {
        events: vec![
            can(Corruption::UnknownId),
            can(Corruption::WrongDlc),
            can(Corruption::BadVersion),
        ],
    };
    let res = run_req(req);
    let recs = read_log(&res);
    let f = |k: &str| res.report.faults.get(k).copied().unwrap_or(0);
    for k in [
        "tm5.modbus_exceptions",
        "tm5.ln_cperr",
        "ugv.unknown_id",
        "ugv.wrong_dlc",
        "ugv.transport_decode",
    ] {
        eprintln!("{k} = {}", f(k));
        assert!(f(k) >= 1, "{k} counted");
    }
    // A cut-short Modbus reply is an I/O error: counted, connection dropped and re-made.
    assert!(
        f("tm5.modbus_malformed") + f("tm5.modbus_timeouts") + f("tm5.modbus_disconnects") >= 1,
        "truncated Modbus replies counted"
    );
    // The CPERR'd motion script was resent (once: the fault acts once) and completed, so the
    // plant is phenotyped instead of ending on the 30 s motion timeout.
    assert_eq!(f("tm5.ln_resends"), 1, "the CPERR'd script was resent once");
    assert_eq!(f("tm5.ln_retries_exhausted"), 0);
    assert_eq!(f("tm5.ln_commands_failed"), 0);
    let resend_logged = recs.iter().any(|r| {
        matches!(r, Record::DriverCounters(c) if c.driver == "tm5"
            && c.counters.iter().any(|(k, v)| k == "ln_resends" && *v == 1))
    });
    assert!(resend_logged, "the resend is visible in the flight log");
    let timeouts = phases(&recs)
        .iter()
        .filter(|(_, _, n)| *n == rt::telemetry::Note::MotionTimeout)
        .count();
    assert_eq!(timeouts, 0, "no motion timed out");
    let p = &res.report.plants[0];
    eprintln!("plant: {:?} {}", p.status, p.status_detail);
    assert_eq!(p.status, PlantOutcome::Done, "{}", p.status_detail);
    let logged = recs.iter().any(|r| {
        matches!(r, Record::DriverCounters(c) if c.driver == "ugv"
            && c.counters.iter().any(|(k, v)| k == "wrong_dlc" && *v >= 1))
    });
    assert!(logged, "the rejected frames are visible in the flight log");
    assert_eq!(res.report.ended, "end_of_row");
    assert_eq!(
        res.report.plants.len(),
        1,
        "the plant is reported, not lost"
    );
}

/// Scenario 6 at mission level, the other branch: the Listen Node answers a motion script with
/// `ERROR` (script rejected, not executed). The driver does not resend it and marks its tag
/// failed (`ArmState::failed_tag`); the mission reacts in the next tick with the configured
/// motion-failure reaction (here `abort_plant`) instead of waiting out the 30 s motion timeout.
#[test]
fn s6d_mission_listen_node_error_aborts_the_plant_at_once() {
    use hil_tests::{Fault, FaultEvent, FaultPlan};
    let mut cfg = loopback_config(1);
    cfg.executor.bare_sleep_baseline_ticks = 0;
    cfg.watchdogs.ugv_feedback.limit_ms = 400;
    cfg.watchdogs.motion_timeout.reaction = rt::config::WatchdogReaction::AbortPlant;
    let mut req = RunRequest::new(cfg, out_dir("s6d-mission"));
    // From 5 s on (the UGV is driving to the first board), the next motion script is rejected.
    req.loopback_faults.tm = FaultPlan {
        events: vec![FaultEvent::at(5000, Fault::ListenNodeError).times(1)],
    };
    let res = run_req(req);
    let recs = read_log(&res);
    let f = |k: &str| res.report.faults.get(k).copied().unwrap_or(0);
    assert!(
        f("tm5.ln_commands_failed") >= 1,
        "the rejected script is counted"
    );
    assert_eq!(f("tm5.ln_resends"), 0, "an ERROR is not resent");
    let ph = phases(&recs);
    let rejected: Vec<_> = ph
        .iter()
        .filter(|(_, _, n)| *n == rt::telemetry::Note::ArmCommandRejected)
        .collect();
    assert_eq!(rejected.len(), 1, "one rejection reacted to: {rejected:?}");
    assert!(
        !ph.iter()
            .any(|(_, _, n)| *n == rt::telemetry::Note::MotionTimeout),
        "no motion timeout"
    );
    let p = &res.report.plants[0];
    eprintln!(
        "plant: {:?} {} at {:?}",
        p.status, p.status_detail, rejected[0].0
    );
    assert_eq!(p.status, PlantOutcome::DriverFault, "{}", p.status_detail);
    // The rejection is seen within a few seconds of the fault, far inside the 30 s timeout.
    assert!(
        rejected[0].0 < Duration::from_secs(20),
        "reacted at {:?}",
        rejected[0].0
    );
    assert_eq!(
        res.report.plants.len(),
        1,
        "the plant is reported, not lost"
    );
}

/// Scenario 8: the camera returns empty frames from the second Stage-1 capture on. Stage 1
/// ends per the thesis rule (empty cloud, §3.14) and the plant is reported `incomplete`, not
/// lost; the empty frames are visible in the log.
#[test]
fn s8_empty_camera_frames_end_stage1_and_the_plant_is_incomplete() {
    // Where the Stage-1 captures of plant 0 happen (the virtual clock is deterministic).
    let probe = run_req(RunRequest::new(sim_config(1, 4), out_dir("s8-probe")));
    let recs = read_log(&probe);
    let caps: Vec<Duration> = recs
        .iter()
        .filter_map(|r| match r {
            Record::Telemetry(Telemetry::Capture {
                t,
                plant: 0,
                stage: rt::queues::Stage::Stage1,
                ..
            }) => Some(*t),
            _ => None,
        })
        .collect();
    assert!(caps.len() >= 2, "stage-1 captures in the probe: {caps:?}");
    let from = caps[0] + (caps[1] - caps[0]) / 2;

    let mut req = RunRequest::new(sim_config(1, 4), out_dir("s8"));
    req.camera_faults.empty_windows = vec![(from, Duration::from_secs(100_000))];
    let res = run_req(req);
    let recs = read_log(&res);
    let empty_captures = recs
        .iter()
        .filter(|r| matches!(r, Record::Telemetry(Telemetry::Capture { n_points: 0, .. })))
        .count();
    assert!(empty_captures >= 1, "empty frames are in the log");
    let stage1_empty_stop = recs.iter().any(|r| {
        matches!(
            r,
            Record::Telemetry(Telemetry::Phase {
                note: rt::telemetry::Note::Stage1Stop { empty: true },
                ..
            })
        )
    });
    assert!(stage1_empty_stop, "stage 1 ended on the empty-cloud rule");
    let p = &res.report.plants[0];
    eprintln!("{:?}: {} | h={:?}", p.status, p.status_detail, p.height_m);
    assert_eq!(p.status, PlantOutcome::Incomplete, "{}", p.status_detail);
    assert!(p.empty_frames >= 1);
    assert!(p.height_m.is_some(), "what was seen is still measured");
    assert_eq!(plant_records(&recs).len(), 1, "the plant is in the log");
}

/// Scenario 9: the occlusion check's budget is too small to finish. The documented choice: the
/// job returns its best-so-far result with `BudgetExhausted`, the mission uses it (stem, regions)
/// and goes on; the plant's report lists the exhausted jobs and no plant is lost.
#[test]
fn s9_planner_budget_exhausted_is_recorded_and_the_mission_goes_on() {
    let mut cfg = sim_config(2, 2);
    cfg.budgets.occlusion_check.quanta = 3;
    let res = run_req(RunRequest::new(cfg, out_dir("s9")));
    let recs = read_log(&res);
    let exhausted = recs
        .iter()
        .filter(|r| {
            matches!(
                r,
                Record::Telemetry(Telemetry::Job {
                    kind: JobKind::OcclusionCheck,
                    status: JobStatus::BudgetExhausted,
                    ..
                })
            )
        })
        .count();
    assert!(
        exhausted >= 1,
        "budget-exhausted occlusion checks are logged"
    );
    assert_eq!(res.report.plants.len(), 2, "no plant lost");
    let with_localization: Vec<_> = res
        .report
        .plants
        .iter()
        .filter(|p| p.t_b_p.is_some())
        .collect();
    assert!(!with_localization.is_empty());
    for p in with_localization {
        assert!(
            p.budget_exhausted.iter().any(|k| k == "OcclusionCheck"),
            "plant {} lists the exhausted job: {:?}",
            p.id,
            p.budget_exhausted
        );
        assert!(p.height_m.is_some(), "plant {} still measured", p.id);
    }
    assert_eq!(res.report.ended, "end_of_row");
}

const CHILD_ENV: &str = "PHENOBOT_HIL_KILL_CHILD_OUT";

fn kill_config() -> Config {
    sim_config(3, 6)
}

/// The child half of scenario 10 (run by the parent test with `--ignored`).
#[test]
#[ignore = "child process of s10_kill_mid_mission_keeps_every_complete_record"]
fn s10_child() {
    let Some(dir) = std::env::var_os(CHILD_ENV) else {
        return;
    };
    let _ = run(
        RunRequest::new(kill_config(), PathBuf::from(dir)),
        Box::new(|_: &str| {}),
    );
}

/// Scenario 10: SIGKILL mid-mission. The flight log still yields every complete record up to
/// the kill: its records are exactly the first records of an uninterrupted run of the same seed.
#[test]
fn s10_kill_mid_mission_keeps_every_complete_record() {
    let dir = out_dir("s10-killed");
    std::fs::create_dir_all(&dir).unwrap();
    let mut child = std::process::Command::new(std::env::current_exe().unwrap())
        .args(["--exact", "s10_child", "--ignored", "--nocapture"])
        .env(CHILD_ENV, &dir)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("child starts");
    let log = dir.join("flight.log");
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let n = std::fs::metadata(&log).map_or(0, |m| m.len());
        if n > 150_000 {
            break;
        }
        if let Ok(Some(st)) = child.try_wait() {
            panic!("child ended before the kill ({st}); log {n} bytes");
        }
        assert!(Instant::now() < deadline, "child log did not grow");
        std::thread::sleep(Duration::from_millis(2));
    }
    child.kill().expect("SIGKILL");
    let _ = child.wait();

    let killed = FlightLogReader::read_all(&log).unwrap();
    for e in &killed.errors {
        assert!(
            matches!(e, LogError::Truncated { .. }),
            "only a cut-off tail is allowed: {e}"
        );
    }
    assert!(killed.errors.len() <= 1);
    assert!(matches!(
        killed.records.first(),
        Some(Record::EffectiveConfig(_))
    ));
    assert!(
        !killed
            .records
            .iter()
            .any(|r| matches!(r, Record::Summary(_))),
        "the kill happened mid-mission"
    );
    let full = run_req(RunRequest::new(kill_config(), out_dir("s10-full")));
    let all = read_log(&full);
    let n = killed.records.len();
    eprintln!(
        "killed log: {n} complete records (of {} in the full run), truncated tail: {}",
        all.len(),
        killed.truncated()
    );
    assert!(n > 100 && n < all.len());
    assert!(
        killed.records[..] == all[..n],
        "the killed log's records are the first {n} records of the uninterrupted run"
    );
}

/// External stop (SIGTERM / SIGINT through `RunRequest::stop`) raised before the row starts:
/// the mission SafeStops with the stop note, nothing is phenotyped, no drive is commanded after
/// the stop, and the run ends promptly with a complete log that says why.
#[test]
fn s11_stop_requested_before_the_row_ends_the_run_cleanly() {
    static STOP: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(true);
    let mut req = RunRequest::new(sim_config(2, 3), out_dir("s11-stop-at-start"));
    req.stop = Some(&STOP);
    let res = run_req(req);
    let recs = read_log(&res);
    let ph = phases(&recs);
    let stop = ph
        .iter()
        .position(|(_, p, n)| {
            *p == rt::mission::phase::Phase::SafeStop
                && matches!(n, rt::telemetry::Note::StopRequested)
        })
        .expect("the stop request is logged as a SafeStop");
    assert!(
        ph[stop + 1..]
            .iter()
            .all(|(_, p, _)| *p == rt::mission::phase::Phase::Done),
        "after the stop only Done follows: {:?}",
        &ph[stop..]
    );
    assert!(
        res.report
            .plants
            .iter()
            .all(|p| p.status != PlantOutcome::Done),
        "no plant is phenotyped after a stop at start"
    );
    assert_eq!(res.report.ended, "stop_requested");
}

/// External stop raised while the row runs (as soon as the flight log shows the first plant's
/// stage 1): the plant in progress is closed `Aborted`, no later plant is visited, and the log
/// is complete. The flag is raised by a watcher thread, so the tick at which the stop lands
/// varies; what is checked holds wherever it lands.
#[test]
fn s12_stop_requested_mid_row_aborts_the_plant_in_progress_only() {
    static STOP: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);
    let dir = out_dir("s12-stop-mid-row");
    let log = dir.join("flight.log");
    let watcher = std::thread::spawn(move || {
        let deadline = Instant::now() + Duration::from_secs(120);
        while Instant::now() < deadline {
            if std::fs::metadata(&log).is_ok_and(|m| m.len() > 256 * 1024) {
                STOP.store(true, std::sync::atomic::Ordering::Release);
                return;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    });
    let mut req = RunRequest::new(sim_config(3, 4), dir);
    req.stop = Some(&STOP);
    let res = run_req(req);
    watcher.join().unwrap();
    let recs = read_log(&res);
    let ph = phases(&recs);
    let Some(stop) = ph
        .iter()
        .position(|(_, _, n)| matches!(n, rt::telemetry::Note::StopRequested))
    else {
        panic!("the stop landed after the row ended; raise it earlier (log threshold)");
    };
    assert!(
        ph[stop + 1..]
            .iter()
            .all(|(_, p, _)| *p == rt::mission::phase::Phase::Done),
        "nothing moves after the stop: {:?}",
        &ph[stop..]
    );
    assert!(res.report.plants.len() < 3, "the row ended at the stop");
    let aborted = res
        .report
        .plants
        .iter()
        .filter(|p| p.status == PlantOutcome::Aborted)
        .count();
    assert!(aborted <= 1, "only the plant in progress is aborted");
    assert_eq!(res.report.ended, "stop_requested");
    assert_each_plant_reported_once(&res);
}

/// No plant is closed twice (e.g. `Done`, then `Aborted` by a stop on its way to the travel pose).
fn assert_each_plant_reported_once(res: &RunResult) {
    let mut ids: Vec<_> = res.report.plants.iter().map(|p| p.id.clone()).collect();
    let n = ids.len();
    ids.sort();
    ids.dedup();
    assert_eq!(
        ids.len(),
        n,
        "a plant reported twice: {:?}",
        res.report
            .plants
            .iter()
            .map(|p| (&p.id, p.status))
            .collect::<Vec<_>>()
    );
}

/// `executor.rt.require = true` and a real-time step the OS refuses (pinning the rt thread to
/// CPU 1000, which no machine here has): the run fails at start with `RtRefused` naming the step,
/// before any tick; the flight log holds no mission telemetry.
#[test]
fn s13_required_rt_setup_refused_fails_the_start_before_any_tick() {
    let mut cfg = sim_config(1, 1);
    cfg.executor.rt.require = true;
    cfg.executor.rt.rt_cpus = vec![1000];
    let dir = out_dir("s13-rt-required");
    let err = run(RunRequest::new(cfg, dir.clone()), Box::new(|_: &str| {}))
        .expect_err("a refused, required rt set-up fails the run");
    let msg = err.to_string();
    assert!(
        matches!(err, rt::run::RunError::RtRefused(_)),
        "RtRefused expected, got {msg}"
    );
    assert!(
        msg.contains("CPU affinity"),
        "names the refused step: {msg}"
    );
    if let Ok(all) = FlightLogReader::read_all(dir.join("flight.log")) {
        assert!(
            !all.records
                .iter()
                .any(|r| matches!(r, Record::Telemetry(_))),
            "no tick ran"
        );
    }
}

/// A stop requested while a fault holds the mission in SafeStop (the arm status out of range for
/// 30 s over loopback): the mission does not recover into motion afterwards — the stop note
/// follows the fault's SafeStop, then only Done, and the run ends long before the fault clears.
#[test]
fn s14_stop_requested_during_a_fault_safe_stop_ends_the_row_without_recovery() {
    use rt::mission::phase::Phase;
    use rt::telemetry::Note;
    static STOP: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);
    let (at_ms, for_ms) = (4500u64, 30_000u64);
    let mut req = joint_beyond_limit_request("s14-stop-in-fault", at_ms, for_ms);
    req.stop = Some(&STOP);
    let t0 = Instant::now();
    let raiser = std::thread::spawn(|| {
        std::thread::sleep(Duration::from_millis(8000));
        STOP.store(true, std::sync::atomic::Ordering::Release);
    });
    let res = run_req(req);
    let wall = t0.elapsed();
    raiser.join().unwrap();
    let recs = read_log(&res);
    let ph = phases(&recs);
    let k = ph
        .iter()
        .position(|(_, p, n)| *p == Phase::SafeStop && *n == Note::ArmOutOfRange)
        .expect("SafeStop on the out-of-range arm status");
    let rest = &ph[k + 1..];
    assert!(
        rest.iter().any(|(_, _, n)| *n == Note::StopRequested),
        "the stop is noted: {rest:?}"
    );
    assert!(
        rest.iter()
            .all(|(_, p, _)| matches!(p, Phase::SafeStop | Phase::Done)),
        "no recovery into motion after the stop: {rest:?}"
    );
    assert_eq!(res.report.ended, "stop_requested");
    assert!(
        wall < Duration::from_millis(at_ms + for_ms),
        "the run ended before the fault cleared ({wall:?})"
    );
    assert_each_plant_reported_once(&res);
}

/// A stop that lands while the arm returns to its travel pose after a finished plant (real time
/// over loopback; the console line `to_travel` raises it): the plant keeps its one `Done`
/// record — it is not closed a second time as `Aborted` — and the row ends there.
#[test]
fn s15_stop_on_the_way_to_the_travel_pose_keeps_the_finished_plants_record() {
    use rt::mission::phase::Phase;
    use rt::telemetry::Note;
    static STOP: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);
    let mut cfg = loopback_config(1);
    cfg.executor.bare_sleep_baseline_ticks = 0;
    let mut req = RunRequest::new(cfg, out_dir("s15-stop-in-to-travel"));
    req.stop = Some(&STOP);
    let res = run(
        req,
        Box::new(|l: &str| {
            eprintln!("{l}");
            if l.contains("plant 0") && l.ends_with(": to_travel") {
                STOP.store(true, std::sync::atomic::Ordering::Release);
            }
        }),
    )
    .expect("mission runs");
    let recs = read_log(&res);
    let ph = phases(&recs);
    let k = ph
        .iter()
        .position(|(_, _, n)| *n == Note::StopRequested)
        .expect("the stop is logged");
    assert!(
        matches!(ph[k - 1].1, Phase::ToTravel),
        "the stop landed on the way to the travel pose: {:?}",
        &ph[k.saturating_sub(3)..]
    );
    assert_each_plant_reported_once(&res);
    assert_eq!(res.report.plants.len(), 1);
    assert_eq!(
        res.report.plants[0].status,
        PlantOutcome::Done,
        "the finished plant keeps its record"
    );
    assert_eq!(res.report.ended, "stop_requested");
}

/// Scenario 16: a planner job panics (a bug met by one plant's data; injected here). The
/// planner thread catches it and serves the next job; that plant closes as `planner_fault`
/// with the panic in its report, its frame goes back to the pool, and the row goes on. (Before,
/// the panic took the planner thread down: SafeStop, `WorkerLost`, and the run ended with a
/// thread error and no report.)
fn planner_panic_closes_one_plant(kind: JobKind, name: &str) {
    let cfg = sim_config(3, 3);
    let frames = cfg.pools.cloud_frames as usize;
    let mut req = RunRequest::new(cfg, out_dir(name));
    req.planner_panic = Some((kind, 1));
    let res = run_req(req);
    let recs = read_log(&res);
    let statuses: Vec<_> = res.report.plants.iter().map(|p| p.status).collect();
    assert_eq!(
        statuses,
        [
            PlantOutcome::Done,
            PlantOutcome::PlannerFault,
            PlantOutcome::Done
        ],
        "only the plant whose job panicked is lost to it"
    );
    let p = &res.report.plants[1];
    assert_eq!(p.planner_faults.len(), 1, "{:?}", p.planner_faults);
    assert!(
        p.planner_faults[0].starts_with(&format!("{kind:?}: injected planner panic")),
        "{:?}",
        p.planner_faults
    );
    assert!(p.status_detail.contains("panicked"), "{}", p.status_detail);
    for q in [&res.report.plants[0], &res.report.plants[2]] {
        assert!(
            q.height_m.is_some() && q.nodes.is_some(),
            "plant {} measured",
            q.id
        );
        assert!(q.planner_faults.is_empty());
    }
    assert_eq!(res.report.faults["planner_panics"], 1);
    assert_eq!(res.report.ended, "end_of_row");
    assert_eq!(res.pool_free_at_end, frames, "no frame lost with the job");
    assert_eq!(plant_records(&recs).len(), 3, "every plant is in the log");
    let logged = recs.iter().any(|r| {
        matches!(
            r,
            Record::Telemetry(Telemetry::Job { kind: k, status: JobStatus::Panicked, .. }) if *k == kind
        )
    });
    assert!(logged, "the panicked job is in the log");
    let closed = recs.iter().any(|r| {
        matches!(
            r,
            Record::Telemetry(Telemetry::Phase {
                note: rt::telemetry::Note::PlannerPanic { kind: k },
                ..
            }) if *k == kind
        )
    });
    // The record job's own panic is answered by a record written from the summary: the
    // mission goes on from Report as usual, with no separate note.
    assert_eq!(
        closed,
        kind != JobKind::FinishPlant,
        "the plant was closed on it"
    );
}

#[test]
fn s16_planner_job_panic_closes_that_plant_only_and_the_row_goes_on() {
    planner_panic_closes_one_plant(JobKind::FilterAndMerge, "s16-merge");
}

#[test]
fn s16b_planner_record_job_panic_still_writes_the_plants_record() {
    planner_panic_closes_one_plant(JobKind::FinishPlant, "s16b-finish");
}

/// Scenario 17: the camera driver panics on one capture (injected). The camera thread catches
/// it: that capture fails (`DriverPanic`, the view is skipped as for a device error), the
/// frame goes back to the pool, the next captures work and the row ends normally. (Before, the
/// panic took the camera thread down: SafeStop, `WorkerLost`, a thread error and no report.)
#[test]
fn s17_camera_driver_panic_fails_one_capture_and_the_row_goes_on() {
    let probe = run_req(RunRequest::new(sim_config(2, 4), out_dir("s17-probe")));
    let recs = read_log(&probe);
    let caps: Vec<Duration> = recs
        .iter()
        .filter_map(|r| match r {
            Record::Telemetry(Telemetry::Capture { t, plant: 0, .. }) => Some(*t),
            _ => None,
        })
        .collect();
    assert!(
        caps.len() >= 3,
        "captures of plant 0 in the probe: {caps:?}"
    );
    // The second capture's request goes out before its telemetry: a window around the request
    // time between the first and the second capture catches exactly that one.
    let cfg = sim_config(2, 4);
    let frames = cfg.pools.cloud_frames as usize;
    let mut req = RunRequest::new(cfg, out_dir("s17"));
    req.camera_faults.panic_windows = vec![(caps[0] + Duration::from_millis(1), caps[1])];
    let res = run_req(req);
    let recs = read_log(&res);
    assert_eq!(res.report.faults["camera_panics"], 1);
    let noted = recs
        .iter()
        .filter(|r| {
            matches!(
                r,
                Record::Telemetry(Telemetry::Phase {
                    note: rt::telemetry::Note::Capture(rt::queues::CaptureFailure::DriverPanic),
                    ..
                })
            )
        })
        .count();
    assert_eq!(noted, 1, "the failed capture is in the log");
    let statuses: Vec<_> = res.report.plants.iter().map(|p| p.status).collect();
    assert_eq!(statuses, [PlantOutcome::Done, PlantOutcome::Done]);
    assert!(res.report.plants.iter().all(|p| p.height_m.is_some()));
    assert_eq!(res.report.ended, "end_of_row");
    assert_eq!(
        res.pool_free_at_end, frames,
        "the frame went back to the pool"
    );
}

/// When plant 1's first capture reached the mission in an undisturbed run of `cfg` (the virtual
/// clock makes it the same in the disturbed run up to the fault).
fn first_capture_of_plant_1(cfg: Config, name: &str) -> Duration {
    let probe = run_req(RunRequest::new(cfg, out_dir(name)));
    read_log(&probe)
        .iter()
        .find_map(|r| match r {
            Record::Telemetry(Telemetry::Capture { t, plant: 1, .. }) => Some(*t),
            _ => None,
        })
        .expect("plant 1 is captured in the probe")
}

/// Scenario 19: the camera thread dies outside a capture (injected; job and capture panics are
/// caught, so only a bug in the threads' own loops gets here). The mission SafeStops and ends
/// (`WorkerLost`); the run still writes its report — `ended: "worker_lost"` — with the finished
/// plant and a record for the plant it left open (`worker_lost`, built from the rt summary when
/// no planner served its record job), and a complete flight log. (Before, the run ended with a
/// thread error and no report, and the open plant had no record.)
#[test]
fn s19_worker_thread_death_still_writes_the_report_and_closes_the_open_plant() {
    let cap = first_capture_of_plant_1(sim_config(3, 5), "s19-probe");
    let cfg = sim_config(3, 5);
    let frames = cfg.pools.cloud_frames as usize;
    let mut req = RunRequest::new(cfg, out_dir("s19"));
    // Plant 1's first capture request comes before its telemetry: 1 s before it.
    req.camera_faults.thread_death_at = Some(cap.saturating_sub(Duration::from_secs(1)));
    let res = run_req(req);
    let recs = read_log(&res);
    assert_eq!(res.report.ended, "worker_lost");
    let statuses: Vec<_> = res.report.plants.iter().map(|p| p.status).collect();
    assert_eq!(statuses, [PlantOutcome::Done, PlantOutcome::WorkerLost]);
    assert_eq!(plant_records(&recs).len(), 2, "both plants are in the log");
    let lost = recs.iter().any(|r| {
        matches!(
            r,
            Record::Telemetry(Telemetry::Phase {
                note: rt::telemetry::Note::WorkerLost,
                ..
            })
        )
    });
    assert!(lost, "the log says why the run ended");
    assert_eq!(
        res.pool_free_at_end, frames,
        "no frame left out of the pool"
    );
}

/// Scenario 20: the mission step itself panics (injected at plant 1's first capture). The rt
/// thread catches it, tells the UGV and the arm to stop, and the run still writes its report
/// (`ended: "mission_panic"`) with the plant finished before it and a complete flight log.
/// (Before, the run ended with `RunError::Thread("rt")` and no report.)
#[test]
fn s20_mission_panic_stops_the_devices_and_still_writes_the_report() {
    let cap = first_capture_of_plant_1(sim_config(3, 5), "s20-probe");
    let mut req = RunRequest::new(sim_config(3, 5), out_dir("s20"));
    req.mission_panic_at = Some(cap);
    let res = run_req(req);
    let recs = read_log(&res);
    assert_eq!(res.report.ended, "mission_panic");
    assert_eq!(res.report.plants.len(), 1, "the finished plant is reported");
    assert_eq!(res.report.plants[0].status, PlantOutcome::Done);
    let noted = recs.iter().any(|r| {
        matches!(
            r,
            Record::Telemetry(Telemetry::Phase {
                note: rt::telemetry::Note::MissionPanic,
                ..
            })
        )
    });
    assert!(noted, "the log says why the run ended");
    assert!(
        res.mission_s < cap.as_secs_f64() + 0.1,
        "no tick ran after the panic: {} s",
        res.mission_s
    );
}
