//! Sensor models (seeded): what the SprungSensors frame carries, per the DBC.
//!
//! * Encoder on the **absolute** sprung displacement x1 (as on the paper's rig; a car's
//!   suspension sensor would measure x1 - x3 instead): optional Gaussian noise, then quantised
//!   to 1 / `encoder_counts_per_m` (default 5e5 counts/m = 2 um, the DBC's resolution).
//! * Accelerometer on x2' (gravity removed): white noise of one-sided density
//!   `accel_noise_density` \[(m/s^2)/sqrt(Hz)\] (default 1e-3, a good MEMS part, ~100 ug/sqrt(Hz)),
//!   then an anti-alias filter (default 2nd-order Butterworth low-pass at 500 Hz, discretised
//!   exactly for piecewise-constant input at the integrator sub-step), then quantised to
//!   `accel_quantum_mps2` (default 1e-4 m/s^2, the DBC's resolution).
//!   The noise enters the filter as a piecewise-constant sequence of variance `G / (2 h)` per
//!   sub-step h (G = density^2), i.e. white up to the sub-step Nyquist frequency; after the
//!   Butterworth (noise bandwidth 1.11 f_c) its RMS is density x sqrt(1.11 f_c) = 0.0236 m/s^2
//!   with the defaults. Without the filter, the noise is white up to the frame's Nyquist
//!   frequency: variance `G / (2 T_cycle)` per frame.

use nalgebra::{Matrix2, Vector2};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Sensor configuration (part of every scenario).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorConfig {
    /// Encoder resolution \[counts/m\] (default 5e5 = 2 um per count). 0 disables quantisation.
    #[serde(default = "default_cpm")]
    pub encoder_counts_per_m: f64,
    /// Encoder noise standard deviation before quantisation \[m\] (default 0).
    #[serde(default)]
    pub encoder_noise_m: f64,
    /// Accelerometer white-noise density, one-sided \[(m/s^2)/sqrt(Hz)\] (default 1e-3).
    #[serde(default = "default_density")]
    pub accel_noise_density: f64,
    /// Anti-alias 2nd-order Butterworth cut-off \[Hz\] (default 500); `None` = no filter.
    #[serde(default = "default_aa")]
    pub accel_antialias_hz: Option<f64>,
    /// Accelerometer quantum \[m/s^2\] (default 1e-4). 0 disables quantisation.
    #[serde(default = "default_quantum")]
    pub accel_quantum_mps2: f64,
    /// RNG seed for the sensor noise.
    #[serde(default)]
    pub seed: u64,
    /// Optional wheel (unsprung) accelerometer on x4' (absent by default: the DBC carries none;
    /// the `sensors` study only).
    #[serde(default)]
    pub wheel_accel: Option<WheelAccelConfig>,
    /// Optional ride-height (suspension deflection) sensor on x1 - x3 (absent by default; the
    /// `sensors` study only).
    #[serde(default)]
    pub ride_height: Option<RideHeightConfig>,
}

/// A wheel accelerometer: white noise of `noise_density`, the same anti-alias filter as the
/// body accelerometer (`accel_antialias_hz`), then quantised to `quantum_mps2`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WheelAccelConfig {
    /// White-noise density, one-sided \[(m/s^2)/sqrt(Hz)\].
    pub noise_density: f64,
    /// Quantum \[m/s^2\] (0: none).
    pub quantum_mps2: f64,
}

/// A ride-height sensor: Gaussian noise, then quantised to `step_m`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RideHeightConfig {
    /// Resolution \[m\] (0: none).
    pub step_m: f64,
    /// Noise standard deviation before quantisation \[m\].
    pub noise_m: f64,
}

fn default_cpm() -> f64 {
    5e5
}
fn default_density() -> f64 {
    1e-3
}
fn default_aa() -> Option<f64> {
    Some(500.0)
}
fn default_quantum() -> f64 {
    1e-4
}

impl Default for SensorConfig {
    fn default() -> Self {
        Self {
            encoder_counts_per_m: default_cpm(),
            encoder_noise_m: 0.0,
            accel_noise_density: default_density(),
            accel_antialias_hz: default_aa(),
            accel_quantum_mps2: default_quantum(),
            seed: 0,
            wheel_accel: None,
            ride_height: None,
        }
    }
}

impl SensorConfig {
    /// Perfect sensors: no noise, no filter, no quantisation (the frame still quantises).
    pub fn ideal() -> Self {
        Self {
            encoder_counts_per_m: 0.0,
            encoder_noise_m: 0.0,
            accel_noise_density: 0.0,
            accel_antialias_hz: None,
            accel_quantum_mps2: 0.0,
            seed: 0,
            wheel_accel: None,
            ride_height: None,
        }
    }

