//! Issue 7 scenarios 2-7 (and 18, a driver shutdown mid-motion) at the driver level: the real `hal` drivers (`Tm5Driver`, `UgvLink`
//! over cannelloni UDP) against the mock peers of the loopback rig, with faults injected into
//! the peers. A minimal "controller" loop in each test plays the control process's reaction
//! (SafeStop = `UgvCommand::Stop` + `ArmCommand::StopAndClear`); the mission-level versions
//! need the rt wiring (see the crate README / report).
//!
//! Each test prints the measured detection latency (`cargo test -- --nocapture`). Every wait
//! is bounded.

use hal::{Arm, ArmCommand, Clock, RealClock, Ugv, UgvCommand, VehicleState};
use hil_tests::{
    start_loopback, Channel, Corruption, Fault, FaultEvent, LoopbackOptions, LoopbackRig,
};
use std::sync::Arc;
use std::time::{Duration, Instant};

fn rig(opts: LoopbackOptions) -> (LoopbackRig, Arc<RealClock>) {
    let clock = Arc::new(RealClock::new());
    let r = start_loopback(opts, clock.clone()).expect("rig starts");
    r.wait_ready(Duration::from_secs(3)).expect("drivers ready");
    (r, clock)
}

/// Polls `f` every millisecond until it returns `Some` or `within` passes.
fn wait_for<T>(within: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let end = Instant::now() + within;
    while Instant::now() < end {
        if let Some(v) = f() {
            return Some(v);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    None
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// Scenario 2: the UGV peer dies mid-drive. Feedback loss is seen within the 100 ms limit
/// (+ one feedback period), SafeStop sends no motion afterwards, and after the peer returns
/// (in standby, as a rebooted vehicle) CAN mode is re-enabled and driving resumes.
#[test]
fn s2_ugv_peer_death_safe_stop_and_resume() {
    let (mut r, clock) = rig(LoopbackOptions::default());
    let limit = Duration::from_millis(100);
    // Drive for 300 ms, refreshing the command like the rt tick does.
    let drive_until = Instant::now() + Duration::from_millis(300);
    while Instant::now() < drive_until {
        r.ugv
            .command(UgvCommand::Motion {
                linear_mps: 0.3,
                angular_radps: 0.0,
            })
            .unwrap();
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(r.mock_ugv.snapshot().drive.linear_mps > 0.1, "driving");
    let killed = r.mock_ugv.inject(
        FaultEvent::at(
            0,
            Fault::Disconnect {
                channel: Channel::Can,
            },
        )
        .for_ms(800),
    );
    // Controller loop: keep commanding until the feedback age exceeds the limit.
    let detected = wait_for(Duration::from_secs(1), || {
        let fb = r.ugv.feedback()?;
        let age = clock.now().saturating_sub(fb.stamp);
        if age > limit {
            Some(Instant::now())
        } else {
            let _ = r.ugv.command(UgvCommand::Motion {
                linear_mps: 0.3,
                angular_radps: 0.0,
            });
            None
        }
    })
    .expect("feedback loss detected");
    r.ugv.command(UgvCommand::Stop).unwrap(); // SafeStop
    let latency = detected - killed;
    println!(
        "s2: UGV feedback loss detected after {:.1} ms (limit 100 ms)",
        ms(latency)
    );
    // The newest frame may have arrived a feedback period (20 ms, more under load) before the death.
    assert!(
        latency + Duration::from_millis(50) >= limit,
        "detected before the limit: {latency:?}"
    );
    // Upper bound with room for a descheduled test thread on a loaded 2-core CI machine (the
    // detection itself is the age test above; the mission-level s2 checks the watchdog).
    assert!(
        latency <= limit + Duration::from_millis(150),
        "detected late: {latency:?}"
    );
    // Wait for the peer to return.
    let back = wait_for(Duration::from_secs(2), || {
        r.ugv
            .feedback()
            .filter(|fb| clock.now().saturating_sub(fb.stamp) < Duration::from_millis(30))
            .map(|_| Instant::now())
    })
    .expect("peer returned");
    println!(
        "s2: feedback back {:.1} ms after the peer returned",
        ms(back - (killed + Duration::from_millis(800)))
    );
    // No non-zero 0x111 after SafeStop (allow the frames already on the wire: one period).
    let cut = detected + Duration::from_millis(25);
    let late: Vec<_> = r
        .mock_ugv
        .commands()
        .into_iter()
        .filter(|c| c.at > cut && (c.linear_mps != 0.0 || c.angular_radps != 0.0))
        .collect();
    assert!(late.is_empty(), "motion after SafeStop: {late:?}");
    // The rebooted vehicle is in standby: re-enable CAN control and resume.
    let fb = r.ugv.feedback().unwrap();
    assert_eq!(fb.control_mode, 0, "rebooted into standby");
    r.ugv.command(UgvCommand::EnableCanControl).unwrap();
    let resumed = wait_for(Duration::from_secs(1), || {
        let _ = r.ugv.command(UgvCommand::Motion {
            linear_mps: 0.2,
            angular_radps: 0.0,
        });
        (r.mock_ugv.snapshot().drive.linear_mps > 0.05).then_some(())
    });
    assert!(
        resumed.is_some(),
        "driving resumed after CAN mode re-enabled"
    );
    r.ugv.command(UgvCommand::Stop).unwrap();
    assert!(r.ugv.stats().rx_frames > 0);
    r.ugv.shutdown();
}

/// Scenario 3: the UGV e-stop bit is set. The link sees it at the frame's arrival (within one
/// feedback period); the reacting tick stops the arm (`StopAndClearBuffer()` reaches the TM)
/// and zeroes UGV motion.
#[test]
fn s3_ugv_estop_stops_arm_and_ugv() {
    let (mut r, _clock) = rig(LoopbackOptions::default());
    // A slow long arm move (~5 s), the UGV driving.
    r.arm.command(slow_long_move(1)).unwrap();
    let t_drive = Instant::now();
    while t_drive.elapsed() < Duration::from_millis(200) {
        r.ugv
            .command(UgvCommand::Motion {
                linear_mps: 0.3,
                angular_radps: 0.0,
            })
            .unwrap();
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(r.mock_tm.moving(), "arm moving before the e-stop");
    let pressed = r
        .mock_ugv
        .inject(FaultEvent::at(0, Fault::EStop).for_ms(5000));
    // Controller tick at 2 ms: on e-stop, StopAndClear + Stop in the same tick.
    let seen = wait_for(Duration::from_millis(500), || {
        let fb = r.ugv.feedback()?;
        if fb.vehicle_state == VehicleState::EStop {
            r.arm.command(ArmCommand::StopAndClear).unwrap();
            r.ugv.command(UgvCommand::Stop).unwrap();
            Some(Instant::now())
        } else {
            let _ = r.ugv.command(UgvCommand::Motion {
                linear_mps: 0.3,
                angular_radps: 0.0,
            });
            None
        }
    })
    .expect("e-stop seen");
    println!(
        "s3: e-stop seen by UgvLink {:.1} ms after it was pressed (feedback period 20 ms)",
        ms(seen - pressed)
    );
    // One feedback period (20 ms) plus room for descheduled threads on a loaded CI machine; the
    // mission-level s3 checks the same-tick reaction.
    assert!(seen - pressed <= Duration::from_millis(120));
    // The TM receives StopAndClearBuffer() and stops.
    let stopped = wait_for(Duration::from_millis(500), || {
        (r.mock_tm.stats.stop_and_clear.get() == 1).then(Instant::now)
    })
    .expect("StopAndClearBuffer reached the arm");
    println!(
        "s3: StopAndClearBuffer() at the TM {:.1} ms after the e-stop was seen",
        ms(stopped - seen)
    );
    assert!(stopped - seen <= Duration::from_millis(120));
    let q = r.mock_tm.joints_rad();
    std::thread::sleep(Duration::from_millis(50));
    assert_eq!(r.mock_tm.joints_rad(), q, "arm stopped");
    assert!(!r.mock_tm.moving());
    assert_eq!(r.ugv.stats().estop_events, 1, "e-stop counted once");
    // Zero UGV motion: no non-zero 0x111 after the reacting tick (+ one period on the wire).
    let late = r
        .mock_ugv
        .commands()
        .into_iter()
        .filter(|c| c.at > seen + Duration::from_millis(25) && c.linear_mps != 0.0)
        .count();
    assert_eq!(late, 0);
}

/// Scenario 4: the Modbus server stalls for 2 s, then recovers. The arm-state age passes the
/// 200 ms watchdog limit, the driver reconnects and fresh samples flow again; a move commanded
/// afterwards completes.
#[test]
fn s4_modbus_stall_2s_detect_reconnect_continue() {
    let (mut r, clock) = rig(LoopbackOptions::default());
    let limit = Duration::from_millis(200);
    let stall = Duration::from_millis(2000);
    let t0 = r.mock_tm.inject(
        FaultEvent::at(
            0,
            Fault::Stall {
                channel: Channel::Modbus,
            },
        )
        .for_ms(2000),
    );
    let t0_clock = clock.now();
    let (detected, last_fresh) = wait_for(Duration::from_secs(1), || {
        let s = r.arm.state()?;
        (clock.now().saturating_sub(s.stamp) > limit).then(|| (Instant::now(), s.stamp))
    })
    .expect("stale arm state detected");
    println!(
        "s4: arm state older than 200 ms seen {:.1} ms after the stall began; newest sample {:.1} ms after it",
        ms(detected - t0),
        (last_fresh.as_secs_f64() - t0_clock.as_secs_f64()) * 1e3
    );
    // The newest sample is from (at the latest) just after the stall began, so the arm-state
    // age crosses the 200 ms limit by t0 + ~240 ms on the process clock whenever a watchdog
    // looks; when this (possibly descheduled) test thread looked is not the property.
    assert!(
        last_fresh <= t0_clock + Duration::from_millis(40),
        "samples kept arriving after the stall began"
    );
    // Fresh samples after the stall ends.
    let end = t0 + stall;
    let fresh = wait_for(Duration::from_secs(5), || {
        let s = r.arm.state()?;
        (Instant::now() > end && clock.now().saturating_sub(s.stamp) < Duration::from_millis(40))
            .then(Instant::now)
    })
    .expect("samples resumed");
    let recovery = fresh.saturating_duration_since(end);
    println!(
        "s4: samples resumed {:.1} ms after the stall ended (reconnect backoff)",
        ms(recovery)
    );
    let st = r.arm.stats();
    assert!(st.modbus_timeouts >= 1, "{st:?}");
    assert!(st.modbus_connects >= 2, "reconnected: {st:?}");
    assert!(
        recovery < Duration::from_millis(2500),
        "bounded recovery: {recovery:?}"
    );
    // The mission continues: a move completes.
    r.arm
        .command(ArmCommand::MoveJoints {
            target_rad: [0.2, 0.0, 0.0, 0.0, 0.0, 0.0],
            speed_frac: 1.0,
            tag: 7,
        })
        .unwrap();
    let done = wait_for(Duration::from_secs(2), || {
        r.arm.state().filter(|s| s.completed_tag == 7)
    });
    assert!(done.is_some(), "move after recovery completed");
}

/// Scenario 5: Modbus exception and malformed replies are typed, counted, never a panic; the
/// sample stream continues.
#[test]
fn s5_modbus_exceptions_and_malformed_replies_counted() {
    let (r, clock) = rig(LoopbackOptions::default());
    let f = &r.mock_tm;
    f.inject(FaultEvent::at(0, Fault::ModbusException { code: 4 }).times(5));
    std::thread::sleep(Duration::from_millis(300));
    for c in [
        Corruption::BadTransactionId,
        Corruption::BadProtocolId,
        Corruption::Garbage,
        Corruption::Truncated,
    ] {
        f.inject(FaultEvent::at(
            0,
            Fault::Corrupt {
                channel: Channel::Modbus,
                corruption: c,
            },
        ));
        std::thread::sleep(Duration::from_millis(400));
    }
    let st = r.arm.stats();
    println!("s5: driver counters {st:?}");
    println!(
        "s5: mock sent {} exceptions, corrupted {} replies",
        f.stats.modbus_exceptions.get(),
        f.stats.modbus_corrupted.get()
    );
    assert_eq!(f.stats.modbus_exceptions.get(), 5);
    assert_eq!(f.stats.modbus_corrupted.get(), 4);
    assert_eq!(st.modbus_exceptions, 5, "every exception counted");
    // Short replies and damaged ADUs: malformed or transport errors, each counted.
    let damaged = st.modbus_malformed + st.modbus_timeouts + st.modbus_disconnects;
    assert!(damaged >= 4, "every damaged reply counted: {st:?}");
    assert!(
        st.modbus_connects >= 2,
        "reconnected after damaged framing: {st:?}"
    );
    // Still sampling.
    let s = wait_for(Duration::from_secs(2), || {
        r.arm
            .state()
            .filter(|s| clock.now().saturating_sub(s.stamp) < Duration::from_millis(40))
    });
    assert!(s.is_some(), "fresh samples after the faults");
}

/// Scenario 5, short replies (fewer registers / bits than asked): counted as malformed and the
/// sample stream continues. In debug builds tokio-modbus 0.17's client `debug_assert_eq!`s the
/// register count (client/mod.rs:182) and panics the driver's I/O thread instead, so this runs
/// in release builds only (the README's test command is `--release`).
#[test]
#[cfg_attr(
    debug_assertions,
    ignore = "tokio-modbus 0.17 debug_assert panics on short replies in debug builds"
)]
fn s5b_short_modbus_replies_counted_not_fatal() {
    let (r, clock) = rig(LoopbackOptions::default());
    r.mock_tm.inject(
        FaultEvent::at(
            0,
            Fault::Corrupt {
                channel: Channel::Modbus,
                corruption: Corruption::ShortReply,
            },
        )
        .times(4),
    );
    std::thread::sleep(Duration::from_millis(400));
    let st = r.arm.stats();
    println!("s5b: driver counters {st:?}");
    assert_eq!(r.mock_tm.stats.modbus_corrupted.get(), 4);
    assert!(st.modbus_malformed >= 4, "{st:?}");
    let s = wait_for(Duration::from_secs(1), || {
        r.arm
            .state()
            .filter(|s| clock.now().saturating_sub(s.stamp) < Duration::from_millis(40))
    });
    assert!(s.is_some(), "fresh samples after short replies");
}

/// J1 to 90 deg at 10 % speed: about 5 s on the mock arm.
fn slow_long_move(tag: u32) -> ArmCommand {
    ArmCommand::MoveJoints {
        target_rad: [90f64.to_radians(), 0.0, 0.0, 0.0, 0.0, 0.0],
        speed_frac: 0.1,
        tag,
    }
}

fn move_cmd(j1_deg: f64, tag: u32) -> ArmCommand {
    ArmCommand::MoveJoints {
        target_rad: [j1_deg.to_radians(), 0.0, 0.0, 0.0, 0.0, 0.0],
        speed_frac: 1.0,
        tag,
    }
}

fn ln_rig(retry_max: u32) -> LoopbackRig {
    let opts = LoopbackOptions {
        tm_driver: hal::tm::Tm5Config {
            script_reply_timeout_ms: 300,
            listen_retry_max: retry_max,
            ..Default::default()
        },
        ..Default::default()
    };
    rig(opts).0
}

/// Waits until tag `tag` completed at the driver.
fn wait_tag(r: &LoopbackRig, tag: u32, within: Duration) -> bool {
    wait_for(within, || {
        r.arm.state().filter(|s| s.completed_tag >= tag).map(|_| ())
    })
    .is_some()
}

/// When the mock received the scripts carrying `QueueTag(tag,..)` (and how it answered them).
fn scripts_with_tag(r: &LoopbackRig, tag: u32) -> Vec<hil_tests::mock_tm::ScriptRecord> {
    let needle = format!("QueueTag({tag},");
    r.mock_tm
        .scripts()
        .into_iter()
        .filter(|s| s.script.contains(&needle))
        .collect()
}

/// Scenario 6: Listen Node ERROR / CPERR replies and a dropped reply / dropped connection
/// mid-motion: counted and visible, CPERR resent, every motion executed exactly once.
#[test]
fn s6_listen_node_error_cperr_drop_no_duplicate_motion() {
    let mut r = ln_rig(2);
    // ERROR: not executed, never resent, typed and counted, the tag is dropped.
    r.mock_tm.inject(FaultEvent::at(0, Fault::ListenNodeError));
    let t = Instant::now();
    r.arm.command(move_cmd(10.0, 1)).unwrap();
    let st = wait_for(Duration::from_secs(1), || {
        r.arm
            .status()
            .filter(|s| s.last_script_error_line.is_some())
    })
    .expect("ERROR reply seen");
    println!("s6: ERROR reply visible after {:.1} ms", ms(t.elapsed()));
    assert_eq!(st.pending_tags, 0, "rejected move's tag dropped");
    assert!(
        matches!(
            st.last_failure,
            Some(hal::tm::TmCommandError::Rejected { tag: 1, .. })
        ),
        "{:?}",
        st.last_failure
    );
    std::thread::sleep(Duration::from_millis(100));
    let s = r.arm.stats();
    assert_eq!(
        (s.ln_script_errors, s.ln_commands_failed, s.ln_resends),
        (1, 1, 0)
    );
    assert_eq!(scripts_with_tag(&r, 1).len(), 1, "ERROR is not resent");
    assert!(r.mock_tm.motions().is_empty());

    // CPERR once (packet rejected, nothing queued): the same script is resent once and the
    // motion runs exactly once.
    r.mock_tm
        .inject(FaultEvent::at(0, Fault::ListenNodeCperr { code: 0x04 }));
    let t = Instant::now();
    r.arm.command(move_cmd(10.0, 2)).unwrap();
    assert!(
        wait_tag(&r, 2, Duration::from_secs(2)),
        "tag 2 completed after the resend"
    );
    println!(
        "s6: CPERR 04 -> resent -> tag 2 done after {:.1} ms",
        ms(t.elapsed())
    );
    let sc = scripts_with_tag(&r, 2);
    assert_eq!(sc.len(), 2, "sent, then resent once: {sc:?}");
    assert_eq!(
        sc[0].outcome,
        hil_tests::mock_tm::ScriptOutcome::Cperr(0x04)
    );
    assert_eq!(sc[1].outcome, hil_tests::mock_tm::ScriptOutcome::Ok);
    assert_eq!(sc[0].id, sc[1].id, "same script id");
    println!(
        "s6: resend reached the mock {:.2} ms after the CPERR'd packet",
        ms(sc[1].t - sc[0].t)
    );
    let s = r.arm.stats();
    assert_eq!(
        (s.ln_cperr, s.ln_resends, s.ln_retries_exhausted),
        (1, 1, 0)
    );
    assert_eq!(
        r.arm.status().unwrap().last_cperr.map(|c| c.code()),
        Some(0x04)
    );
    assert_eq!(r.mock_tm.motions_by_tag().get(&2), Some(&1));

    // Dropped reply: the script ran once at the TM; the driver times the reply out, asks
    // TMSTA 01 on the same connection (queued) and never resends; the tag completes.
    r.mock_tm.inject(FaultEvent::at(
        0,
        Fault::Drop {
            channel: Channel::ListenNode,
        },
    ));
    let sent_before = r.arm.stats().ln_scripts_sent;
    r.arm.command(move_cmd(20.0, 3)).unwrap();
    assert!(
        wait_tag(&r, 3, Duration::from_secs(2)),
        "tag 3 completed despite the lost reply"
    );
    wait_for(Duration::from_secs(1), || {
        (r.arm.stats().ln_verified_queued >= 1).then_some(())
    })
    .expect("lost reply verified by TMSTA 01");
    let s = r.arm.stats();
    assert!(s.ln_timeouts >= 1, "{s:?}");
    assert_eq!(s.ln_scripts_sent, sent_before + 1, "never re-sent");

    // Connection dropped mid-motion (on a tag poll): detected, reconnected, not repeated.
    r.arm.command(move_cmd(-40.0, 4)).unwrap();
    wait_for(Duration::from_millis(500), || {
        r.mock_tm.moving().then_some(())
    })
    .expect("moving");
    let cut = r.mock_tm.inject(FaultEvent::at(
        0,
        Fault::Disconnect {
            channel: Channel::ListenNode,
        },
    ));
    let lost = wait_for(Duration::from_secs(1), || {
        r.arm
            .status()
            .filter(|s| !s.listen_connected)
            .map(|_| Instant::now())
    })
    .expect("connection loss seen");
    println!("s6: Listen Node connection loss seen {:.1} ms after the peer cut it (tag polls every 50 ms)", ms(lost - cut));
    let back = wait_for(Duration::from_secs(2), || {
        r.arm
            .status()
            .filter(|s| s.listen_connected)
            .map(|_| Instant::now())
    })
    .expect("reconnected");
    println!(
        "s6: Listen Node reconnected {:.1} ms after the loss",
        ms(back - lost)
    );
    assert!(
        wait_tag(&r, 4, Duration::from_secs(3)),
        "tag 4 completed after the reconnect"
    );
    assert_eq!(r.arm.stats().ln_disconnects, 1);
    // Mission continues: a new move after the reconnect completes.
    r.arm.command(move_cmd(0.0, 5)).unwrap();
    assert!(wait_tag(&r, 5, Duration::from_secs(2)));
    let motions = r.mock_tm.motions();
    assert_eq!(motions.len(), 4, "tags 2-5 once each: {motions:?}");
    assert!(motions.iter().all(|m| m.completed));
    assert_eq!(
        r.mock_tm.motions_by_tag().into_iter().collect::<Vec<_>>(),
        vec![(2, 1), (3, 1), (4, 1), (5, 1)]
    );
    assert!(r.mock_tm.duplicated_motions().is_empty());
}

/// Scenario 6: CPERR on every attempt beyond `listen_retry_max`: resent exactly
/// `listen_retry_max` times, then a typed error, counted; nothing executed; the next move works.
#[test]
fn s6b_listen_node_cperr_beyond_retry_cap_is_a_typed_error() {
    let mut r = ln_rig(2);
    r.mock_tm
        .inject(FaultEvent::at(0, Fault::ListenNodeCperr { code: 0x02 }).times(3));
    let t = Instant::now();
    r.arm.command(move_cmd(15.0, 1)).unwrap();
    let st = wait_for(Duration::from_secs(2), || {
        r.arm.status().filter(|s| s.last_failure.is_some())
    })
    .expect("typed failure published");
    println!("s6b: retries exhausted after {:.1} ms", ms(t.elapsed()));
    assert_eq!(
        st.last_failure,
        Some(hal::tm::TmCommandError::RetriesExhausted {
            id: 1,
            tag: 1,
            attempts: 3,
            last_cperr: Some(hal::tm::listen_node::CpErr::Checksum),
        })
    );
    assert_eq!(st.pending_tags, 0, "the failed move's tag is dropped");
    let s = r.arm.stats();
    assert_eq!(
        (
            s.ln_cperr,
            s.ln_resends,
            s.ln_retries_exhausted,
            s.ln_commands_failed
        ),
        (3, 2, 1, 1),
        "{s:?}"
    );
    assert_eq!(scripts_with_tag(&r, 1).len(), 3);
    assert!(r.mock_tm.motions().is_empty(), "nothing executed");
    // The connection is fine: the next move runs (once).
    r.arm.command(move_cmd(5.0, 2)).unwrap();
    assert!(wait_tag(&r, 2, Duration::from_secs(2)));
    assert_eq!(r.mock_tm.motions().len(), 1);
    assert!(r.mock_tm.duplicated_motions().is_empty());

    // listen_retry_max = 0: no resend at all.
    let mut r0 = ln_rig(0);
    r0.mock_tm
        .inject(FaultEvent::at(0, Fault::ListenNodeCperr { code: 0x04 }));
    r0.arm.command(move_cmd(15.0, 1)).unwrap();
    wait_for(Duration::from_secs(2), || {
        r0.arm.status().and_then(|s| s.last_failure)
    })
    .expect("typed failure with retry 0");
    assert_eq!(r0.arm.stats().ln_resends, 0);
    assert_eq!(scripts_with_tag(&r0, 1).len(), 1);
}

/// Scenario 6: the connection drops while a motion script's reply is pending. Cut off after
/// the script ran (reply truncated, then closed): after the reconnect TMSTA 01 says queued ->
/// not resent. Cut before it ran: TMSTA 01 says `none` -> resent once. Each motion runs once.
#[test]
fn s6c_listen_node_connection_drop_mid_reply_no_duplicate() {
    let mut r = ln_rig(2);
    // Executed, reply cut mid-frame, connection closed.
    r.mock_tm.inject(FaultEvent::at(
        0,
        Fault::Corrupt {
            channel: Channel::ListenNode,
            corruption: Corruption::Truncated,
        },
    ));
    let t = Instant::now();
    r.arm.command(move_cmd(25.0, 1)).unwrap();
    let verified = wait_for(Duration::from_secs(3), || {
        (r.arm.stats().ln_verified_queued == 1).then(Instant::now)
    })
    .expect("verified after the reconnect");
    assert!(wait_tag(&r, 1, Duration::from_secs(3)), "tag 1 completed");
    println!(
        "s6c: cut mid-reply -> reconnect -> TMSTA 01 verified queued after {:.1} ms",
        ms(verified - t)
    );
    let s = r.arm.stats();
    assert_eq!((s.ln_disconnects, s.ln_resends), (1, 0), "{s:?}");
    assert_eq!(scripts_with_tag(&r, 1).len(), 1, "not resent");

    // Cut before the script ran (the mock closes on receiving it): resent after TMSTA 01 none.
    r.mock_tm.inject(FaultEvent::at(
        0,
        Fault::Disconnect {
            channel: Channel::ListenNode,
        },
    ));
    let t = Instant::now();
    r.arm.command(move_cmd(-25.0, 2)).unwrap();
    assert!(
        wait_tag(&r, 2, Duration::from_secs(3)),
        "tag 2 completed after the resend"
    );
    println!(
        "s6c: cut before exec -> reconnect -> TMSTA 01 none -> resent -> tag 2 done after {:.1} ms",
        ms(t.elapsed())
    );
    let s = r.arm.stats();
    assert_eq!(
        (s.ln_disconnects, s.ln_resends, s.ln_verify_queries),
        (2, 1, 2),
        "{s:?}"
    );
    assert_eq!(
        r.mock_tm.motions_by_tag().into_iter().collect::<Vec<_>>(),
        vec![(1, 1), (2, 1)]
    );
    assert!(r.mock_tm.duplicated_motions().is_empty());
    assert!(r.mock_tm.motions().iter().all(|m| m.completed));
}

/// Scenario 7: corrupt CAN traffic (wrong DLC, unknown ids, bad cannelloni version,
/// truncated datagrams, bad frame length): each rejected and counted; valid feedback keeps
/// flowing.
#[test]
fn s7_corrupt_can_rejected_and_counted() {
    let (r, clock) = rig(LoopbackOptions::default());
    let before = r.ugv.stats();
    let inject = |c: Corruption, n: u32| {
        r.mock_ugv.inject(
            FaultEvent::at(
                0,
                Fault::Corrupt {
                    channel: Channel::Can,
                    corruption: c,
                },
            )
            .times(n),
        );
        std::thread::sleep(Duration::from_millis(20 * u64::from(n) + 60));
    };
    inject(Corruption::WrongDlc, 3);
    inject(Corruption::UnknownId, 2);
    inject(Corruption::BadVersion, 4);
    inject(Corruption::Truncated, 2);
    inject(Corruption::BadLength, 1);
    let st = r.ugv.stats();
    println!("s7: link counters {st:?}");
    assert_eq!(st.wrong_dlc - before.wrong_dlc, 3);
    assert_eq!(st.unknown_id - before.unknown_id, 2);
    // Bad version (4), truncated (2) and bad length (1) datagrams: rejected by the transport.
    assert_eq!(st.transport_decode - before.transport_decode, 7, "{st:?}");
    assert_eq!(r.mock_ugv.stats.feedback_corrupted.get(), 12);
    // Valid feedback keeps flowing: within a bounded wait (1 s, for loaded CI machines) a
    // feedback sample younger than 60 ms must be seen.
    let deadline = std::time::Instant::now() + Duration::from_secs(1);
    let fresh = loop {
        let fb = r.ugv.feedback().expect("feedback");
        let age = clock.now().saturating_sub(fb.stamp);
        if age < Duration::from_millis(60) {
            break true;
        }
        if std::time::Instant::now() > deadline {
            break false;
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    assert!(fresh, "valid feedback keeps flowing");
    let fb = r.ugv.feedback().expect("feedback");
    assert_eq!(fb.vehicle_state, VehicleState::Normal);
}

/// Scenario 18: the controller goes away mid-motion (the process ends, or its rt thread dies
/// and the drivers are dropped on the way out). The arm is not left finishing a queued motion
/// with nobody watching: the TM driver's shutdown writes `StopAndClearBuffer()`, and the UGV
/// link's sends zero motion. At rest (nothing pending) the shutdown sends no stop.
#[test]
fn s18_driver_shutdown_mid_motion_stops_the_arm_and_the_ugv() {
    let (mut r, _clock) = rig(LoopbackOptions::default());
    // A quick move that completes: afterwards nothing is pending.
    r.arm.command(move_cmd(5.0, 1)).unwrap();
    assert!(wait_tag(&r, 1, Duration::from_secs(5)), "first move done");
    // A slow long move (~5 s), the UGV driving.
    r.arm.command(slow_long_move(2)).unwrap();
    let moving = wait_for(Duration::from_secs(2), || {
        let _ = r.ugv.command(UgvCommand::Motion {
            linear_mps: 0.3,
            angular_radps: 0.0,
        });
        r.mock_tm.moving().then_some(())
    });
    assert!(moving.is_some(), "arm moving before the shutdown");
    assert_eq!(r.mock_tm.stats.stop_and_clear.get(), 0);
    let t_down = Instant::now();
    r.arm.shutdown();
    r.ugv.shutdown();
    let stopped = wait_for(Duration::from_millis(500), || {
        (r.mock_tm.stats.stop_and_clear.get() == 1).then(Instant::now)
    })
    .expect("StopAndClearBuffer reached the arm at shutdown");
    println!(
        "s18: StopAndClearBuffer() at the TM {:.1} ms after the driver shutdown began",
        ms(stopped - t_down)
    );
    assert_eq!(r.arm.stats().shutdown_stops, 1);
    let q = r.mock_tm.joints_rad();
    std::thread::sleep(Duration::from_millis(50));
    assert_eq!(r.mock_tm.joints_rad(), q, "arm stopped");
    assert!(q[0] < 80f64.to_radians(), "stopped short of the target");
    let last = r
        .mock_ugv
        .commands()
        .into_iter()
        .last()
        .expect("UGV commands");
    assert_eq!(
        last.linear_mps, 0.0,
        "the UGV link's last word is zero motion"
    );

    // At rest: a shutdown sends no stop.
    let (mut r, _clock) = rig(LoopbackOptions::default());
    r.arm.command(move_cmd(5.0, 1)).unwrap();
    assert!(wait_tag(&r, 1, Duration::from_secs(5)), "move done");
    r.arm.shutdown();
    std::thread::sleep(Duration::from_millis(50));
    assert_eq!(r.mock_tm.stats.stop_and_clear.get(), 0, "nothing to stop");
    assert_eq!(r.arm.stats().shutdown_stops, 0);
}
