//! `hal = "loopback"` (issue 7): the mission talks to the *real* drivers — `hal::tm::Tm5Driver`
//! (Modbus TCP status + Listen Node scripts) and `hal::ugv::UgvLink` (AgileX V2 over cannelloni
//! UDP) — connected to the in-process mock peers of `hil_tests` on 127.0.0.1 ephemeral ports.
//! The mocks move the simulated world's arm and UGV (`SimShared`), so the simulated camera and
//! marker detector see what the real protocol stack commanded.

use crate::config::Config;
use crate::rig::{counter_pairs, sim_rig_on, CounterSource, Rig, RigError};
use crate::setup;
use hal::sim::SimShared;
use hal::Clock;
use hil_tests::loopback::{start_loopback, LoopbackOptions};
use hil_tests::{FaultPlan, MockTmConfig, MockUgvConfig};
use std::sync::Arc;
use std::time::Duration;

/// Scripted faults for the loopback peers (tests; `phenobot run` uses none).
#[derive(Clone, Debug, Default)]
pub struct LoopbackFaults {
    pub tm: FaultPlan,
    pub ugv: FaultPlan,
}

/// How long the drivers may take to connect and see their first samples.
pub const READY_WITHIN: Duration = Duration::from_secs(5);

/// Starts the mock peers and the real drivers, around the simulated row of `cfg.sim`.
pub fn loopback_rig(
    cfg: &Config,
    clock: Arc<dyn Clock>,
    faults: LoopbackFaults,
) -> Result<Rig, RigError> {
    let sim = setup::hal_sim_config(cfg);
    let shared = Arc::new(SimShared::new(sim.arm.q_start_rad, sim.ugv.start_xy_yaw));
    let max = if cfg.mission.max_plants > 0 {
        cfg.mission.max_plants as usize
    } else {
        usize::MAX
    };
    let mut rig = sim_rig_on(&sim, cfg.sim.seed, max, shared.clone())?;
    let t = &cfg.tm;
    let opts = LoopbackOptions {
        mock_tm: MockTmConfig {
            q0_deg: sim.arm.q_start_rad.map(f64::to_degrees),
            unit_id: t.modbus_unit_id,
            ..Default::default()
        },
        mock_ugv: MockUgvConfig {
            start_xy_yaw: sim.ugv.start_xy_yaw,
            ..Default::default()
        },
        tm_faults: faults.tm,
        ugv_faults: faults.ugv,
        // Addresses are replaced by the mocks' bound ones.
        tm_driver: t.driver_config(),
        ugv_link: hal::ugv::UgvLinkConfig {
            motion_period_ms: u64::from(cfg.can.command_period_ms),
            ..Default::default()
        },
        sim_shared: Some(shared),
    };
    let lb = start_loopback(opts, clock).map_err(|e| RigError::Loopback(e.to_string()))?;
    lb.wait_ready(READY_WITHIN)
        .map_err(|e| RigError::Loopback(e.to_string()))?;
    let tm_counters = lb.arm.counters();
    let ugv_counters = lb.ugv.counters();
    rig.counters = vec![
        CounterSource {
            driver: "tm5".into(),
            read: Box::new(move || counter_pairs(&tm_counters.snapshot())),
        },
        CounterSource {
            driver: "ugv".into(),
            read: Box::new(move || counter_pairs(&ugv_counters.snapshot())),
        },
    ];
    let hil_tests::loopback::LoopbackRig {
        arm,
        ugv,
        mock_tm,
        mock_ugv,
    } = lb;
    rig.arm = Box::new(arm);
    rig.ugv = Box::new(ugv);
    rig.guards.push(Box::new(mock_tm));
    rig.guards.push(Box::new(mock_ugv));
    Ok(rig)
}
