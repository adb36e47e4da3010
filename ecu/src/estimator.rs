//! State estimation from the SprungSensors frame: encoder position x1 (2 um steps) and
//! accelerometer (noise, anti-alias band, 1e-4 m/s^2 steps).
//!
//! - [`Differentiator`]: the paper's rig method, position only; velocity from a first-order
//!   high-pass ("filtered differentiator") `s wc/(s + wc)`, Tustin-discretised.
//! - [`Kalman`]: steady-state Kalman filter on the nominal sprung-mass model (eq 23) augmented
//!   with the lumped disturbance d1 (random walk) and the accelerometer's anti-alias filter
//!   (2nd-order Butterworth), fed the command actually applied. It fuses the encoder (low frequency,
//!   absolute) and the accelerometer (high frequency) and undoes the anti-alias lag: its
//!   acceleration output is the model's acceleration *now*, `nominal(x1, x2, v) + d1`.
//!
//! The encoder is taken to measure the absolute sprung displacement x1 (as on the paper's rig
//! and in the DBC), not the suspension deflection x1 - x3.

use crate::controller::{ControllerInput, LdoSmcParams, RoadForce};
use nalgebra::{Matrix2, SMatrix, Vector2};

/// One sensor sample in physical units.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Measurement {
    /// Encoder position [m].
    pub position_m: f64,
    /// Accelerometer [m/s^2].
    pub accel_mps2: f64,
}

/// Normalised innovation squared (NIS) of the last update, per measured channel: the squared
/// difference between a measurement and its prediction over the predicted variance. A
/// consistent sensor pair gives about 1 on average; a stuck, offset or noisy sensor gives more.
/// `None` for a channel the estimator does not predict.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Innovation {
    /// Encoder channel.
    pub position_nis: Option<f64>,
    /// Accelerometer channel.
    pub accel_nis: Option<f64>,
}

/// A state estimator run once per ECU period.
pub trait Estimator {
    /// Updates with the sample taken at `t_k`; `v_applied` is the command that was applied
    /// during `[t_{k-1}, t_k)`.
    fn update(&mut self, y: &Measurement, v_applied: f64) -> ControllerInput;
    /// A period without a sample (frame lost): extrapolate with the applied command.
    fn predict(&mut self, v_applied: f64);
    /// Bumpless re-initialisation on a fresh sample (after SAFE; command 0 was applied).
    fn reinit(&mut self, y: &Measurement) -> ControllerInput;
    /// Short name for logs.
    fn name(&self) -> &'static str;
    /// The innovation of the last [`Estimator::update`] (none by default: no prediction).
    fn innovation(&self) -> Innovation {
        Innovation::default()
    }
}

/// Paper's position-only velocity: high-pass filter of the position, corner `wc` [rad/s].
#[derive(Debug, Clone)]
pub struct Differentiator {
    a: f64,
    b: f64,
    x_prev: f64,
    v: f64,
    dt: f64,
}

impl Differentiator {
    /// Filtered differentiator with corner `wc` [rad/s] at period `dt` [s].
    pub fn new(wc: f64, dt: f64) -> Self {
        let a = (2.0 - wc * dt) / (2.0 + wc * dt);
        let b = 2.0 * wc / (2.0 + wc * dt);
        Self {
            a,
            b,
            x_prev: 0.0,
            v: 0.0,
            dt,
        }
    }
}

impl Estimator for Differentiator {
    fn update(&mut self, y: &Measurement, _v_applied: f64) -> ControllerInput {
        self.v = self.a * self.v + self.b * (y.position_m - self.x_prev);
        self.x_prev = y.position_m;
        ControllerInput {
            x1: y.position_m,
            x2: self.v,
            accel: None,
            road: None,
        }
    }
    fn predict(&mut self, _v_applied: f64) {
        // Position extrapolated with the last velocity, so the next difference spans one period.
        self.x_prev += self.v * self.dt;
    }
    fn reinit(&mut self, y: &Measurement) -> ControllerInput {
        self.x_prev = y.position_m;
        self.v = 0.0;
        ControllerInput {
            x1: y.position_m,
            x2: 0.0,
            accel: None,
            road: None,
        }
    }
    fn name(&self) -> &'static str {
        "differentiator"
    }
}

