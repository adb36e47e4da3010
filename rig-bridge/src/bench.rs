//! The bench I/O boundary: what the bridge reads from and writes to the test bench.
//!
//! Two implementations: [`crate::linux::LinuxBench`] (sysfs PWM, GPIO character device, Linux
//! counter subsystem, IIO) and [`crate::sim::SimBench`] (Table 4 plant, DC-motor model, road
//! servo). The bridge's logic ([`crate::node::BridgeNode`]) sees only this trait's data.

use std::path::PathBuf;

/// Raw bench readings of one cycle, before calibration.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BenchSample {
    /// Sprung (blue) plate encoder [counts].
    pub sprung_counts: i64,
    /// Unsprung (red) plate encoder [counts].
    pub unsprung_counts: i64,
    /// Road (silver) plate encoder [counts].
    pub road_counts: i64,
    /// Accelerometer z reading, `(raw + offset) * scale` [m/s^2], gravity included.
    pub accel_mps2: f64,
    /// E-stop input is active (already corrected for active-low wiring).
    pub estop_active: bool,
    /// Suspension motor current if the bench measures it [A] (the Linux bench does not; the
    /// bridge then uses its model).
    pub motor_current_a: Option<f64>,
}

/// Command to one PWM H-bridge.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MotorDrive {
    /// Driver enabled (enable line high). Disabled means the bridge is high impedance.
    pub enabled: bool,
    /// Direction line high.
    pub forward: bool,
    /// PWM duty cycle [-], 0..=1.
    pub duty: f64,
}

impl MotorDrive {
    /// Driver disabled, zero duty.
    pub const OFF: MotorDrive = MotorDrive {
        enabled: false,
        forward: false,
        duty: 0.0,
    };

    /// Signed terminal voltage this drive applies on a supply of `supply_v` [V]
    /// (zero when disabled).
    pub fn terminal_voltage(&self, supply_v: f64) -> f64 {
        if !self.enabled {
            return 0.0;
        }
        let s = if self.forward { 1.0 } else { -1.0 };
        s * self.duty.clamp(0.0, 1.0) * supply_v
    }
}

/// Everything the bridge writes to the bench in one cycle.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BenchDrive {
    /// The suspension motor between the sprung and unsprung plates.
    pub actuator: MotorDrive,
    /// The road servo under the road plate.
    pub road: MotorDrive,
}

impl BenchDrive {
    /// Both drivers off.
    pub const OFF: BenchDrive = BenchDrive {
        actuator: MotorDrive::OFF,
        road: MotorDrive::OFF,
    };
}

/// Bench I/O errors; each names the path or line involved.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// A sysfs or device file could not be opened, read or written.
    #[error("{what} {path}: {source}")]
    Io {
        /// What was attempted, e.g. "cannot write".
        what: &'static str,
        /// The file.
        path: PathBuf,
        /// Underlying error.
        source: std::io::Error,
    },
    /// A file held something unexpected.
    #[error("bad contents in {path}: {found:?} ({expected})")]
    BadValue {
        /// The file.
        path: PathBuf,
        /// What was read.
        found: String,
        /// What was expected.
        expected: &'static str,
    },
    /// A GPIO request or access failed.
    #[error("GPIO {chip} line {line}: {message}")]
    Gpio {
        /// The chip device path.
        chip: PathBuf,
        /// The line offset.
        line: u32,
        /// What went wrong.
        message: String,
    },
    /// The calibration lacks something the backend needs.
    #[error("calibration: {0}")]
    Config(String),
}

/// A test bench: read sensors, write drives. Implementations never block for long (sysfs
/// reads and writes only) and never retry.
pub trait Bench {
    /// Reads all sensors.
    fn sample(&mut self) -> Result<BenchSample, BenchError>;
    /// Writes both drives.
    fn apply(&mut self, drive: &BenchDrive) -> Result<(), BenchError>;
    /// Called once at the end of every bus cycle, after [`Bench::apply`]. A physical bench
    /// does nothing (time passes on its own); the simulated bench integrates one cycle.
    fn end_cycle(&mut self) {}
    /// Turns both drives off (best effort on every output, first error returned).
    fn motor_off(&mut self) -> Result<(), BenchError> {
        self.apply(&BenchDrive::OFF)
    }
}
