//! Force-to-drive mapping through the motor constants and gearing (pure).
//!
//! A force demand F [N] (positive pushes the plates apart: up on the sprung plate, eq. (2))
//! becomes an armature current `I = F / k_F` with `k_F = eta G k_t / r` [N/A], a terminal
//! voltage `V = R I + k_E v_rel` with `k_E = G k_e / r` [V/(m/s)] (back-EMF compensation from
//! the relative plate velocity `v_rel = x2 - x4`; the armature time constant L/R, 69 us for the
//! example motor, is far below the 1 ms cycle so the inductive term is left out), and a PWM
//! duty `|V| / V_supply` with the direction line giving the sign.

use crate::bench::MotorDrive;
use crate::calibration::MotorCalibration;

/// What one mapping did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DriveReport {
    /// Current demanded by the force, before clamping [A].
    pub current_demand_a: f64,
    /// Current after the current clamp [A].
    pub current_a: f64,
    /// Terminal voltage after the voltage clamp [V].
    pub voltage_v: f64,
    /// A clamp (current or voltage) was active.
    pub saturated: bool,
}

/// Maps force demands to one H-bridge; built once from validated calibration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForceDrive {
    motor: MotorCalibration,
    supply_v: f64,
    voltage_limit_v: f64,
    current_limit_a: f64,
    back_emf_compensation: bool,
    current_full_scale_a: Option<f64>,
}

impl ForceDrive {
    /// A mapping for `motor` on a supply of `supply_v` [V] with the given limits.
    pub fn new(
        motor: MotorCalibration,
        supply_v: f64,
        voltage_limit_v: f64,
        current_limit_a: f64,
        back_emf_compensation: bool,
    ) -> ForceDrive {
        ForceDrive {
            motor,
            supply_v,
            voltage_limit_v: voltage_limit_v.min(supply_v),
            current_limit_a,
            back_emf_compensation,
            current_full_scale_a: None,
        }
    }

    /// Current-mode amplifier: the duty encodes the current set-point, 100 % =
    /// `full_scale_a` [A] (the current limit is capped at the full scale).
    pub fn current_mode(mut self, full_scale_a: f64) -> ForceDrive {
        self.current_full_scale_a = Some(full_scale_a);
        self.current_limit_a = self.current_limit_a.min(full_scale_a);
        self
    }

    /// The motor this drive maps to.
    pub fn motor(&self) -> &MotorCalibration {
        &self.motor
    }

    /// Drive for force `force_n` [N] at relative velocity `v_rel_mps` [m/s].
    pub fn drive(&self, force_n: f64, v_rel_mps: f64) -> (MotorDrive, DriveReport) {
        let force_n = if force_n.is_finite() { force_n } else { 0.0 };
        let v_rel = if v_rel_mps.is_finite() {
            v_rel_mps
        } else {
            0.0
        };
        let demand = force_n / self.motor.force_per_amp();
        let current = demand.clamp(-self.current_limit_a, self.current_limit_a);
        let mut saturated = current != demand;
        if let Some(fs) = self.current_full_scale_a {
            let i_line = current * self.motor.polarity.sign();
            let drive = MotorDrive {
                enabled: true,
                forward: i_line >= 0.0,
                duty: (i_line.abs() / fs).clamp(0.0, 1.0),
            };
            let v = self.motor.armature_resistance_ohm * current + self.motor.emf_per_mps() * v_rel;
            return (
                drive,
                DriveReport {
                    current_demand_a: demand,
                    current_a: current,
                    voltage_v: v,
                    saturated,
                },
            );
        }
        let emf = if self.back_emf_compensation {
            self.motor.emf_per_mps() * v_rel
        } else {
            0.0
        };
        let v_demand = self.motor.armature_resistance_ohm * current + emf;
        let voltage = v_demand.clamp(-self.voltage_limit_v, self.voltage_limit_v);
        saturated |= voltage != v_demand;
        // Motor polarity: an inverted motor needs the opposite direction line for the same force.
        let v_line = voltage * self.motor.polarity.sign();
        let drive = MotorDrive {
            enabled: true,
            forward: v_line >= 0.0,
            duty: (v_line.abs() / self.supply_v).clamp(0.0, 1.0),
        };
        (
            drive,
            DriveReport {
                current_demand_a: demand,
                current_a: current,
                voltage_v: voltage,
                saturated,
            },
        )
    }

