//! Simulated bench: the Table 4 quarter car (plant-emulator's physics, eqs (47)-(52)), the
//! suspension DC motor and the road servo, integrated together with fixed-step RK4.
//!
//! Joint state `[x1, x2, x3, x4, i_a, z_p, z_p', i_r]`:
//! - quarter car: `plant_emulator::sim::derivative` with the road plate's actual position and
//!   velocity as the road, and the motor force `N = k_F i_a` as the actuator force;
//! - suspension motor: `L i_a' = V - R i_a - k_E (x2 - x4)`. Voltage mode: `V` from the PWM
//!   duty, direction and supply. Current mode: `V = Kp e + Ki integral(e)`, `e = i_ref - i_a`,
//!   `Kp = L w_c`, `Ki = R w_c` (pole-zero cancellation: a first-order current loop of
//!   bandwidth `w_c`), `V` clamped to the supply, integration stopped while clamped; `i_ref` =
//!   duty x full scale. A disabled driver is high impedance (`i_a = 0`, no back-EMF braking);
//! - road plate: `m_p z_p'' = k_F,r i_r + f_t` (servo force plus the tyre's reaction, both as
//!   deviations from static equilibrium), servo motor `L i_r' = V_r - R i_r - k_E,r z_p'`;
//!   a disabled road servo holds its plate (brake);
//! - sensors: 10-bit encoders quantise x1, x3 and z_p to whole counts (round to nearest);
//!   the accelerometer is plant-emulator's model (white noise of the stated density through a
//!   2nd-order Butterworth anti-alias filter at `sim.accel_bandwidth_hz`, seeded) plus g,
//!   quantised to its IIO scale (the raw count times `in_accel_scale`).
//!
//! The motor values are those of `config/sim-bench.toml` (stated there; assumed, the paper
//! gives none). Rotor inertia and friction are taken as part of Table 4's masses and damping.

use crate::bench::{Bench, BenchDrive, BenchError, BenchSample};
use crate::calibration::Calibration;
use plant_emulator::metrics::{MetricSample, RideMetrics};
use plant_emulator::params::QuarterCarParams;
use plant_emulator::road::RoadSample;
use plant_emulator::sensors::{SensorConfig, SensorModel};
use plant_emulator::sim::{derivative, State};

type Y = [f64; 9];

fn axpy(y: &Y, a: f64, k: &Y) -> Y {
    let mut o = *y;
    for i in 0..9 {
        o[i] += a * k[i];
    }
    o
}

/// Ground truth of the simulated bench at the end of a cycle.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SimTruth {
    /// Time [s].
    pub t_s: f64,
    /// Quarter-car state x [m, m/s, m, m/s].
    pub x: [f64; 4],
    /// Road plate position [m] and velocity [m/s].
    pub road: RoadSample,
    /// Suspension motor current [A].
    pub motor_current_a: f64,
    /// Road servo current [A].
    pub road_current_a: f64,
    /// Sprung acceleration x2' [m/s^2].
    pub sprung_accel_mps2: f64,
    /// Actuator (motor) force [N].
    pub actuator_force_n: f64,
    /// Tyre force about the static load [N].
    pub tyre_force_n: f64,
}

/// The simulated bench.
pub struct SimBench {
    p: QuarterCarParams,
    kf_a: f64,
    ke_a: f64,
    r_a: f64,
    l_a: f64,
    pol_a: f64,
    /// Current-mode amplifier: (full scale [A], Kp [ohm], Ki [ohm/s]).
    amp: Option<(f64, f64, f64)>,
    kf_r: f64,
    ke_r: f64,
    r_r: f64,
    l_r: f64,
    pol_r: f64,
    m_p: f64,
    supply_v: f64,
    cpm: [f64; 3],
    enc_sign: f64,
    accel_sign: f64,
    gravity: f64,
    accel_scale: f64,
    accel: SensorModel,
    accel_now: f64,
    y: Y,
    drive: BenchDrive,
    estop: bool,
    t_s: f64,
    h_s: f64,
    substeps: u32,
    metrics: RideMetrics,
    metric_v: f64,
    truth: SimTruth,
}

