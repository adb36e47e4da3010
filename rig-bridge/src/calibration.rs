//! Bench calibration: TOML (serde, unknown keys refused), validated once at load.
//!
//! Every physical value carries its unit in its key name. [`Calibration::from_toml_str`] parses
//! and validates; a bad value is an error naming the key, the value and the allowed range, so
//! nothing downstream ever sees an unchecked number.
//!
//! # How encoder counts map to metres
//! The paper's rig (Section 6) senses the plates with 10-bit optical encoders: 1024 counts per
//! revolution of the encoder shaft, as reported by the Linux counter (`count` in
//! `/sys/bus/counter/devices/counterN/countM/count`, already quadrature-decoded). The shaft
//! turns on a rack (or a cable capstan) of pitch radius `r`, so one revolution is `2 pi r`
//! metres of plate travel and
//! `counts_per_metre = 1024 / (2 pi r)`. The example files use `r = 6.35 mm`
//! (a quarter-inch pinion): 25 664 counts/m, 39.0 um per count. The bridge turns counts into
//! metres with `(counts - counts_at_start) / counts_per_metre`, so the plates must be at rest
//! at their static equilibrium when the bridge starts (the DBC's x1 is a deviation from it).

use can_protocol::{AppMessage as _, Command};
use config_check::{Checker, Range};
use serde::Deserialize;
use std::fmt;
use std::path::{Path, PathBuf};

/// Errors found while loading a calibration.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    /// The file could not be read.
    #[error("cannot read calibration file {path}: {source}")]
    Io {
        /// File path.
        path: PathBuf,
        /// Underlying error.
        source: std::io::Error,
    },
    /// TOML syntax error, wrong type or unknown key.
    #[error("calibration {origin}: {message}")]
    Parse {
        /// File name (or `<string>`).
        origin: String,
        /// The parser's message (names the key and line).
        message: String,
    },
    /// A value outside its allowed range (names file, key, value and range).
    #[error(transparent)]
    Invalid(#[from] config_check::Invalid),
}

/// Sign convention of an axis or a drive.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Polarity {
    /// Positive raw value is positive physical value (up / extending).
    #[default]
    Normal,
    /// Positive raw value is negative physical value.
    Inverted,
}

impl Polarity {
    /// +1.0 or -1.0.
    pub fn sign(self) -> f64 {
        match self {
            Polarity::Normal => 1.0,
            Polarity::Inverted => -1.0,
        }
    }
}

/// Which non-ideal actuator the bridge emulates in logic (the paper's rig has an ideal motor;
/// Section 6: "the non-idealities are introduced by using control logic").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ActuatorModel {
    /// N(v) = k v, eq. (15) with d = 0.
    #[default]
    Ideal,
    /// Dead-zone, eqs. (11)-(12): m = 1.8, b_l = -3, b_r = 2 (Section 6).
    DeadZone,
    /// Hysteresis, eqs. (13)-(14), Bouc-Wen: mu1 = 1.8, mu2 = 1, gamma = 2, alpha = 1, n = 1.
    Hysteresis,
}

impl fmt::Display for ActuatorModel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            ActuatorModel::Ideal => "ideal",
            ActuatorModel::DeadZone => "dead-zone",
            ActuatorModel::Hysteresis => "hysteresis",
        })
    }
}

/// Counts per metre and sign of the three plate encoders.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderCalibration {
    /// Sprung (blue) plate encoder [counts/m].
    pub sprung_counts_per_metre: f64,
    /// Unsprung (red) plate encoder [counts/m].
    pub unsprung_counts_per_metre: f64,
    /// Road (silver) plate encoder [counts/m].
    pub road_counts_per_metre: f64,
    /// Encoder counts per shaft revolution (10-bit: 1024); used by the simulated bench to
    /// quantise, and documented here so the counts-per-metre figure can be checked.
    #[serde(default = "default_counts_per_rev")]
    pub counts_per_rev: u32,
    /// Sign of all three encoders (positive up).
    #[serde(default)]
    pub polarity: Polarity,
}

fn default_counts_per_rev() -> u32 {
    1024
}

/// Sprung-plate accelerometer (IIO): physical = polarity * raw * scale - gravity.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AccelCalibration {
    /// Gravity removed from the reading at rest [m/s^2].
    #[serde(default = "default_gravity")]
    pub gravity_mps2: f64,
    /// Sign (positive up).
    #[serde(default)]
    pub polarity: Polarity,
}

fn default_gravity() -> f64 {
    9.80665
}