    /// Steady-state armature current the bench draws with `drive` applied at relative
    /// velocity `v_rel_mps` [A] (the model used when the bench has no current sensor).
    pub fn modelled_current(&self, drive: &MotorDrive, v_rel_mps: f64) -> f64 {
        if !drive.enabled {
            return 0.0;
        }
        if let Some(fs) = self.current_full_scale_a {
            // The amplifier holds its set-point (within its voltage headroom).
            let s = if drive.forward { 1.0 } else { -1.0 };
            return s * drive.duty * fs * self.motor.polarity.sign();
        }
        let v = drive.terminal_voltage(self.supply_v) * self.motor.polarity.sign();
        (v - self.motor.emf_per_mps() * v_rel_mps) / self.motor.armature_resistance_ohm
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibration::{Calibration, Polarity};

    fn fd() -> ForceDrive {
        let c = Calibration::sim_default();
        ForceDrive::new(c.motor, 15.0, 12.0, 5.0, true)
    }

    #[test]
    fn force_maps_to_current_voltage_and_duty() {
        let d = fd();
        let kf = d.motor().force_per_amp();
        let (drive, r) = d.drive(10.0, 0.0);
        assert!((r.current_a - 10.0 / kf).abs() < 1e-12);
        assert!((r.voltage_v - 2.6 * 10.0 / kf).abs() < 1e-12);
        assert!(drive.enabled && drive.forward);
        assert!((drive.duty - r.voltage_v / 15.0).abs() < 1e-12);
        assert!(!r.saturated);
        let (drive, _) = d.drive(-10.0, 0.0);
        assert!(!drive.forward);
        // Back-EMF compensation adds k_E v_rel; the model then gives back the demanded current.
        let (drive, r) = d.drive(10.0, 0.05);
        assert!((d.modelled_current(&drive, 0.05) - r.current_a).abs() < 1e-9);
    }

    #[test]
    fn clamps_current_and_voltage() {
        let d = fd();
        let (_, r) = d.drive(1000.0, 0.0);
        assert_eq!(r.current_a, 5.0);
        assert!(r.saturated);
        assert!(r.voltage_v <= 12.0);
        let (drive, r) = d.drive(20.0, 2.0);
        assert_eq!(r.voltage_v, 12.0);
        assert!(r.saturated && drive.duty <= 12.0 / 15.0 + 1e-12);
        let (drive, _) = d.drive(f64::NAN, 0.0);
        assert_eq!(drive.duty, 0.0);
    }

    #[test]
    fn current_mode_encodes_the_set_point_in_the_duty() {
        let c = Calibration::sim_default();
        let d = ForceDrive::new(c.motor, 15.0, 12.0, 5.0, true).current_mode(10.0);
        let kf = d.motor().force_per_amp();
        let (drive, r) = d.drive(20.0, 0.3);
        assert!((drive.duty - 20.0 / kf / 10.0).abs() < 1e-12 && drive.forward);
        assert!((d.modelled_current(&drive, 0.3) - r.current_a).abs() < 1e-12);
        let (drive, r) = d.drive(-1000.0, 0.0);
        assert!(r.saturated && !drive.forward && (drive.duty - 0.5).abs() < 1e-12);
    }

    #[test]
    fn inverted_polarity_flips_the_direction_line() {
        let mut c = Calibration::sim_default().motor;
        c.polarity = Polarity::Inverted;
        let d = ForceDrive::new(c, 15.0, 12.0, 5.0, true);
        let (drive, r) = d.drive(10.0, 0.0);
        assert!(!drive.forward && r.current_a > 0.0);
        assert!((d.modelled_current(&drive, 0.0) - r.current_a).abs() < 1e-9);
    }
}