/// Sensor and disturbance model of the [`Kalman`] estimator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KalmanModel {
    /// Encoder resolution [m] (quantisation noise step^2/12).
    pub position_step_m: f64,
    /// Extra encoder white noise, standard deviation per sample [m].
    pub position_noise_m: f64,
    /// Accelerometer white-noise density [(m/s^2)/sqrt(Hz)].
    pub accel_noise_density: f64,
    /// Accelerometer anti-alias band (2nd-order Butterworth) [Hz]; 0 = no filter modelled.
    pub accel_band_hz: f64,
    /// Accelerometer resolution [m/s^2].
    pub accel_step: f64,
    /// Disturbance random-walk intensity [(m/s^3)^2/Hz]: sets how fast d1 is tracked.
    pub q_disturbance: f64,
    /// Velocity process noise intensity [(m/s^2)^2/Hz] (model error).
    pub q_velocity: f64,
    /// Kinematic model: `x2' = d + k0 v / m_s0` (spring and damper terms left in d), so the
    /// velocity comes from the integrated acceleration and the encoder only, never from the
    /// nominal spring/damper model.
    pub kinematic: bool,
}

impl Default for KalmanModel {
    fn default() -> Self {
        Self {
            position_step_m: 2e-6,
            position_noise_m: 0.0,
            accel_noise_density: 1e-3,
            accel_band_hz: 500.0,
            accel_step: 1e-4,
            q_disturbance: 1e3,
            q_velocity: 1e-6,
            kinematic: true,
        }
    }
}

const NZ: usize = 5;
type MZ = SMatrix<f64, NZ, NZ>;
type VZ = SMatrix<f64, NZ, 1>;
type KZ = SMatrix<f64, NZ, 2>;
type M2Z = SMatrix<f64, { 2 * NZ }, { 2 * NZ }>;

/// Steady-state Kalman filter, state `[x1, x2, d1, a_f, a_f']` (a_f: the accelerometer's
/// anti-alias output, a 2nd-order Butterworth low-pass as in plant-emulator's sensor model).
#[derive(Debug, Clone)]
pub struct Kalman {
    p: LdoSmcParams,
    f: MZ,
    g: VZ,
    h: SMatrix<f64, 2, NZ>,
    /// Direct feed of the command into the accel measurement (no anti-alias model).
    d_acc: f64,
    k: KZ,
    z: VZ,
    filtered: bool,
    kinematic: bool,
    /// Predicted innovation variances (position, accel), steady state.
    s_diag: [f64; 2],
    nis: Innovation,
}

/// Matrix exponential by scaling and squaring with a Taylor series, written out because it
/// keeps the Van Loan block in a fixed-size (stack) matrix.
fn expm(a: &M2Z) -> M2Z {
    let norm = a.abs().row_sum().max();
    let s = if norm > 0.5 {
        (norm / 0.5).log2().ceil() as i32
    } else {
        0
    };
    let a = a / 2f64.powi(s);
    let mut term = M2Z::identity();
    let mut sum = M2Z::identity();
    for i in 1..20 {
        term = term * a / i as f64;
        sum += term;
    }
    for _ in 0..s {
        sum = sum * sum;
    }
    sum
}

