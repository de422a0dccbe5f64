//! TM5-900 (issue 4): Modbus register map, Listen Node protocol and the [`Tm5Driver`].

pub mod config;
pub mod driver;
pub mod listen_node;
pub mod oneshot;
pub mod registers;

pub use config::{Tm5Config, Tm5ConfigError, LISTEN_RETRY_MAX_LIMIT};
pub use driver::{DriverStats, Tm5Driver, Tm5Error, TmCommandError, TmCounters, TmStatus};