/// Brushed DC motor with gearing to a linear force.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorCalibration {
    /// Torque constant k_t [N m/A].
    pub torque_constant_nm_per_a: f64,
    /// Back-EMF constant k_e [V s/rad].
    pub back_emf_v_s_per_rad: f64,
    /// Armature resistance R [ohm].
    pub armature_resistance_ohm: f64,
    /// Armature inductance L [H].
    pub armature_inductance_h: f64,
    /// Gearbox ratio (motor turns per output turn) [-].
    pub gear_ratio: f64,
    /// Gearbox efficiency [-], (0, 1].
    #[serde(default = "default_efficiency")]
    pub gear_efficiency: f64,
    /// Rack-and-pinion pitch radius or lever radius turning torque into force [m].
    pub pinion_radius_m: f64,
    /// Drive polarity: Normal means positive duty (direction line high) pushes the plates apart.
    #[serde(default)]
    pub polarity: Polarity,
}

fn default_efficiency() -> f64 {
    1.0
}

impl MotorCalibration {
    /// Linear force per armature current [N/A]: eta * G * k_t / r.
    pub fn force_per_amp(&self) -> f64 {
        self.gear_efficiency * self.gear_ratio * self.torque_constant_nm_per_a
            / self.pinion_radius_m
    }
    /// Back-EMF per linear velocity [V/(m/s)]: G * k_e / r.
    pub fn emf_per_mps(&self) -> f64 {
        self.gear_ratio * self.back_emf_v_s_per_rad / self.pinion_radius_m
    }
}

/// What the PWM command of the suspension motor's amplifier means.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum DriveMode {
    /// Plain H-bridge: duty x supply is the terminal voltage. The bridge adds the back-EMF
    /// it estimates from the encoders (if `back_emf_compensation`).
    #[default]
    Voltage,
    /// Current-mode (torque-mode) amplifier: duty x `current_full_scale_a` is the current
    /// set-point, held by the amplifier's own analog PI current loop (bandwidth
    /// `current_loop_bandwidth_hz`), which rejects the back-EMF.
    Current,
}

/// PWM drive of the suspension motor.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DriveCalibration {
    /// Amplifier type.
    #[serde(default)]
    pub mode: DriveMode,
    /// Current mode: the current set-point at 100 % duty [A].
    #[serde(default = "default_full_scale")]
    pub current_full_scale_a: f64,
    /// Current mode: closed-loop bandwidth of the amplifier's current loop [Hz] (used by the
    /// simulated bench).
    #[serde(default = "default_loop_bw")]
    pub current_loop_bandwidth_hz: f64,
    /// H-bridge supply voltage [V].
    pub supply_voltage_v: f64,
    /// PWM frequency [Hz].
    pub pwm_frequency_hz: f64,
    /// Add k_e * omega (from the encoders' relative velocity) to the drive voltage.
    #[serde(default = "default_true")]
    pub back_emf_compensation: bool,
}

fn default_true() -> bool {
    true
}
fn default_full_scale() -> f64 {
    10.0
}
fn default_loop_bw() -> f64 {
    2000.0
}

/// Safety limits.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LimitCalibration {
    /// Motor current limit [A]: demands are clamped to it; a measured (or, on Linux,
    /// modelled) current above it trips the motor off.
    pub current_a: f64,
    /// Motor terminal voltage limit [V]: drive voltage is clamped to it; must not exceed the
    /// supply voltage.
    pub voltage_v: f64,
    /// Suspension travel (rattle-space) limit on |x1 - x3| [m]: beyond it the motor is off
    /// until the deflection is back below `travel_rearm_fraction * travel_m`.
    pub travel_m: f64,
    /// Re-arm fraction of the travel limit [-], (0, 1).
    #[serde(default = "default_rearm")]
    pub travel_rearm_fraction: f64,
    /// How long a current trip keeps the motor off [ms].
    #[serde(default = "default_trip_hold")]
    pub trip_hold_ms: u32,
    /// No valid command for this long -> motor off [ms]; default and maximum the DBC's
    /// ActuatorCommand `E2ETimeoutMs`.
    #[serde(default = "default_cmd_timeout")]
    pub command_timeout_ms: u32,
}

fn default_rearm() -> f64 {
    0.8
}
fn default_trip_hold() -> u32 {
    100
}
fn default_cmd_timeout() -> u32 {
    Command::SPEC.timeout_ms
}

/// The road plate's servo and its position loop (run by the bridge on both backends).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoadServoCalibration {
    /// The servo's motor and gearing.
    pub motor: MotorCalibration,
    /// Moving mass of the road plate and servo output, reflected to the plate [kg].
    pub plate_mass_kg: f64,
    /// Position-loop proportional gain [N/m].
    pub kp_n_per_m: f64,
    /// Position-loop derivative gain [N s/m].
    pub kd_n_s_per_m: f64,
    /// Cut-off of the loop's velocity filter on the quantised encoder [Hz].
    pub velocity_filter_hz: f64,
    /// Current limit of the servo [A].
    pub current_limit_a: f64,
}