impl Kalman {
    /// Builds the filter for the nominal parameters `p`, sensor model `m` and period `dt`,
    /// solving the Riccati equation once (construction only).
    pub fn new(p: &LdoSmcParams, m: &KalmanModel, dt: f64) -> Self {
        let filtered = m.accel_band_hz > 0.0;
        let wa = 2.0 * std::f64::consts::PI * m.accel_band_hz;
        let (ka, ba, kv) = if m.kinematic {
            (0.0, 0.0, p.k0 / p.m_s0)
        } else {
            (p.k_s0 / p.m_s0, p.b_s0 / p.m_s0, p.k0 / p.m_s0)
        };
        // Continuous model z' = A z + B v + G w.
        let mut a = MZ::zeros();
        a[(0, 1)] = 1.0;
        a[(1, 0)] = -ka;
        a[(1, 1)] = -ba;
        a[(1, 2)] = 1.0;
        let mut b = VZ::zeros();
        b[1] = kv;
        a[(3, 4)] = 1.0;
        if filtered {
            // a_f'' = wa^2 (a - a_f) - sqrt(2) wa a_f', a = x2' of the nominal model.
            let w2 = wa * wa;
            a[(4, 0)] = -ka * w2;
            a[(4, 1)] = -ba * w2;
            a[(4, 2)] = w2;
            a[(4, 3)] = -w2;
            a[(4, 4)] = -std::f64::consts::SQRT_2 * wa;
            b[4] = kv * w2;
        } else {
            a[(4, 3)] = -1.0; // unused, decoupled, stable
            a[(4, 4)] = -2.0;
        }
        // Van Loan: exp([[-A, Qc], [0, A^T]] dt); ZOH of B from exp([[A, B], [0, 0]] dt).
        let mut qc = MZ::zeros();
        qc[(1, 1)] = m.q_velocity;
        qc[(2, 2)] = m.q_disturbance;
        let mut vl = M2Z::zeros();
        vl.fixed_view_mut::<NZ, NZ>(0, 0).copy_from(&(-a * dt));
        vl.fixed_view_mut::<NZ, NZ>(0, NZ).copy_from(&(qc * dt));
        vl.fixed_view_mut::<NZ, NZ>(NZ, NZ)
            .copy_from(&(a.transpose() * dt));
        let e = expm(&vl);
        let f: MZ = e.fixed_view::<NZ, NZ>(NZ, NZ).transpose();
        let q: MZ = f * e.fixed_view::<NZ, NZ>(0, NZ);
        let mut ab = M2Z::zeros();
        ab.fixed_view_mut::<NZ, NZ>(0, 0).copy_from(&(a * dt));
        ab.fixed_view_mut::<NZ, 1>(0, NZ).copy_from(&(b * dt));
        let eb = expm(&ab);
        let g: VZ = eb.fixed_view::<NZ, 1>(0, NZ).into();

        let mut h = SMatrix::<f64, 2, NZ>::zeros();
        h[(0, 0)] = 1.0;
        let d_acc = if filtered {
            h[(1, 3)] = 1.0;
            0.0
        } else {
            h[(1, 0)] = -ka;
            h[(1, 1)] = -ba;
            h[(1, 2)] = 1.0;
            kv
        };
        // Noise bandwidth of the 2nd-order Butterworth: 1.11 f_c; without it, Nyquist.
        let band = if filtered {
            1.1107 * m.accel_band_hz
        } else {
            0.5 / dt
        };
        let r = Matrix2::new(
            m.position_step_m.powi(2) / 12.0 + m.position_noise_m.powi(2),
            0.0,
            0.0,
            (m.accel_noise_density.powi(2) * band + m.accel_step.powi(2) / 12.0).max(1e-12),
        );
        // Riccati iteration (a priori covariance), Joseph form.
        let mut pm = MZ::identity() * 1e-2;
        let mut k = KZ::zeros();
        let mut s_diag = [r[(0, 0)], r[(1, 1)]];
        for _ in 0..200_000 {
            let s = h * pm * h.transpose() + r;
            s_diag = [s[(0, 0)], s[(1, 1)]];
            let Some(si) = s.try_inverse() else { break };
            let kn = pm * h.transpose() * si;
            let ikh = MZ::identity() - kn * h;
            let post = ikh * pm * ikh.transpose() + kn * r * kn.transpose();
            let next = f * post * f.transpose() + q;
            let done = (kn - k).abs().max() < 1e-12 * kn.abs().max().max(1.0);
            k = kn;
            pm = 0.5 * (next + next.transpose());
            if done {
                break;
            }
        }
        Self {
            p: *p,
            f,
            g,
            h,
            d_acc,
            k,
            z: VZ::zeros(),
            filtered,
            kinematic: m.kinematic,
            s_diag,
            nis: Innovation::default(),
        }
    }

    /// The steady-state gain (rows x1, x2, d1, a_f, a_f'; columns position, accel).
    pub fn gain(&self) -> &KZ {
        &self.k
    }

    fn output(&self, v_applied: f64) -> ControllerInput {
        let (x1, x2, d) = (self.z[0], self.z[1], self.z[2]);
        let accel = if self.kinematic {
            d + self.p.k0 * v_applied / self.p.m_s0
        } else {
            self.p.nominal_accel(x1, x2, v_applied) + d
        };
        ControllerInput {
            x1,
            x2,
            accel: Some(accel),
            road: None,
        }
    }
}

