//! Quarter-car plant emulator for the LDO-SMC active-suspension stack.
//!
//! The paper's quarter car (eqs (1)-(10)), its non-ideal actuator (eqs (11)-(15)), the roads
//! (eqs (45), (46)), the sensors, the ride metrics (eqs (16)-(18)) as pure code, and a sans-IO
//! CAN node around them. The `car` preset fixes two misprints of the paper's Table 1 ([`params`]).
//!
//! Quick start (the ideal-path / sampled-path physics without CAN):
//! ```
//! use plant_emulator::prelude::*;
//! let mut sim = QuarterCarSim::new(
//!     QuarterCarParams::car(),
//!     ActuatorConfig::paper_dead_zone().build().unwrap(),
//!     RoadSpec::from_name("bump-dip", 0).unwrap().build(None).unwrap(),
//!     SensorConfig::default(),
//!     1e-3 / DEFAULT_SUBSTEPS as f64,
//! ).unwrap();
//! for _ in 0..100 {
//!     let out = sim.step(0.0, 1e-3); // passive: v = 0
//!     assert!(out.sprung_accel_mps2.is_finite());
//! }
//! let row = sim.metrics().row();
//! assert!(row.rms_accel_mps2 > 0.0);
//! ```
#![deny(missing_docs)]

pub mod actuator;
pub mod metrics;
pub mod node;
pub mod paper;
pub mod params;
pub mod passive;
pub mod road;
#[cfg(feature = "shell")]
pub mod rt;
pub mod scenario;
pub mod sensors;
#[cfg(feature = "shell")]
pub mod shell;
pub mod sim;
pub mod trace;

/// The names most users need.
pub mod prelude {
    pub use crate::actuator::{Actuator, ActuatorConfig, ActuatorKind, ActuatorModel};
    pub use crate::metrics::{RideExtras, RideMetrics, RideRow};
    pub use crate::params::{DamperForm, LiftOff, QuarterCarParams};
    pub use crate::road::{Road, RoadSample, RoadSpec};
    pub use crate::sensors::{SensorConfig, SensorReading};
    pub use crate::sim::{
        ContinuousController, FnController, OneStateController, QuarterCarSim, State, StepOutput,
        DEFAULT_SUBSTEPS,
    };
}