/// Linux backend wiring (only needed with `--bench linux`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinuxCalibration {
    /// Prefix for every sysfs path (`/` on a real board, a temp folder in tests).
    #[serde(default = "default_root")]
    pub sysfs_root: PathBuf,
    /// PWM chip N of `/sys/class/pwm/pwmchipN`.
    pub pwm_chip: u32,
    /// PWM channel of the suspension motor.
    pub actuator_pwm_channel: u32,
    /// PWM channel of the road servo.
    pub road_pwm_channel: u32,
    /// GPIO character device, e.g. `/dev/gpiochip0` (not under `sysfs_root`).
    pub gpio_chip: PathBuf,
    /// GPIO line: suspension motor direction.
    pub actuator_direction_line: u32,
    /// GPIO line: suspension motor driver enable.
    pub actuator_enable_line: u32,
    /// GPIO line: road servo direction.
    pub road_direction_line: u32,
    /// GPIO line: road servo driver enable.
    pub road_enable_line: u32,
    /// GPIO line: e-stop input.
    pub estop_line: u32,
    /// E-stop input is active when the line reads low (normally-closed loop to ground).
    #[serde(default = "default_true")]
    pub estop_active_low: bool,
    /// Counter `[device, count]` of the sprung encoder: `counter<d>/count<c>/count`.
    pub sprung_counter: [u32; 2],
    /// Counter `[device, count]` of the unsprung encoder.
    pub unsprung_counter: [u32; 2],
    /// Counter `[device, count]` of the road encoder.
    pub road_counter: [u32; 2],
    /// IIO device N of `/sys/bus/iio/devices/iio:deviceN` (accelerometer).
    pub iio_device: u32,
}

fn default_root() -> PathBuf {
    PathBuf::from("/")
}

/// Simulated-bench options (ignored by the Linux backend).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimCalibration {
    /// Accelerometer white-noise density [(m/s^2)/sqrt(Hz)].
    #[serde(default = "default_accel_noise")]
    pub accel_noise_density: f64,
    /// Accelerometer anti-alias band (first order) [Hz].
    #[serde(default = "default_accel_band")]
    pub accel_bandwidth_hz: f64,
    /// IIO scale of the simulated accelerometer [m/s^2 per raw count].
    #[serde(default = "default_accel_scale")]
    pub accel_scale_mps2_per_count: f64,
    /// Integration sub-steps per 1 ms bus cycle.
    #[serde(default = "default_substeps")]
    pub substeps: u32,
    /// Noise seed.
    #[serde(default)]
    pub seed: u64,
}

fn default_accel_noise() -> f64 {
    1e-3
}
fn default_accel_band() -> f64 {
    500.0
}
fn default_accel_scale() -> f64 {
    // A 16-bit +-2 g part: 4 g / 65536 counts = 5.99e-4 m/s^2 per count.
    9.80665 * 4.0 / 65536.0
}
fn default_substeps() -> u32 {
    10
}

impl Default for SimCalibration {
    fn default() -> Self {
        SimCalibration {
            accel_noise_density: default_accel_noise(),
            accel_bandwidth_hz: default_accel_band(),
            accel_scale_mps2_per_count: default_accel_scale(),
            substeps: default_substeps(),
            seed: 0,
        }
    }
}

/// Whole bench calibration, validated.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    /// Plate encoders.
    pub encoders: EncoderCalibration,
    /// Sprung-plate accelerometer.
    #[serde(default = "default_accel_cal")]
    pub accelerometer: AccelCalibration,
    /// Suspension motor (the actuator between the sprung and unsprung plates).
    pub motor: MotorCalibration,
    /// H-bridge drive of the suspension motor.
    pub drive: DriveCalibration,
    /// Safety limits.
    pub limits: LimitCalibration,
    /// Which actuator non-ideality the bridge emulates in logic.
    #[serde(default)]
    pub actuator_model: ActuatorModel,
    /// Road servo and its position loop.
    pub road_servo: RoadServoCalibration,
    /// Linux wiring (required for `--bench linux`).
    #[serde(default)]
    pub linux: Option<LinuxCalibration>,
    /// Simulated bench options.
    #[serde(default)]
    pub sim: SimCalibration,
}

fn default_accel_cal() -> AccelCalibration {
    AccelCalibration {
        gravity_mps2: default_gravity(),
        polarity: Polarity::Normal,
    }
}