    /// Check the configuration.
    pub fn validate(&self) -> Result<(), SensorError> {
        let nn = |name: &'static str, v: f64| {
            if v.is_finite() && v >= 0.0 {
                Ok(())
            } else {
                Err(SensorError {
                    name,
                    value: v,
                    allowed: "a finite number >= 0",
                })
            }
        };
        nn("encoder_counts_per_m", self.encoder_counts_per_m)?;
        nn("encoder_noise_m", self.encoder_noise_m)?;
        nn("accel_noise_density", self.accel_noise_density)?;
        nn("accel_quantum_mps2", self.accel_quantum_mps2)?;
        if let Some(w) = self.wheel_accel {
            nn("wheel_accel.noise_density", w.noise_density)?;
            nn("wheel_accel.quantum_mps2", w.quantum_mps2)?;
        }
        if let Some(r) = self.ride_height {
            nn("ride_height.step_m", r.step_m)?;
            nn("ride_height.noise_m", r.noise_m)?;
        }
        if let Some(fc) = self.accel_antialias_hz {
            if !(fc.is_finite() && fc > 0.0) {
                return Err(SensorError {
                    name: "accel_antialias_hz",
                    value: fc,
                    allowed: "a finite cut-off > 0 Hz (omit for no filter)",
                });
            }
        }
        Ok(())
    }
}

/// A sensor configuration that cannot be built.
#[derive(Debug, Error, Clone, PartialEq)]
#[error("sensor parameter `{name}` = {value} is invalid: {allowed}")]
pub struct SensorError {
    /// Parameter name.
    pub name: &'static str,
    /// Offending value.
    pub value: f64,
    /// What is allowed.
    pub allowed: &'static str,
}

/// What the sensors read at the end of a bus cycle (physical units, before frame encoding).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct SensorReading {
    /// Encoder: sprung displacement x1 \[m\].
    pub position_m: f64,
    /// Accelerometer: sprung acceleration \[m/s^2\].
    pub accel_mps2: f64,
    /// The optional wheel sensors.
    pub wheel: WheelReading,
}

/// What the optional wheel sensors read (`None`: the sensor is not fitted).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct WheelReading {
    /// Wheel accelerometer: unsprung acceleration x4' \[m/s^2\].
    pub accel_mps2: Option<f64>,
    /// Ride-height sensor: suspension deflection x1 - x3 \[m\].
    pub deflection_m: Option<f64>,
}

/// 2nd-order Butterworth low-pass, exact ZOH discretisation at step h.
#[derive(Debug, Clone)]
struct Butterworth2 {
    fc_hz: f64,
    h_s: f64,
    ad: Matrix2<f64>,
    bd: Vector2<f64>,
    x: Vector2<f64>,
}

impl Butterworth2 {
    fn new(fc_hz: f64, h_s: f64) -> Self {
        let w = 2.0 * std::f64::consts::PI * fc_hz;
        let a = Matrix2::new(0.0, 1.0, -w * w, -std::f64::consts::SQRT_2 * w);
        let b = Vector2::new(0.0, w * w);
        let ad = (a * h_s).exp();
        let a_inv = a.try_inverse().expect("Butterworth A is invertible");
        let bd = a_inv * (ad - Matrix2::identity()) * b;
        Self {
            fc_hz,
            h_s,
            ad,
            bd,
            x: Vector2::zeros(),
        }
    }
    fn step(&mut self, u: f64) {
        self.x = self.ad * self.x + self.bd * u;
    }
}

/// The seeded sensor model.
#[derive(Debug, Clone)]
pub struct SensorModel {
    cfg: SensorConfig,
    rng: ChaCha8Rng,
    aa: Option<Butterworth2>,
    // The wheel sensors draw from streams of their own, so fitting them leaves the body
    // sensors' noise sequence unchanged (a study compares like with like).
    wheel_rng: ChaCha8Rng,
    wheel_aa: Option<Butterworth2>,
    ride_rng: ChaCha8Rng,
}

impl SensorModel {
    /// Build from a validated config.
    pub fn new(cfg: SensorConfig) -> Result<Self, SensorError> {
        cfg.validate()?;
        Ok(Self {
            cfg,
            rng: ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x5E45_0125),
            aa: None,
            wheel_rng: ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x3EE1_ACC0),
            wheel_aa: None,
            ride_rng: ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x41DE_4E16),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &SensorConfig {
        &self.cfg
    }

    fn gauss(&mut self) -> f64 {
        StandardNormal.sample(&mut self.rng)
    }

