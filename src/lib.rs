//! The closed-loop tool of the LDO-SMC active-suspension stack: runs the plant emulator and
//! the ECU as CAN nodes (or the controller on exact states), reproduces the paper's tables,
//! sweeps robustness grids and draws the figures.
#![deny(missing_docs)]

pub mod cli;
pub mod closed_loop;
pub mod harness;
pub mod plot;
pub mod report;
pub mod safety_matrix;
pub mod sensor_study;
pub mod spec;
pub mod sweep;
pub mod table5;
pub mod tables;

/// The paper's reference tables (one module, in the plant emulator's crate).
pub use plant_emulator::paper;