fn check_motor(c: &Checker<'_>, m: &MotorCalibration) -> Result<(), CalibrationError> {
    c.f64(
        "torque_constant_nm_per_a",
        m.torque_constant_nm_per_a,
        Range::open_closed(0.0, 10.0),
    )?;
    c.f64(
        "back_emf_v_s_per_rad",
        m.back_emf_v_s_per_rad,
        Range::open_closed(0.0, 10.0),
    )?;
    c.f64(
        "armature_resistance_ohm",
        m.armature_resistance_ohm,
        Range::open_closed(0.0, 1000.0),
    )?;
    c.f64(
        "armature_inductance_h",
        m.armature_inductance_h,
        Range::open_closed(0.0, 1.0),
    )?;
    c.f64("gear_ratio", m.gear_ratio, Range::open_closed(0.0, 1000.0))?;
    c.f64(
        "gear_efficiency",
        m.gear_efficiency,
        Range::open_closed(0.0, 1.0),
    )?;
    c.f64(
        "pinion_radius_m",
        m.pinion_radius_m,
        Range::open_closed(0.0, 1.0),
    )?;
    Ok(())
}

impl Calibration {
    /// Reads and validates a calibration file.
    pub fn load(path: &Path) -> Result<Calibration, CalibrationError> {
        let text = std::fs::read_to_string(path).map_err(|source| CalibrationError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Calibration::from_toml_str(&text, &path.display().to_string())
    }

    /// Parses and validates calibration TOML; `origin` names the source in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Calibration, CalibrationError> {
        let cal: Calibration = toml::from_str(text).map_err(|e| CalibrationError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        cal.validate(origin)?;
        Ok(cal)
    }

    /// Checks every value against its allowed range.
    pub fn validate(&self, origin: &str) -> Result<(), CalibrationError> {
        let top = Checker::new(origin);
        let e = &self.encoders;
        let c = top.section("encoders");
        for (key, v) in [
            ("sprung_counts_per_metre", e.sprung_counts_per_metre),
            ("unsprung_counts_per_metre", e.unsprung_counts_per_metre),
            ("road_counts_per_metre", e.road_counts_per_metre),
        ] {
            c.f64(key, v, Range::open_closed(0.0, 1e9))?;
        }
        c.int(
            "counts_per_rev",
            e.counts_per_rev,
            Range::closed(1, 1 << 24),
        )?;
        top.section("accelerometer").f64(
            "gravity_mps2",
            self.accelerometer.gravity_mps2,
            Range::closed(0.0, 20.0),
        )?;
        check_motor(&top.section("motor"), &self.motor)?;
        let d = &self.drive;
        let c = top.section("drive");
        c.f64(
            "supply_voltage_v",
            d.supply_voltage_v,
            Range::open_closed(0.0, 60.0),
        )?;
        c.f64(
            "pwm_frequency_hz",
            d.pwm_frequency_hz,
            Range::closed(100.0, 200_000.0),
        )?;
        let l = &self.limits;
        let c = top.section("limits");
        c.f64("current_a", l.current_a, Range::open_closed(0.0, 100.0))?;
        c.f64(
            "voltage_v",
            l.voltage_v,
            Range::open_closed(0.0, d.supply_voltage_v),
        )?;
        c.f64("travel_m", l.travel_m, Range::open_closed(0.0, 0.25))?;
        c.f64(
            "travel_rearm_fraction",
            l.travel_rearm_fraction,
            Range::open(0.0, 1.0),
        )?;
        c.int("trip_hold_ms", l.trip_hold_ms, Range::closed(1, 60_000))?;
        c.int(
            "command_timeout_ms",
            l.command_timeout_ms,
            Range::closed(1, Command::SPEC.timeout_ms.into()),
        )?;
        let r = &self.road_servo;
        let c = top.section("road_servo");
        check_motor(&c.section("motor"), &r.motor)?;
        c.f64(
            "plate_mass_kg",
            r.plate_mass_kg,
            Range::open_closed(0.0, 100.0),
        )?;
        c.f64("kp_n_per_m", r.kp_n_per_m, Range::open_closed(0.0, 1e7))?;
        c.f64("kd_n_s_per_m", r.kd_n_s_per_m, Range::closed(0.0, 1e5))?;
        c.f64(
            "velocity_filter_hz",
            r.velocity_filter_hz,
            Range::open_closed(0.0, 450.0),
        )?;
        c.f64(
            "current_limit_a",
            r.current_limit_a,
            Range::open_closed(0.0, 100.0),
        )?;
        let s = &self.sim;
        let c = top.section("sim");
        c.f64(
            "accel_noise_density",
            s.accel_noise_density,
            Range::closed(0.0, 1.0),
        )?;
        c.f64(
            "accel_bandwidth_hz",
            s.accel_bandwidth_hz,
            Range::open_closed(0.0, 5000.0),
        )?;
        c.f64(
            "accel_scale_mps2_per_count",
            s.accel_scale_mps2_per_count,
            Range::open_closed(0.0, 1.0),
        )?;
        c.int("substeps", s.substeps, Range::closed(1, 1000))?;
        Ok(())
    }

    /// The example calibration of the simulated Section-6 bench (`config/sim-bench.toml`).
    pub fn sim_default() -> Calibration {
        Calibration::from_toml_str(SIM_BENCH_TOML, "config/sim-bench.toml")
            .expect("the bundled sim-bench calibration is valid (tested)")
    }
}

/// The bundled simulated-bench calibration file.
pub const SIM_BENCH_TOML: &str = include_str!("../config/sim-bench.toml");

/// The bundled Linux-bench calibration file (example wiring).
pub const LINUX_BENCH_TOML: &str = include_str!("../config/linux-bench.toml");

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bundled_files_are_valid() {
        let sim = Calibration::from_toml_str(SIM_BENCH_TOML, "sim").unwrap();
        assert!(sim.linux.is_none());
        let lin = Calibration::from_toml_str(LINUX_BENCH_TOML, "linux").unwrap();
        assert!(lin.linux.is_some());
        // 10-bit encoder on a 6.35 mm pinion.
        let expect = 1024.0 / (2.0 * std::f64::consts::PI * 6.35e-3);
        assert!((sim.encoders.sprung_counts_per_metre - expect).abs() < 1.0);
    }

