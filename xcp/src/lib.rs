//! The suspension ECU's XCP slave (ASAM MCD-1 XCP 1.x on CAN): command packets in, response
//! and DAQ packets out, with time passed in (sans-IO, like the nodes). The transport is the
//! shell's: a raw CAN socket on the ids of `dbc/calibration.toml`.
//!
//! No XCP slave crate is published for Rust (`xcp-core` builds master frames only), so the
//! protocol is written here from the standard's tables ([`protocol`]).
//!
//! - [`description`]: `dbc/calibration.toml` (ids, address space, events, measurements,
//!   characteristics), validated once;
//! - [`slave`]: the command processor, calibration pages, dynamic DAQ with a bus-load budget;
//! - [`plan`]: a DAQ configuration in a file, checked and its bus load computed as the slave does;
//! - [`a2l`]: the A2L generated from the same description.
#![deny(missing_docs)]

pub mod a2l;
pub mod description;
pub mod plan;
pub mod protocol;
pub mod slave;

pub use description::{Description, DescriptionError, ScalarType, WritableWhile};
pub use protocol::ErrorCode;
pub use slave::{Calibrate, DaqCounters, Refusal, XcpSlave};