impl SimBench {
    /// A bench with plant `params` (normally `QuarterCarParams::rig()`, Table 4) and the
    /// calibration's motors, sensors and sub-steps, for a bus period `cycle_s` [s]. At rest.
    pub fn new(
        params: QuarterCarParams,
        cal: &Calibration,
        cycle_s: f64,
    ) -> Result<SimBench, BenchError> {
        params
            .validate()
            .map_err(|e| BenchError::Config(format!("plant parameters: {e}")))?;
        if !(cycle_s.is_finite() && cycle_s > 0.0 && cycle_s <= 0.01) {
            return Err(BenchError::Config(format!(
                "bus period {cycle_s} s: allowed 0 < period <= 0.01 s"
            )));
        }
        let m = &cal.motor;
        let r = &cal.road_servo.motor;
        let s = &cal.sim;
        let h_s = cycle_s / f64::from(s.substeps);
        let accel = SensorModel::new(SensorConfig {
            encoder_counts_per_m: 0.0,
            encoder_noise_m: 0.0,
            accel_noise_density: s.accel_noise_density,
            accel_antialias_hz: Some(s.accel_bandwidth_hz),
            accel_quantum_mps2: 0.0,
            seed: s.seed,
            ..SensorConfig::default()
        })
        .map_err(|e| BenchError::Config(format!("accelerometer: {e}")))?;
        Ok(SimBench {
            p: params,
            kf_a: m.force_per_amp(),
            ke_a: m.emf_per_mps(),
            r_a: m.armature_resistance_ohm,
            l_a: m.armature_inductance_h,
            pol_a: m.polarity.sign(),
            amp: match cal.drive.mode {
                crate::calibration::DriveMode::Voltage => None,
                crate::calibration::DriveMode::Current => {
                    let wc = 2.0 * std::f64::consts::PI * cal.drive.current_loop_bandwidth_hz;
                    Some((
                        cal.drive.current_full_scale_a,
                        m.armature_inductance_h * wc,
                        m.armature_resistance_ohm * wc,
                    ))
                }
            },
            kf_r: r.force_per_amp(),
            ke_r: r.emf_per_mps(),
            r_r: r.armature_resistance_ohm,
            l_r: r.armature_inductance_h,
            pol_r: r.polarity.sign(),
            m_p: cal.road_servo.plate_mass_kg,
            supply_v: cal.drive.supply_voltage_v,
            cpm: [
                cal.encoders.sprung_counts_per_metre,
                cal.encoders.unsprung_counts_per_metre,
                cal.encoders.road_counts_per_metre,
            ],
            enc_sign: cal.encoders.polarity.sign(),
            accel_sign: cal.accelerometer.polarity.sign(),
            gravity: cal.accelerometer.gravity_mps2,
            accel_scale: s.accel_scale_mps2_per_count,
            accel,
            accel_now: 0.0,
            y: [0.0; 9],
            drive: BenchDrive::OFF,
            estop: false,
            t_s: 0.0,
            h_s,
            substeps: s.substeps,
            metrics: RideMetrics::new(h_s),
            metric_v: 0.0,
            truth: SimTruth::default(),
        })
    }

    /// Presses (true) or releases the simulated e-stop button.
    pub fn set_estop(&mut self, pressed: bool) {
        self.estop = pressed;
    }

    /// The control input v recorded in the metrics from now on (the bench itself only sees
    /// PWM; the table driver tells it which v the bridge applied).
    pub fn note_command(&mut self, v: f64) {
        self.metric_v = if v.is_finite() { v } else { 0.0 };
    }

    /// Ride metrics (ground truth, every sub-step).
    pub fn metrics(&self) -> &RideMetrics {
        &self.metrics
    }

    /// Ground truth at the end of the last cycle.
    pub fn truth(&self) -> SimTruth {
        self.truth
    }

    /// Plant parameters.
    pub fn params(&self) -> &QuarterCarParams {
        &self.p
    }

    /// Moves the plates (tests). Currents and road-plate velocity are zeroed.
    pub fn set_positions(&mut self, x1_m: f64, x3_m: f64, z_p_m: f64) {
        self.y = [x1_m, 0.0, x3_m, 0.0, 0.0, z_p_m, 0.0, 0.0, 0.0];
    }

    fn deriv(&self, y: &Y, va: f64, vr: f64, a_on: bool, r_on: bool) -> (Y, f64, f64, f64) {
        let x = State::new(y[0], y[1], y[2], y[3]);
        let road = RoadSample {
            z_m: y[5],
            dz_mps: y[6],
        };
        let i_a = if a_on { y[4] } else { 0.0 };
        let f_act = self.kf_a * i_a;
        let (dx, f) = derivative(&self.p, &x, road, f_act);
        // va is the terminal voltage (voltage mode) or the current set-point (current mode).
        let (di_a, dint) = match (a_on, self.amp) {
            (false, _) => (0.0, 0.0),
            (true, None) => (
                (va - self.r_a * i_a - self.ke_a * (y[1] - y[3])) / self.l_a,
                0.0,
            ),
            (true, Some((_, kp, ki))) => {
                let e = va - i_a;
                let v_pi = kp * e + ki * y[8];
                let v = v_pi.clamp(-self.supply_v, self.supply_v);
                let dint = if v == v_pi { e } else { 0.0 };
                (
                    (v - self.r_a * i_a - self.ke_a * (y[1] - y[3])) / self.l_a,
                    dint,
                )
            }
        };
        let (dz, dv, di_r) = if r_on {
            (
                y[6],
                (self.kf_r * y[7] + f.tyre_n) / self.m_p,
                (vr - self.r_r * y[7] - self.ke_r * y[6]) / self.l_r,
            )
        } else {
            (0.0, 0.0, 0.0)
        };
        (
            [dx[0], dx[1], dx[2], dx[3], di_a, dz, dv, di_r, dint],
            f_act,
            f.tyre_n,
            dx[1],
        )
    }