    fn replace(key_line: &str, new_line: &str) -> String {
        assert!(SIM_BENCH_TOML.contains(key_line), "{key_line}");
        SIM_BENCH_TOML.replacen(key_line, new_line, 1)
    }

    #[test]
    fn out_of_range_names_key_value_and_range() {
        let t = replace(
            "armature_resistance_ohm = 2.6",
            "armature_resistance_ohm = -1.0",
        );
        let e = Calibration::from_toml_str(&t, "x.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("motor.armature_resistance_ohm"), "{e}");
        assert!(e.contains("-1"), "{e}");
        assert!(e.contains("0 < x <= 1000"), "{e}");
        assert!(e.starts_with("x.toml: "), "{e}");
    }

    #[test]
    fn voltage_limit_above_supply_is_refused() {
        let t = replace("voltage_v = 12.0", "voltage_v = 30.0");
        let e = Calibration::from_toml_str(&t, "x").unwrap_err().to_string();
        assert!(
            e.contains("limits.voltage_v") && e.contains("0 < x <= 15"),
            "{e}"
        );
    }

    #[test]
    fn command_timeout_above_the_dbc_timeout_is_refused() {
        let t = replace("[limits]", "[limits]\ncommand_timeout_ms = 50");
        let e = Calibration::from_toml_str(&t, "x").unwrap_err().to_string();
        assert_eq!(
            e, "x: limits.command_timeout_ms = 50: must be in 1 <= x <= 10",
            "ActuatorCommand's E2ETimeoutMs is 10 ms"
        );
        let c = Calibration::sim_default();
        assert_eq!(c.limits.command_timeout_ms, Command::SPEC.timeout_ms);
    }

    #[test]
    fn unknown_key_is_refused() {
        let t = replace("[limits]", "[limits]\ncurent_a = 3.0");
        let e = Calibration::from_toml_str(&t, "x").unwrap_err().to_string();
        assert!(e.contains("curent_a"), "{e}");
    }

    #[test]
    fn nan_and_missing_keys_are_refused() {
        let t = replace("gear_ratio = 14.0", "gear_ratio = nan");
        let e = Calibration::from_toml_str(&t, "x").unwrap_err().to_string();
        assert!(e.contains("motor.gear_ratio") && e.contains("NaN"), "{e}");
        let t = replace("travel_m = 0.035", "");
        let e = Calibration::from_toml_str(&t, "x").unwrap_err().to_string();
        assert!(e.contains("travel_m"), "{e}");
    }

    #[test]
    fn motor_force_constant() {
        let c = Calibration::sim_default();
        // 0.9 * 14 * 7.68e-3 / 0.0095 = 10.186 N/A
        assert!((c.motor.force_per_amp() - 10.1861).abs() < 1e-3);
        assert!((c.motor.emf_per_mps() - 14.0 * 7.68e-3 / 0.0095).abs() < 1e-9);
    }
}