impl Estimator for Kalman {
    fn update(&mut self, y: &Measurement, v_applied: f64) -> ControllerInput {
        let pred = self.f * self.z + self.g * v_applied;
        let yv = Vector2::new(y.position_m, y.accel_mps2);
        let innov = yv - self.h * pred - Vector2::new(0.0, self.d_acc * v_applied);
        self.z = pred + self.k * innov;
        self.nis = Innovation {
            position_nis: Some(innov[0] * innov[0] / self.s_diag[0]),
            accel_nis: Some(innov[1] * innov[1] / self.s_diag[1]),
        };
        self.output(v_applied)
    }
    fn predict(&mut self, v_applied: f64) {
        self.z = self.f * self.z + self.g * v_applied;
    }
    fn reinit(&mut self, y: &Measurement) -> ControllerInput {
        let d1 = if self.kinematic {
            y.accel_mps2
        } else {
            y.accel_mps2 - self.p.nominal_accel(y.position_m, 0.0, 0.0)
        };
        let af = if self.filtered { y.accel_mps2 } else { 0.0 };
        self.z = VZ::from_column_slice(&[y.position_m, 0.0, d1, af, 0.0]);
        self.output(0.0)
    }
    fn name(&self) -> &'static str {
        "kalman"
    }
    fn innovation(&self) -> Innovation {
        self.nis
    }
}

/// Steady-state Kalman filter of the sprung-mass kinematics with the accelerometer as the
/// *input*: `x1' = x2`, `x2' = a`, the velocity increment over `[t_{k-1}, t_k]` taken as
/// `T a_k` (the anti-alias filter's group delay, `sqrt(2)/(2 pi f_c)` = 0.45 ms at 500 Hz,
/// makes `a_k` the mid-interval acceleration, which is what the trapezoid rule wants), the
/// accelerometer noise as process noise and the encoder as the measurement. The velocity thus
/// never depends on the nominal model or on the disturbance, and the acceleration handed to
/// the controller is the measured one.
#[derive(Debug, Clone)]
pub struct KinematicKalman {
    dt: f64,
    /// Gains from the position innovation to (x1, x2).
    k: [f64; 2],
    x1: f64,
    x2: f64,
    accel: f64,
    /// Predicted variance of the position innovation [m^2], steady state.
    s_pos: f64,
    nis: Innovation,
}

impl KinematicKalman {
    /// Builds the filter for sensor model `m` at period `dt`.
    pub fn new(m: &KalmanModel, dt: f64) -> Self {
        let band = if m.accel_band_hz > 0.0 {
            1.1107 * m.accel_band_hz
        } else {
            0.5 / dt
        };
        let var_a = (m.accel_noise_density.powi(2) * band + m.accel_step.powi(2) / 12.0).max(1e-14)
            + m.q_velocity / dt;
        let r = (m.position_step_m.powi(2) / 12.0 + m.position_noise_m.powi(2)).max(1e-18);
        let f = Matrix2::new(1.0, dt, 0.0, 1.0);
        let gv = Vector2::new(0.5 * dt * dt, dt);
        let q = gv * gv.transpose() * var_a;
        let mut p = Matrix2::<f64>::identity() * 1e-6;
        let mut k = Vector2::<f64>::zeros();
        for _ in 0..1_000_000 {
            let s = p[(0, 0)] + r;
            let kn = Vector2::new(p[(0, 0)] / s, p[(1, 0)] / s);
            let mut post = p;
            post -= kn * Vector2::new(p[(0, 0)], p[(0, 1)]).transpose();
            let next = f * post * f.transpose() + q;
            let done = (kn - k).abs().max() < 1e-13 * kn.abs().max().max(1e-9);
            k = kn;
            p = 0.5 * (next + next.transpose());
            if done {
                break;
            }
        }
        Self {
            dt,
            k: [k[0], k[1]],
            x1: 0.0,
            x2: 0.0,
            accel: 0.0,
            s_pos: p[(0, 0)] + r,
            nis: Innovation::default(),
        }
    }
    /// Steady-state gains (position innovation -> x1, x2).
    pub fn gain(&self) -> [f64; 2] {
        self.k
    }
}