    /// Advances the bench by one bus cycle with the drive last applied held.
    pub fn advance(&mut self) {
        let a_on = self.drive.actuator.enabled;
        let r_on = self.drive.road.enabled;
        if !a_on {
            self.y[4] = 0.0;
            self.y[8] = 0.0;
        }
        if !r_on {
            self.y[6] = 0.0;
            self.y[7] = 0.0;
        }
        let va = match self.amp {
            None => self.drive.actuator.terminal_voltage(self.supply_v) * self.pol_a,
            Some((fs, _, _)) => {
                let d = &self.drive.actuator;
                let s = if d.forward { 1.0 } else { -1.0 };
                s * d.duty.clamp(0.0, 1.0) * fs * self.pol_a
            }
        };
        let vr = self.drive.road.terminal_voltage(self.supply_v) * self.pol_r;
        let h = self.h_s;
        let load = (self.p.m_s_kg + self.p.m_us_kg) * self.p.g_mps2;
        let mut last = (0.0, 0.0, 0.0);
        for _ in 0..self.substeps {
            let y = self.y;
            let (k1, ..) = self.deriv(&y, va, vr, a_on, r_on);
            let (k2, ..) = self.deriv(&axpy(&y, 0.5 * h, &k1), va, vr, a_on, r_on);
            let (k3, ..) = self.deriv(&axpy(&y, 0.5 * h, &k2), va, vr, a_on, r_on);
            let (k4, ..) = self.deriv(&axpy(&y, h, &k3), va, vr, a_on, r_on);
            for i in 0..9 {
                self.y[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
            let y = self.y;
            let (_, f_act, tyre, acc) = self.deriv(&y, va, vr, a_on, r_on);
            last = (f_act, tyre, acc);
            self.metrics.push(&MetricSample {
                accel_mps2: acc,
                v: self.metric_v,
                rsd: (y[0] - y[2]) / self.p.x_r_m,
                rtf: tyre / load,
                force_n: f_act,
                lifted: tyre >= load,
            });
            self.accel.substep(acc, h);
        }
        let cycle_s = h * f64::from(self.substeps);
        self.accel_now = self.accel.read(0.0, last.2, cycle_s).accel_mps2;
        self.t_s += cycle_s;
        let y = self.y;
        self.truth = SimTruth {
            t_s: self.t_s,
            x: [y[0], y[1], y[2], y[3]],
            road: RoadSample {
                z_m: y[5],
                dz_mps: y[6],
            },
            motor_current_a: if a_on { y[4] } else { 0.0 },
            road_current_a: if r_on { y[7] } else { 0.0 },
            sprung_accel_mps2: last.2,
            actuator_force_n: last.0,
            tyre_force_n: last.1,
        };
    }

    fn counts(&self, x_m: f64, i: usize) -> i64 {
        (self.enc_sign * x_m * self.cpm[i]).round() as i64
    }
}

impl Bench for SimBench {
    fn sample(&mut self) -> Result<BenchSample, BenchError> {
        let raw = ((self.accel_sign * self.accel_now + self.gravity) / self.accel_scale).round();
        Ok(BenchSample {
            sprung_counts: self.counts(self.y[0], 0),
            unsprung_counts: self.counts(self.y[2], 1),
            road_counts: self.counts(self.y[5], 2),
            accel_mps2: raw * self.accel_scale,
            estop_active: self.estop,
            motor_current_a: Some(if self.drive.actuator.enabled {
                self.y[4] * self.pol_a
            } else {
                0.0
            }),
        })
    }

    fn apply(&mut self, drive: &BenchDrive) -> Result<(), BenchError> {
        self.drive = *drive;
        Ok(())
    }

    fn end_cycle(&mut self) {
        self.advance();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench::MotorDrive;
    use crate::drive::ForceDrive;

    /// Noise-free bench with a plain H-bridge (voltage mode).
    fn bench() -> SimBench {
        let mut cal = Calibration::sim_default();
        cal.sim.accel_noise_density = 0.0;
        cal.drive.mode = crate::calibration::DriveMode::Voltage;
        SimBench::new(QuarterCarParams::rig(), &cal, 1e-3).unwrap()
    }

    #[test]
    fn rests_at_equilibrium_and_reads_one_g() {
        let mut b = bench();
        for _ in 0..100 {
            b.advance();
        }
        let s = b.sample().unwrap();
        assert_eq!(
            (s.sprung_counts, s.unsprung_counts, s.road_counts),
            (0, 0, 0)
        );
        assert!((s.accel_mps2 - 9.80665).abs() <= 5.985e-4);
        assert_eq!(b.truth().x, [0.0; 4]);
    }

    #[test]
    fn encoders_quantise_to_whole_counts() {
        let mut b = bench();
        let q = 1.0 / Calibration::sim_default().encoders.sprung_counts_per_metre;
        b.set_positions(10.4 * q, -2.6 * q, 3.5 * q);
        let s = b.sample().unwrap();
        assert_eq!(
            (s.sprung_counts, s.unsprung_counts, s.road_counts),
            (10, -3, 4)
        );
    }

    #[test]
    fn motor_settles_to_v_over_r_and_pushes_the_plates_apart() {
        // Hold the plates by a stiff check: apply a voltage for one cycle; the current reaches
        // V/R within a few L/R (69 us) and the sprung plate accelerates up, the unsprung down.
        let cal = Calibration::sim_default();
        let mut b = bench();
        let fd = ForceDrive::new(cal.motor, 15.0, 12.0, 5.0, true);
        let (d, r) = fd.drive(10.0, 0.0);
        b.apply(&BenchDrive {
            actuator: d,
            road: MotorDrive::OFF,
        })
        .unwrap();
        b.advance();
        let t = b.truth();
        // Electrical steady state including the back-EMF of the plates now moving apart.
        let m = &cal.motor;
        let i_ss = (r.voltage_v - m.emf_per_mps() * (t.x[1] - t.x[3])) / m.armature_resistance_ohm;
        assert!((t.motor_current_a - i_ss).abs() < 0.01 * i_ss, "{t:?}");
        assert!((t.actuator_force_n - m.force_per_amp() * t.motor_current_a).abs() < 1e-9);
        assert!(
            t.actuator_force_n > 9.0 && t.actuator_force_n <= 10.0,
            "{t:?}"
        );
        assert!(t.x[1] > 0.0 && t.x[3] < 0.0);
        // Driver disabled: no current, no force.
        b.apply(&BenchDrive::OFF).unwrap();
        b.advance();
        assert_eq!(b.truth().actuator_force_n, 0.0);
    }

    #[test]
    fn current_mode_amplifier_holds_its_set_point_against_back_emf() {
        let mut cal = Calibration::sim_default();
        cal.sim.accel_noise_density = 0.0;
        cal.drive.mode = crate::calibration::DriveMode::Current;
        let mut b = SimBench::new(QuarterCarParams::rig(), &cal, 1e-3).unwrap();
        let fd = ForceDrive::new(cal.motor, 15.0, 12.0, 5.0, true).current_mode(10.0);
        let (d, r) = fd.drive(10.0, 0.0);
        b.apply(&BenchDrive {
            actuator: d,
            road: MotorDrive::OFF,
        })
        .unwrap();
        for _ in 0..20 {
            b.advance();
        }
        let t = b.truth();
        assert!(
            t.x[1] - t.x[3] > 0.05,
            "plates moving apart: back-EMF present {t:?}"
        );
        assert!(
            (t.motor_current_a - r.current_a).abs() < 0.005 * r.current_a,
            "{t:?}"
        );
    }

    #[test]
    fn accelerometer_noise_has_the_stated_rms() {
        let cal = Calibration::sim_default(); // 1e-3 (m/s^2)/sqrt(Hz), 500 Hz
        let mut b = SimBench::new(QuarterCarParams::rig(), &cal, 1e-3).unwrap();
        let n = 4000;
        let mut sum2 = 0.0;
        for _ in 0..n {
            b.advance();
            let a = b.sample().unwrap().accel_mps2 - 9.80665;
            sum2 += a * a;
        }
        let rms = (sum2 / n as f64).sqrt();
        // 2nd-order Butterworth: noise bandwidth 1.11 f_c -> 0.0236 m/s^2.
        let expect = 1e-3 * (1.11f64 * 500.0).sqrt();
        assert!(
            (rms / expect - 1.0).abs() < 0.15,
            "rms {rms} expected {expect}"
        );
    }
}
