//! The road plate's position loop (pure): the bridge plays a road profile on the road servo.
//!
//! `F = m_p z_ref'' + kp (z_ref - z) + kd (z_ref' - z_f')` [N], with z from the road encoder
//! (quantised) and z_f' its differentiated position through a first-order filter. The force
//! goes through the servo motor's [`crate::drive::ForceDrive`]. The reference acceleration is
//! the backward difference of the road velocity.

use crate::calibration::RoadServoCalibration;
use plant_emulator::road::RoadSample;

/// Output of one loop step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ServoStep {
    /// Force demand on the road plate [N].
    pub force_n: f64,
    /// Filtered plate velocity [m/s].
    pub velocity_mps: f64,
    /// Tracking error z_ref - z [m].
    pub error_m: f64,
}

/// PD position loop with acceleration feed-forward.
#[derive(Debug, Clone)]
pub struct RoadServoLoop {
    mass_kg: f64,
    kp: f64,
    kd: f64,
    filter_hz: f64,
    last_pos_m: Option<f64>,
    last_ref_v: Option<f64>,
    vel_f: f64,
}

impl RoadServoLoop {
    /// From validated calibration.
    pub fn new(cal: &RoadServoCalibration) -> RoadServoLoop {
        RoadServoLoop {
            mass_kg: cal.plate_mass_kg,
            kp: cal.kp_n_per_m,
            kd: cal.kd_n_s_per_m,
            filter_hz: cal.velocity_filter_hz,
            last_pos_m: None,
            last_ref_v: None,
            vel_f: 0.0,
        }
    }

    /// One step: reference `r`, measured plate position `z_m` [m], period `dt_s` [s].
    pub fn step(&mut self, r: RoadSample, z_m: f64, dt_s: f64) -> ServoStep {
        let alpha = 1.0 - (-2.0 * std::f64::consts::PI * self.filter_hz * dt_s).exp();
        let raw_v = match self.last_pos_m {
            Some(p) => (z_m - p) / dt_s,
            None => 0.0,
        };
        self.last_pos_m = Some(z_m);
        self.vel_f += alpha * (raw_v - self.vel_f);
        let acc_ref = match self.last_ref_v {
            Some(v) => (r.dz_mps - v) / dt_s,
            None => 0.0,
        };
        self.last_ref_v = Some(r.dz_mps);
        let error_m = r.z_m - z_m;
        let force_n =
            self.mass_kg * acc_ref + self.kp * error_m + self.kd * (r.dz_mps - self.vel_f);
        ServoStep {
            force_n: if force_n.is_finite() { force_n } else { 0.0 },
            velocity_mps: self.vel_f,
            error_m,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibration::Calibration;

    #[test]
    fn pushes_towards_the_reference_and_damps() {
        let cal = Calibration::sim_default().road_servo;
        let mut l = RoadServoLoop::new(&cal);
        let s = l.step(
            RoadSample {
                z_m: 0.001,
                dz_mps: 0.0,
            },
            0.0,
            1e-3,
        );
        assert!((s.force_n - cal.kp_n_per_m * 0.001).abs() < 1e-9);
        // Moving up at 0.1 m/s with the reference still: the D term pulls back.
        let mut l = RoadServoLoop::new(&cal);
        l.step(RoadSample::default(), 0.0, 1e-3);
        let s = l.step(RoadSample::default(), 1e-4, 1e-3);
        assert!(s.velocity_mps > 0.0 && s.force_n < -cal.kp_n_per_m * 1e-4);
    }
}
