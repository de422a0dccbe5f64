//! AgileX UGV over CAN (issue 4): frame type, protocol-V2 codec, cannelloni codec, transports
//! and the [`UgvLink`] driver.

pub mod agilex;
pub mod cannelloni;
pub mod frame;
pub mod latest;
pub mod link;
pub mod transport;

pub use frame::CanFrame;
pub use link::{UgvLink, UgvLinkConfig, UgvLinkStatus, UgvStats};
pub use transport::{open_bus, CanTransport, CannelloniUdp, SocketCan, TransportError};