impl Estimator for KinematicKalman {
    fn update(&mut self, y: &Measurement, _v_applied: f64) -> ControllerInput {
        let a = y.accel_mps2;
        let x1p = self.x1 + self.dt * self.x2 + 0.5 * self.dt * self.dt * a;
        let x2p = self.x2 + self.dt * a;
        let innov = y.position_m - x1p;
        self.nis.position_nis = Some(innov * innov / self.s_pos);
        self.x1 = x1p + self.k[0] * innov;
        self.x2 = x2p + self.k[1] * innov;
        self.accel = a;
        ControllerInput {
            x1: self.x1,
            x2: self.x2,
            accel: Some(a),
            road: None,
        }
    }
    fn predict(&mut self, _v_applied: f64) {
        self.x1 += self.dt * self.x2 + 0.5 * self.dt * self.dt * self.accel;
        self.x2 += self.dt * self.accel;
    }
    fn reinit(&mut self, y: &Measurement) -> ControllerInput {
        self.x1 = y.position_m;
        self.x2 = 0.0;
        self.accel = y.accel_mps2;
        ControllerInput {
            x1: self.x1,
            x2: 0.0,
            accel: Some(y.accel_mps2),
            road: None,
        }
    }
    fn name(&self) -> &'static str {
        "kinematic-kalman"
    }
    fn innovation(&self) -> Innovation {
        self.nis
    }
}

/// One sample of the optional wheel sensors (`None`: not fitted, or not in this frame).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WheelMeasurement {
    /// Wheel (unsprung) accelerometer x4' [m/s^2].
    pub accel_mps2: Option<f64>,
    /// Ride-height sensor: suspension deflection x1 - x3 [m].
    pub deflection_m: Option<f64>,
}

/// The wheel sensors a [`WheelEstimator`] is built for, with their data-sheet noise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WheelModel {
    /// The wheel accelerometer: white-noise density [(m/s^2)/sqrt(Hz)], anti-alias band [Hz]
    /// and resolution [m/s^2] (the body accelerometer's fields of [`KalmanModel`]).
    pub accel: KalmanModel,
    /// The ride-height sensor's resolution and noise [m], if fitted.
    pub ride_height: Option<RideHeightModel>,
    /// Without a ride-height sensor, the corner of the leaky double integration of the wheel
    /// acceleration [Hz]: below it x3 and x4 are not known (the observer's drift follows).
    pub highpass_hz: f64,
}

/// A ride-height sensor's resolution and noise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RideHeightModel {
    /// Resolution [m].
    pub step_m: f64,
    /// Noise standard deviation [m].
    pub noise_m: f64,
}

/// A wheel-sensor model that cannot be built: the parameter, its value, what is allowed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("wheel sensors: `{name}` = {value} is invalid: {allowed}")]
pub struct WheelModelError {
    /// The parameter.
    pub name: &'static str,
    /// Its value.
    pub value: f64,
    /// What is allowed.
    pub allowed: &'static str,
}

/// The unsprung state `[x3, x4]` from the wheel sensors, turned into the [`RoadForce`] that
/// eq (23)'s d1 gets from it under the nominal model.
/// - Wheel accelerometer and ride-height sensor: a [`KinematicKalman`] of the wheel (its
///   acceleration as the input), measuring `x3 = x1 - deflection` with the encoder.
/// - Wheel accelerometer alone: the acceleration integrated twice with a leak at
///   `highpass_hz` (x3 is not observable without an absolute reference).
///
/// A sample without the sensors it needs, or with a non-finite value, changes nothing: the
/// last road force is held, so the observer's residual keeps its meaning.
#[derive(Debug, Clone)]
pub struct WheelEstimator {
    p: LdoSmcParams,
    form: WheelForm,
    /// The last road force (None before the first good sample and after a restart).
    last: Option<RoadForce>,
    /// The last good wheel acceleration [m/s^2] (a missed period's prediction).
    a_last: f64,
    /// A restart was asked for without a sample: the next good sample restarts the state.
    restart: bool,
}

#[derive(Debug, Clone)]
enum WheelForm {
    Absolute(KinematicKalman),
    Relative {
        dt: f64,
        keep: f64,
        x3: f64,
        x4: f64,
    },
}

/// One period of the wheel accelerometer's double integration, each state leaking by `keep`.
fn leaky_step(dt: f64, keep: f64, x3: &mut f64, x4: &mut f64, a: f64) -> (f64, f64) {
    *x3 = keep * (*x3 + dt * *x4 + 0.5 * dt * dt * a);
    *x4 = keep * (*x4 + dt * a);
    (*x3, *x4)
}

