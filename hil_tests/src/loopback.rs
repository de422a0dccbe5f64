//! The in-process "loopback rig" (issue 7: `hal = "loopback"`): starts both mock peers on
//! 127.0.0.1 ephemeral ports and returns the *real* drivers (`hal::tm::Tm5Driver`,
//! `hal::ugv::UgvLink` over `CannelloniUdp`) connected to them, so the whole protocol stack runs
//! without hardware. With `sim_shared`, the mocks mirror the true joints and UGV pose into a
//! `hal::sim::SimShared`, so a simulated camera / marker detector can look through them.
//!
//! Depends on `hal` only: the control process (`rt`) can call [`start_loopback`] for
//! `hal = "loopback"` once it links this crate.

use crate::fault_plan::FaultPlan;
use crate::mock_tm::{MockTm, MockTmConfig, MockTmExtras, MockTmHandle};
use crate::mock_ugv::{MockUgv, MockUgvConfig, MockUgvExtras, MockUgvHandle};
use crate::MockError;
use hal::tm::{Tm5Config, Tm5Driver, Tm5Error};
use hal::ugv::{CannelloniUdp, TransportError, UgvLink, UgvLinkConfig};
use hal::Clock;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// What to start.
#[derive(Clone, Debug, Default)]
pub struct LoopbackOptions {
    pub mock_tm: MockTmConfig,
    pub mock_ugv: MockUgvConfig,
    pub tm_faults: FaultPlan,
    pub ugv_faults: FaultPlan,
    /// Driver settings; the addresses are replaced by the mocks' bound ones.
    pub tm_driver: Tm5Config,
    pub ugv_link: UgvLinkConfig,
    /// Mirror the mocks' true joints / pose here (loopback camera and marker detector).
    pub sim_shared: Option<Arc<hal::sim::SimShared>>,
}

/// Why the rig could not start.
#[derive(Debug, thiserror::Error)]
pub enum LoopbackError {
    #[error(transparent)]
    Mock(#[from] MockError),
    #[error("tm driver: {0}")]
    Tm(#[from] Tm5Error),
    #[error("ugv transport: {0}")]
    Transport(#[from] TransportError),
    #[error("ugv link: {0}")]
    Link(std::io::Error),
    #[error("drivers not ready within {0:?} (no arm sample / listen node / UGV feedback)")]
    NotReady(Duration),
}

/// The running rig. Fields drop in order: drivers first, then the mocks.
pub struct LoopbackRig {
    pub arm: Tm5Driver,
    pub ugv: UgvLink,
    pub mock_tm: MockTmHandle,
    pub mock_ugv: MockUgvHandle,
}

impl std::fmt::Debug for LoopbackRig {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LoopbackRig")
            .field("modbus", &self.mock_tm.modbus_addr)
            .field("listen_node", &self.mock_tm.listen_addr)
            .field("ugv", &self.mock_ugv.addr)
            .finish()
    }
}

/// Starts both mocks and the real drivers pointed at them (does not wait for readiness; see
/// [`LoopbackRig::wait_ready`]).
pub fn start_loopback(
    opts: LoopbackOptions,
    clock: Arc<dyn Clock>,
) -> Result<LoopbackRig, LoopbackError> {
    let mock_tm = MockTm::spawn_with(
        opts.mock_tm,
        opts.tm_faults,
        MockTmExtras {
            sim_shared: opts.sim_shared.clone(),
        },
    )?;
    let mock_ugv = MockUgv::spawn_with(
        opts.mock_ugv,
        opts.ugv_faults,
        MockUgvExtras {
            sim_shared: opts.sim_shared,
        },
    )?;
    let mut tm_cfg = opts.tm_driver;
    tm_cfg.modbus_addr = mock_tm.modbus_addr.to_string();
    tm_cfg.listen_node_addr = Some(mock_tm.listen_addr.to_string());
    let arm = Tm5Driver::start(tm_cfg, clock.clone())?;
    let remote = mock_ugv
        .addr
        .ok_or_else(|| MockError::Config("loopback rig needs the UDP mock UGV".into()))?;
    let transport = CannelloniUdp::bind(SocketAddr::from(([127, 0, 0, 1], 0)), remote)?;
    let ugv = UgvLink::start(transport, opts.ugv_link, clock).map_err(LoopbackError::Link)?;
    Ok(LoopbackRig {
        arm,
        ugv,
        mock_tm,
        mock_ugv,
    })
}

impl LoopbackRig {
    /// Waits (bounded) until the arm has a sample, the Listen Node is connected and the UGV
    /// link has feedback.
    pub fn wait_ready(&self, within: Duration) -> Result<(), LoopbackError> {
        let end = Instant::now() + within;
        while Instant::now() < end {
            let arm_ok = self
                .arm
                .status()
                .is_some_and(|s| s.has_sample && s.listen_connected);
            let ugv_ok = self.ugv.status().is_some_and(|s| s.has_feedback);
            if arm_ok && ugv_ok {
                return Ok(());
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        Err(LoopbackError::NotReady(within))
    }
}
