//! `rt`: the deterministic control process of phenobot (ARCHITECTURE.md "Threads and data flow").
//!
//! One fixed-rate real-time thread runs the mission state machine ([`mission`]) through the
//! [`exec`] executor; a lower-priority planner thread ([`planner_thread`]) runs the planner crate
//! under budgets; a camera thread ([`camera_thread`]) fills preallocated [`pool`] frames; a logger
//! thread writes the [`flightlog`]. Threads meet only through the bounded lock-free [`queues`].

pub mod config;
pub mod exec;
pub mod flightlog;
pub mod pool;
pub mod queues;
pub mod report;
pub mod safety;
pub mod watchdog;
pub mod mission;
pub mod telemetry;
pub mod camera_thread;
pub mod planner_thread;
pub mod rig;
pub mod rt_loop;
pub mod logger;
pub mod run;
pub mod setup;
pub mod calibrate;
pub mod outputs;