impl WheelEstimator {
    /// The estimator for wheel sensors `m`, nominal parameters `p`, encoder resolution
    /// `encoder_step_m` [m], at period `dt` [s]; an error names the parameter that is not a
    /// finite, non-negative number (`dt` and, without a ride-height sensor, `highpass_hz`:
    /// positive).
    pub fn new(
        p: &LdoSmcParams,
        m: &WheelModel,
        encoder_step_m: f64,
        dt: f64,
    ) -> Result<Self, WheelModelError> {
        let check = |name, value: f64, positive: bool| {
            let ok = value.is_finite() && (value > 0.0 || (!positive && value == 0.0));
            if ok {
                Ok(())
            } else {
                Err(WheelModelError {
                    name,
                    value,
                    allowed: if positive {
                        "a finite number > 0"
                    } else {
                        "a finite number >= 0"
                    },
                })
            }
        };
        check("dt", dt, true)?;
        check("encoder_step_m", encoder_step_m, false)?;
        check(
            "accel.accel_noise_density",
            m.accel.accel_noise_density,
            false,
        )?;
        check("accel.accel_band_hz", m.accel.accel_band_hz, false)?;
        check("accel.accel_step", m.accel.accel_step, false)?;
        let form = match m.ride_height {
            Some(rh) => {
                check("ride_height.step_m", rh.step_m, false)?;
                check("ride_height.noise_m", rh.noise_m, false)?;
                // x3 = encoder - deflection: both quantisations and the sensor's noise.
                let var =
                    encoder_step_m.powi(2) / 12.0 + rh.step_m.powi(2) / 12.0 + rh.noise_m.powi(2);
                let model = KalmanModel {
                    position_step_m: 0.0,
                    position_noise_m: var.sqrt(),
                    ..m.accel
                };
                WheelForm::Absolute(KinematicKalman::new(&model, dt))
            }
            None => {
                check("highpass_hz", m.highpass_hz, true)?;
                WheelForm::Relative {
                    dt,
                    keep: (-2.0 * std::f64::consts::PI * m.highpass_hz * dt).exp(),
                    x3: 0.0,
                    x4: 0.0,
                }
            }
        };
        Ok(Self {
            p: *p,
            form,
            last: None,
            a_last: 0.0,
            restart: false,
        })
    }

    /// The good part of a sample: its wheel acceleration and the measured x3 (`None` for the
    /// relative form), or `None` when a needed value is missing or not finite.
    fn usable(&self, w: &WheelMeasurement, x1_m: f64) -> Option<(f64, Option<f64>)> {
        let a = w.accel_mps2.filter(|a| a.is_finite())?;
        match self.form {
            WheelForm::Absolute(_) => {
                let x3 = x1_m - w.deflection_m?;
                x3.is_finite().then_some((a, Some(x3)))
            }
            WheelForm::Relative { .. } => Some((a, None)),
        }
    }

    fn road(&self, x3: f64, x4: f64, a: f64) -> RoadForce {
        let p = &self.p;
        RoadForce {
            accel_mps2: (p.k_s0 * x3 + p.b_s0 * x4) / p.m_s0,
            rate_mps3: (p.k_s0 * x4 + p.b_s0 * a) / p.m_s0,
        }
    }

    /// Restarts the state from rest at a good sample.
    fn restart_at(&mut self, a: f64, x3_measured: Option<f64>) -> RoadForce {
        let x3 = match (&mut self.form, x3_measured) {
            (WheelForm::Absolute(kf), Some(x3)) => {
                kf.reinit(&Measurement {
                    position_m: x3,
                    accel_mps2: a,
                })
                .x1
            }
            (WheelForm::Relative { x3, x4, .. }, _) => {
                (*x3, *x4) = (0.0, 0.0);
                0.0
            }
            (WheelForm::Absolute(_), None) => 0.0, // not reached: usable() gives x3
        };
        self.restart = false;
        self.a_last = a;
        let r = self.road(x3, 0.0, a);
        self.last = Some(r);
        r
    }

