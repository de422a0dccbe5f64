//! AgileX UGV over CAN (issue 4): frame type, protocol-V2 codec, cannelloni codec, transports
//! and the [`UgvLink`] driver.

pub mod agilex;
pub mod cannelloni;
pub mod frame;
pub mod transport;

pub use frame::CanFrame;
