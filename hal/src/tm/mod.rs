//! TM5-900 (issue 4): Modbus register map, Listen Node protocol and the [`Tm5Driver`].

pub mod listen_node;
pub mod registers;