    /// Updates with this period's wheel sample and the encoder's `x1` [m]. A sample without
    /// the sensors this estimator needs, or with a non-finite value, holds the last road force
    /// (`None` before the first good sample).
    pub fn update(&mut self, w: &WheelMeasurement, x1_m: f64) -> Option<RoadForce> {
        let Some((a, x3_measured)) = self.usable(w, x1_m) else {
            return self.last;
        };
        if self.restart || self.last.is_none() {
            return Some(self.restart_at(a, x3_measured));
        }
        let (x3, x4) = match (&mut self.form, x3_measured) {
            (WheelForm::Absolute(kf), Some(x3)) => {
                let s = kf.update(
                    &Measurement {
                        position_m: x3,
                        accel_mps2: a,
                    },
                    0.0,
                );
                (s.x1, s.x2)
            }
            (WheelForm::Relative { dt, keep, x3, x4 }, _) => leaky_step(*dt, *keep, x3, x4, a),
            (WheelForm::Absolute(_), None) => return self.last, // not reached
        };
        self.a_last = a;
        let r = self.road(x3, x4, a);
        self.last = Some(r);
        self.last
    }

    /// A period without a sensor frame (DEGRADED): the state is extrapolated with the last
    /// wheel acceleration, as the body estimator extrapolates its own.
    pub fn predict(&mut self) {
        if self.last.is_none() || self.restart {
            return;
        }
        let a = self.a_last;
        let (x3, x4) = match &mut self.form {
            WheelForm::Absolute(kf) => {
                kf.predict(0.0);
                (kf.x1, kf.x2)
            }
            WheelForm::Relative { dt, keep, x3, x4 } => leaky_step(*dt, *keep, x3, x4, a),
        };
        self.last = Some(self.road(x3, x4, a));
    }