    /// Advance the accelerometer's analog part by one integrator sub-step of `h_s` with the true
    /// acceleration `a_true` \[m/s^2\] (held over the sub-step).
    #[inline]
    pub fn substep(&mut self, a_true: f64, h_s: f64) {
        let Some(fc) = self.cfg.accel_antialias_hz else {
            return;
        };
        let noise = white(&mut self.rng, self.cfg.accel_noise_density, h_s);
        antialias(&mut self.aa, fc, h_s).step(a_true + noise);
    }

    /// Advance the wheel accelerometer's analog part (if fitted) by one sub-step with the true
    /// unsprung acceleration `a_true` \[m/s^2\].
    #[inline]
    pub fn substep_wheel(&mut self, a_true: f64, h_s: f64) {
        let (Some(w), Some(fc)) = (self.cfg.wheel_accel, self.cfg.accel_antialias_hz) else {
            return;
        };
        let noise = white(&mut self.wheel_rng, w.noise_density, h_s);
        antialias(&mut self.wheel_aa, fc, h_s).step(a_true + noise);
    }

    /// Read the wheel sensors (those fitted) at the end of a cycle of `cycle_s`: true
    /// deflection x1 - x3 \[m\] and true x4' \[m/s^2\].
    pub fn read_wheel(
        &mut self,
        deflection_m: f64,
        a_true_mps2: f64,
        cycle_s: f64,
    ) -> WheelReading {
        let accel_mps2 = self.cfg.wheel_accel.map(|w| {
            let a = match &self.wheel_aa {
                Some(f) if self.cfg.accel_antialias_hz.is_some() => f.x[0],
                _ => a_true_mps2 + white(&mut self.wheel_rng, w.noise_density, cycle_s),
            };
            quantise(a, w.quantum_mps2)
        });
        let deflection_m = self.cfg.ride_height.map(|r| {
            let gauss: f64 = StandardNormal.sample(&mut self.ride_rng);
            quantise(deflection_m + r.noise_m * gauss, r.step_m)
        });
        WheelReading {
            accel_mps2,
            deflection_m,
        }
    }

    /// Read both sensors at the end of a cycle of `cycle_s`: true x1 \[m\] and true x2' \[m/s^2\].
    pub fn read(&mut self, x1_m: f64, a_true_mps2: f64, cycle_s: f64) -> SensorReading {
        let mut pos = x1_m;
        if self.cfg.encoder_noise_m > 0.0 {
            pos += self.cfg.encoder_noise_m * self.gauss();
        }
        if self.cfg.encoder_counts_per_m > 0.0 {
            pos = (pos * self.cfg.encoder_counts_per_m).round() / self.cfg.encoder_counts_per_m;
        }
        let mut acc = match &self.aa {
            Some(f) if self.cfg.accel_antialias_hz.is_some() => f.x[0],
            _ => {
                let g = self.cfg.accel_noise_density;
                let n = if g > 0.0 {
                    g * (1.0 / (2.0 * cycle_s)).sqrt() * self.gauss()
                } else {
                    0.0
                };
                a_true_mps2 + n
            }
        };
        if self.cfg.accel_quantum_mps2 > 0.0 {
            acc = (acc / self.cfg.accel_quantum_mps2).round() * self.cfg.accel_quantum_mps2;
        }
        SensorReading {
            position_m: pos,
            accel_mps2: acc,
            wheel: WheelReading::default(),
        }
    }
}

/// White noise of one-sided density `density` held over `h_s`: variance `density^2 / (2 h)`.
fn white(rng: &mut ChaCha8Rng, density: f64, h_s: f64) -> f64 {
    if density > 0.0 {
        let g: f64 = StandardNormal.sample(rng);
        density * (1.0 / (2.0 * h_s)).sqrt() * g
    } else {
        0.0
    }
}

fn quantise(v: f64, step: f64) -> f64 {
    if step > 0.0 {
        (v / step).round() * step
    } else {
        v
    }
}

