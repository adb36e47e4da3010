//! Active-suspension ECU: the paper's LDO-SMC (eqs (25)-(32)) with state estimation, a safety
//! supervisor and a sans-IO node core for CAN; the `ecu` binary runs it on SocketCAN.
#![deny(missing_docs)]

pub mod config;
pub mod controller;
pub mod core;
pub mod estimator;
pub mod node;
pub mod shell;
pub mod stability;
pub mod supervisor;