    /// Restarts from rest (after SAFE or a gap) at this sample when it is good, else at the
    /// next good one; returns the road force of the restarted state (`None` until then).
    pub fn reinit(&mut self, w: Option<&WheelMeasurement>, x1_m: f64) -> Option<RoadForce> {
        match w.and_then(|w| self.usable(w, x1_m)) {
            Some((a, x3)) => Some(self.restart_at(a, x3)),
            None => {
                self.restart = true;
                self.last = None;
                None
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn differentiator_tracks_a_ramp() {
        let mut d = Differentiator::new(2.0 * std::f64::consts::PI * 100.0, 1e-3);
        let mut out = ControllerInput::default();
        for k in 0..200 {
            out = d.update(
                &Measurement {
                    position_m: 0.01 * k as f64 * 1e-3,
                    accel_mps2: 0.0,
                },
                0.0,
            );
        }
        assert!((out.x2 - 0.01).abs() < 1e-9, "{}", out.x2);
    }

    /// Noise-free sine motion of the nominal model: the filter's velocity converges to truth.
    #[test]
    fn kalman_tracks_velocity_of_a_sine() {
        let p = LdoSmcParams::car();
        let m = KalmanModel {
            accel_band_hz: 0.0,
            ..KalmanModel::default()
        };
        let dt = 1e-3;
        let mut kf = Kalman::new(&p, &m, dt);
        let w = 2.0 * std::f64::consts::PI * 2.0;
        let amp = 0.01;
        let mut err: f64 = 0.0;
        for k in 0..3000 {
            let t = k as f64 * dt;
            let y = Measurement {
                position_m: amp * (w * t).sin(),
                accel_mps2: -amp * w * w * (w * t).sin(),
            };
            let out = kf.update(&y, 0.0);
            if k > 2000 {
                err = err.max((out.x2 - amp * w * (w * t).cos()).abs());
            }
        }
        assert!(err < 1e-4, "{err}");
        assert!(kf.gain().iter().all(|g| g.is_finite()));
    }

    fn wheel_model(ride_height: Option<RideHeightModel>) -> WheelModel {
        WheelModel {
            accel: KalmanModel {
                accel_noise_density: 1e-3,
                accel_band_hz: 0.0,
                accel_step: 1e-3,
                ..KalmanModel::default()
            },
            ride_height,
            highpass_hz: 0.5,
        }
    }

    /// A wheel-hop motion (x3 = A sin(w t) at 9 Hz, body still): the road force of eq (23)'s
    /// d1 follows `(k_s0 x3 + b_s0 x4) / m_s0`. With the ride-height sensor (absolute x3) within
    /// 1 % of its amplitude (measured 0.28 %); with the wheel accelerometer alone within 7 %
    /// (measured 5.9 %: the leak's phase at 9 Hz, 0.5 Hz / 9 Hz = 5.6 %).
    #[test]
    fn wheel_estimator_recovers_the_road_force_of_a_wheel_hop() {
        let p = LdoSmcParams::car();
        let dt = 1e-3;
        let w = 2.0 * std::f64::consts::PI * 9.0;
        let amp = 0.002;
        let rh = RideHeightModel {
            step_m: 0.2 / 4096.0,
            noise_m: 0.0,
        };
        for (model, bound) in [(wheel_model(Some(rh)), 0.01), (wheel_model(None), 0.07)] {
            let mut we = WheelEstimator::new(&p, &model, 2e-6, dt).unwrap();
            let force_amp = amp * (p.k_s0.powi(2) + (p.b_s0 * w).powi(2)).sqrt() / p.m_s0;
            let mut worst: f64 = 0.0;
            for k in 0..6000 {
                let t = k as f64 * dt;
                // The accelerometer's anti-alias lag makes its sample the mid-interval value,
                // which the kinematic filter expects (see [`KinematicKalman`]).
                let (x3, x4, a) = (
                    amp * (w * t).sin(),
                    amp * w * (w * t).cos(),
                    -amp * w * w * (w * (t - 0.5 * dt)).sin(),
                );
                // Deflection x1 - x3 with x1 = 0, quantised like the sensor.
                let defl = (-x3 / rh.step_m).round() * rh.step_m;
                let y = WheelMeasurement {
                    accel_mps2: Some(a),
                    deflection_m: Some(defl),
                };
                let road = we.update(&y, 0.0).expect("both sensors present");
                if k > 4000 {
                    let truth = (p.k_s0 * x3 + p.b_s0 * x4) / p.m_s0;
                    worst = worst.max((road.accel_mps2 - truth).abs() / force_amp);
                }
            }
            assert!(
                worst < bound,
                "{:?}: worst error {worst}",
                model.ride_height
            );
        }
    }

    /// Before its first good sample the wheel estimator gives no road force; afterwards a
    /// sample without its sensors, or with a NaN, holds the last one and changes no state.
    #[test]
    fn a_missing_or_non_finite_wheel_sample_holds_the_last_road_force() {
        let p = LdoSmcParams::car();
        let rh = RideHeightModel {
            step_m: 1e-4,
            noise_m: 0.0,
        };
        let mut we = WheelEstimator::new(&p, &wheel_model(Some(rh)), 2e-6, 1e-3).unwrap();
        let only_accel = WheelMeasurement {
            accel_mps2: Some(1.0),
            deflection_m: None,
        };
        assert_eq!(we.update(&only_accel, 0.0), None);
        assert_eq!(we.update(&WheelMeasurement::default(), 0.0), None);
        let good = WheelMeasurement {
            accel_mps2: Some(1.0),
            deflection_m: Some(-0.002),
        };
        let mut last = None;
        for _ in 0..10 {
            last = we.update(&good, 0.0);
        }
        let last = last.expect("a road force after good samples");
        for bad in [
            only_accel,
            WheelMeasurement {
                accel_mps2: Some(f64::NAN),
                deflection_m: Some(0.0),
            },
            WheelMeasurement {
                accel_mps2: Some(1.0),
                deflection_m: Some(f64::INFINITY),
            },
        ] {
            assert_eq!(we.update(&bad, 0.0), Some(last), "{bad:?}");
        }
        assert_eq!(we.update(&good, f64::NAN), Some(last), "a NaN encoder");
        // The state was untouched: the next good sample continues from it.
        let next = we.update(&good, 0.0).unwrap();
        assert!(next.accel_mps2.is_finite() && next.rate_mps3.is_finite());
    }

    /// A wheel model that cannot work is refused at construction, naming the parameter.
    #[test]
    fn bad_wheel_models_name_the_parameter() {
        let p = LdoSmcParams::car();
        let e = WheelEstimator::new(
            &p,
            &WheelModel {
                highpass_hz: 0.0,
                ..wheel_model(None)
            },
            2e-6,
            1e-3,
        )
        .unwrap_err();
        assert_eq!(e.name, "highpass_hz");
        let rh = RideHeightModel {
            step_m: f64::NAN,
            noise_m: 0.0,
        };
        let e = WheelEstimator::new(&p, &wheel_model(Some(rh)), 2e-6, 1e-3).unwrap_err();
        assert!(e.to_string().contains("ride_height.step_m"), "{e}");
        let e = WheelEstimator::new(&p, &wheel_model(None), 2e-6, 0.0).unwrap_err();
        assert_eq!(e.name, "dt");
    }
}