/// The anti-alias filter for cut-off `fc` at sub-step `h_s`, rebuilt (state kept) when either
/// changes.
fn antialias(slot: &mut Option<Butterworth2>, fc: f64, h_s: f64) -> &mut Butterworth2 {
    let stale = slot.as_ref().is_none_or(|f| f.h_s != h_s || f.fc_hz != fc);
    if stale {
        let state = slot.as_ref().map(|f| f.x);
        let mut f = Butterworth2::new(fc, h_s);
        if let Some(x) = state {
            f.x = x;
        }
        *slot = Some(f);
    }
    slot.get_or_insert_with(|| Butterworth2::new(fc, h_s))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn encoder_quantises_to_2um() {
        let mut s = SensorModel::new(SensorConfig::default()).unwrap();
        let r = s.read(0.0123457, 0.0, 1e-3);
        assert!((r.position_m - 0.012346).abs() < 1e-12);
    }

    /// The RMS of `n` samples whose squares sum to `sum` is 1e-3 (m/s^2)/sqrt(Hz) through the
    /// default 500 Hz Butterworth (noise bandwidth 1.1107 f_c), within 5 %.
    fn assert_rms_of_default_band(sum: f64, n: usize) {
        let rms = (sum / n as f64).sqrt();
        let expect = 1e-3 * (1.1107f64 * 500.0).sqrt();
        assert!(
            (rms / expect - 1.0).abs() < 0.05,
            "rms {rms} expect {expect}"
        );
    }

    #[test]
    fn accel_noise_rms_matches_density_and_band() {
        // zero true accel: output RMS = density sqrt(ENBW), ENBW = 1.1107 fc for Butterworth-2
        let cfg = SensorConfig {
            seed: 3,
            ..SensorConfig::default()
        };
        let mut s = SensorModel::new(cfg).unwrap();
        let h = 1e-4;
        let (mut sum, mut n) = (0.0, 0);
        for k in 0..200_000 {
            s.substep(0.0, h);
            if k % 10 == 9 && k > 1000 {
                let r = s.read(0.0, 0.0, 1e-3);
                sum += r.accel_mps2 * r.accel_mps2;
                n += 1;
            }
        }
        assert_rms_of_default_band(sum, n);
    }

    #[test]
    fn antialias_passes_dc_and_is_butterworth_at_fc() {
        let cfg = SensorConfig {
            accel_noise_density: 0.0,
            accel_quantum_mps2: 0.0,
            ..SensorConfig::default()
        };
        let mut s = SensorModel::new(cfg).unwrap();
        for _ in 0..1000 {
            s.substep(1.0, 1e-4);
        }
        assert!((s.read(0.0, 0.0, 1e-3).accel_mps2 - 1.0).abs() < 1e-9);
        // 500 Hz sine: -3 dB
        let mut s = SensorModel::new(cfg).unwrap();
        let h = 1e-5;
        let mut peak: f64 = 0.0;
        for k in 0..20_000 {
            let t = k as f64 * h;
            s.substep((2.0 * std::f64::consts::PI * 500.0 * t).sin(), h);
            if t > 0.1 {
                peak = peak.max(s.read(0.0, 0.0, 1e-3).accel_mps2.abs());
            }
        }
        assert!(
            (peak - std::f64::consts::FRAC_1_SQRT_2).abs() < 0.01,
            "{peak}"
        );
    }

    #[test]
    fn bad_config_rejected() {
        let cfg = SensorConfig {
            accel_antialias_hz: Some(-1.0),
            ..SensorConfig::default()
        };
        assert!(SensorModel::new(cfg).is_err());
    }

    /// Fitting the wheel sensors leaves the body sensors' readings bit for bit unchanged (their
    /// noise comes from streams of their own), and the wheel accelerometer's noise matches its
    /// density like the body one's.
    #[test]
    fn wheel_sensors_leave_the_body_readings_unchanged() {
        let plain = SensorConfig {
            seed: 5,
            ..SensorConfig::default()
        };
        let fitted = SensorConfig {
            wheel_accel: Some(WheelAccelConfig {
                noise_density: 1e-3,
                quantum_mps2: 0.0,
            }),
            ride_height: Some(RideHeightConfig {
                step_m: 1e-4,
                noise_m: 1e-5,
            }),
            ..plain
        };
        let (mut a, mut b) = (
            SensorModel::new(plain).unwrap(),
            SensorModel::new(fitted).unwrap(),
        );
        let h = 1e-4;
        let (mut sum, mut n) = (0.0, 0);
        for k in 0..100_000 {
            let t = k as f64 * h;
            let acc = (30.0 * t).sin();
            a.substep(acc, h);
            b.substep(acc, h);
            b.substep_wheel(0.0, h);
            if k % 10 == 9 {
                let x1 = 0.01 * (30.0 * t).sin();
                assert_eq!(a.read(x1, acc, 1e-3), b.read(x1, acc, 1e-3));
                assert_eq!(a.read_wheel(0.003, 0.0, 1e-3), WheelReading::default());
                let w = b.read_wheel(0.003, 0.0, 1e-3);
                let d = w.deflection_m.unwrap();
                assert!((d - 0.003).abs() < 1e-4, "{d}");
                if k > 1000 {
                    let wa = w.accel_mps2.unwrap();
                    sum += wa * wa;
                    n += 1;
                }
            }
        }
        assert_rms_of_default_band(sum, n);
    }
}
