//! Hardware-in-the-loop test rig for phenobot (issue 7): mock CAN / Modbus / Listen Node peers
//! that the real `hal` drivers talk to over loopback, scripted fault plans, and the scenario
//! tests under `tests/`.
//!
//! - [`mock_tm`]: a TM5-900 peer (Modbus TCP status server + Listen Node server).
//! - [`mock_ugv`]: an AgileX protocol-V2 UGV peer over cannelloni UDP (or SocketCAN).
//! - [`loopback`]: both mocks plus the real drivers connected to them (`hal = "loopback"`).
//! - [`fault_plan`]: scripted faults (drop, delay, stall, corrupt, disconnect, e-stop, ...).
//! - [`sim_d435`]: the D435's colour / depth V4L2 frames rendered from the simulated world at
//!   the mocks' pose, for the `hal = "real"` camera path.
//!
//! The library depends on `hal` only, so the control process can link it for
//! `hal = "loopback"`.

pub mod fault_plan;
pub mod loopback;
pub mod mock_tm;
pub mod mock_ugv;
pub mod sim_d435;
pub mod stats;

pub use fault_plan::{Channel, Corruption, Fault, FaultEvent, FaultPlan, FaultSchedule};
pub use loopback::{start_loopback, LoopbackError, LoopbackOptions, LoopbackRig};
pub use mock_tm::{MockTm, MockTmConfig, MockTmHandle};
pub use mock_ugv::{MockUgv, MockUgvConfig, MockUgvHandle};

/// Errors starting a mock peer.
#[derive(Debug, thiserror::Error)]
pub enum MockError {
    #[error("cannot bind {addr}: {source}")]
    Bind {
        addr: std::net::SocketAddr,
        source: std::io::Error,
    },
    #[error("mock config: {0}")]
    Config(String),
    #[error("mock I/O: {0}")]
    Io(std::io::Error),
}
