//! Control laws: the paper's LDO-SMC (eqs (25)-(32)), a passive baseline and a skyhook damper,
//! all behind [`Controller`].
//!
//! # Discretisation (ECU period `T`)
//! The ECU samples the states at `t_k = k T` and holds its command over `[t_k, t_k + T)`.
//! - Eqs (25), (27)-(29) and (31) are algebraic and evaluated at `t_k`.
//! - [`ObserverForm::Paper`]: eq (32) is integrated by one forward-Euler step per period,
//!   `p_{k+1} = p_k - T w (S x2_k - (k_s0 x1_k + b_s0 x2_k)/m_s0 + d1_hat_k + k0 v_k/m_s0)`,
//!   where `v_k` is the command actually applied during the interval (after saturation, rate
//!   limit and safe state: [`Controller::commit`]). With eq (31) this makes
//!   `d1_hat_{k+1} = (1 - wT) d1_hat_k + wT d1_k`, a first-order filter of the finite-difference
//!   disturbance `d1_k = (sigma_{k+1} - sigma_k)/T - (nominal terms)` with unit DC gain; it is
//!   stable only for `wT < 2` (see [`crate::stability`]).
//! - [`ObserverForm::MeasuredAccel`]: eq (33) `d1_hat' = w (d1 - d1_hat)` driven by the
//!   disturbance computed from the measured acceleration and the nominal model, eq (23):
//!   `d1_k = a_k - (-k_s0 x1_k - b_s0 x2_k + k0 v_{k-1})/m_s0` (`v_{k-1}` is the command applied
//!   while the acceleration `a_k` was produced). The filter is discretised exactly for a held
//!   input (`alpha = 1 - exp(-wT)`), the limit of ever finer Euler sub-steps
//!   ([`LdoSmc::with_observer_substeps`] exists to show it).
//!   In continuous time both forms give the same `d1_hat` (eq 33).
//! - [`ObserverForm::MeasuredAccel2`]: the same measured `d1_k`, a type-2 tracking filter
//!   (pole pair at w with damping zeta), `d1_hat + lead d1_rate` used in eq (29).
//! - [`ObserverForm::InternalModel`] (shipped): the same measured `d1_k` (eq 23) through a
//!   steady-state Kalman filter whose model of d1 is `c + o` ([`InternalModel`]): a drift `c`
//!   (integrated random walk, so ramps are followed without steady error like the type-2
//!   filter) and a lightly damped oscillator `o` at the wheel-hop frequency with the body
//!   held, `sqrt(k_t/m_us)` = 56.7 rad/s for the car: the residual suspension force the
//!   observer must follow on random roads is narrowband there. The model is discretised
//!   exactly (Van Loan), the measurement variance is the accelerometer's (density through the
//!   anti-alias band, plus quantisation), and the Riccati equation is solved once at
//!   construction. Eq (29) uses the estimate predicted `lead` into the hold interval,
//!   `d1(t_k + lead) = h exp(A lead) x_k`. Its error transfer function has a notch at the
//!   oscillator, so it follows the wheel hop with a smaller error than the type-2 filter
//!   (unit test `internal_model_follows_the_wheel_hop_where_the_type_2_filter_lags`) and
//!   less noise bandwidth elsewhere.

/// Nominal plant and control parameters of LDO-SMC, with the paper's names.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LdoSmcParams {
    /// Nominal actuator gain k0 [-].
    pub k0: f64,
    /// Nominal sprung mass m_s0 [kg].
    pub m_s0: f64,
    /// Nominal suspension stiffness k_s0 [N/m].
    pub k_s0: f64,
    /// Nominal suspension damping b_s0 [N s/m].
    pub b_s0: f64,
    /// Reaching gain k1 of eq (28) [1/s].
    pub k1: f64,
    /// Sliding-surface slope S of eq (25) [1/s].
    pub s: f64,
    /// Observer gain w of eqs (31)-(32) [1/s] (the observer pole in rad/s).
    pub w: f64,
}

impl LdoSmcParams {
    /// Section 5, paper-fit reading: observer pole 900 rad/s (paper-notes.md).
    pub const fn car() -> Self {
        Self {
            k0: 1.0,
            m_s0: 350.0,
            k_s0: 13500.0,
            b_s0: 1250.0,
            k1: 20.0,
            s: 2.0,
            w: 900.0,
        }
    }
    /// Section 5 with w literally as printed, `m_s0 x 900 = 315,000 1/s` (refused at 1 ms).
    pub const fn car_as_printed() -> Self {
        Self {
            w: 350.0 * 900.0,
            ..Self::car()
        }
    }
    /// Section 6 (rig): m_s0 = 2, k_s0 = 800, b_s0 = 6, S = 2, w printed as `m_s0 x 100`, read
    /// like the car as an observer pole of 100 rad/s; k0 = 1 and k1 = 20 as in Section 5.
    pub const fn rig() -> Self {
        Self {
            k0: 1.0,
            m_s0: 2.0,
            k_s0: 800.0,
            b_s0: 6.0,
            k1: 20.0,
            s: 2.0,
            w: 100.0,
        }
    }
    /// Nominal acceleration of eq (23) without the disturbance [m/s^2].
    #[inline]
    pub fn nominal_accel(&self, x1: f64, x2: f64, v: f64) -> f64 {
        (-self.k_s0 * x1 - self.b_s0 * x2 + self.k0 * v) / self.m_s0
    }
    /// Sliding variable sigma, eq (25) [m/s].
    #[inline]
    pub fn sigma(&self, x1: f64, x2: f64) -> f64 {
        self.s * x1 + x2
    }
    /// Equivalent control v_eq, eq (28).
    #[inline]
    pub fn v_eq(&self, x1: f64, x2: f64) -> f64 {
        let sigma = self.sigma(x1, x2);
        -self.m_s0 / self.k0
            * (self.s * x2 + self.k1 * sigma - (self.k_s0 * x1 + self.b_s0 * x2) / self.m_s0)
    }
    /// Disturbance-compensating control v_n, eq (29).
    #[inline]
    pub fn v_n(&self, d1_hat: f64) -> f64 {
        -self.m_s0 / self.k0 * d1_hat
    }
    /// Right-hand side of eq (32), `p'`, for the applied command `v`.
    #[inline]
    pub fn p_dot(&self, x1: f64, x2: f64, d1_hat: f64, v: f64) -> f64 {
        -self.w
            * (self.s * x2 - (self.k_s0 * x1 + self.b_s0 * x2) / self.m_s0
                + d1_hat
                + self.k0 * v / self.m_s0)
    }
}

/// What the estimator hands to the controller at one sample.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ControllerInput {
    /// Sprung-mass displacement estimate x1 [m].
    pub x1: f64,
    /// Sprung-mass velocity estimate x2 [m/s].
    pub x2: f64,
    /// Sprung-mass acceleration estimate at this sample [m/s^2], `None` without accelerometer.
    pub accel: Option<f64>,
    /// The part of d1 (eq 23) that the wheel sensors explain, `None` without them (the DBC's
    /// sensor set). Only [`ObserverForm::InternalModel`] uses it.
    pub road: Option<RoadForce>,
}

/// The suspension force the unsprung motion puts on the body under the nominal model,
/// `(k_s0 x3 + b_s0 x4) / m_s0`: eq (23)'s d1 is this plus the model mismatch, so an observer
/// given it has only the mismatch left to follow.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RoadForce {
    /// `(k_s0 x3 + b_s0 x4) / m_s0` [m/s^2].
    pub accel_mps2: f64,
    /// Its rate `(k_s0 x4 + b_s0 x4') / m_s0` [m/s^3] (for the lead of eq (29)'s input).
    pub rate_mps3: f64,
}

/// A controller step's result and internals (for status frames and plots).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ControlOutput {
    /// Sliding variable sigma, eq (25) [m/s].
    pub sigma: f64,
    /// Disturbance estimate d1_hat, eq (31) [m/s^2].
    pub d1_hat: f64,
    /// Equivalent control v_eq, eq (28).
    pub v_eq: f64,
    /// Disturbance-compensating control v_n, eq (29).
    pub v_n: f64,
    /// Requested control v = v_eq + v_n, eq (27) (before saturation and rate limit).
    pub v: f64,
}

/// A discrete-time control law. `compute` then `commit` once per ECU period.
pub trait Controller {
    /// Computes the requested command for this sample (does not advance internal state).
    fn compute(&mut self, input: &ControllerInput) -> ControlOutput;
    /// Advances internal state with the command actually applied over the coming period.
    fn commit(&mut self, v_applied: f64);
    /// Bumpless re-initialisation (after SAFE): internal state consistent with `input` and a
    /// zero applied command.
    fn reinit(&mut self, input: &ControllerInput);
    /// Short name for logs.
    fn name(&self) -> &'static str;
}

/// How LDO-SMC estimates the lumped disturbance d1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ObserverForm {
    /// Eqs (31)-(32) as printed: `d1_hat = p + w sigma` (velocity only).
    Paper,
    /// Eq (33) driven by the disturbance computed from the measured acceleration, eq (23).
    #[default]
    MeasuredAccel,
    /// As [`ObserverForm::MeasuredAccel`] with a second-order (type-2) tracking filter with a
    /// double pole at w: it follows a ramp in d1 without lag, so a lower w (less noise) keeps
    /// the tracking error of a higher one.
    MeasuredAccel2,
    /// Eq (23)'s measured disturbance filtered by a steady-state Kalman filter whose d1 model
    /// is an internal model of the road-induced force: an integrated random walk (drift)
    /// plus a lightly damped oscillator at the wheel-hop frequency ([`InternalModel`]).
    InternalModel,
}

/// Internal model of the disturbance d1 for [`ObserverForm::InternalModel`]:
/// `d1 = c + o`, `c'' = w_c` (integrated random walk), `o'' + 2 zeta w_h o' + w_h^2 o = w_o`,
/// measured as `d1_k = a_k - nominal_k` (eq 23) with white noise of variance `r`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InternalModel {
    /// Oscillator natural frequency w_h [rad/s] (wheel hop with the body held: sqrt(k_t/m_us)).
    pub hop_rad_s: f64,
    /// Oscillator damping ratio [-].
    pub hop_damping: f64,
    /// Oscillator driving-noise intensity [(m/s^4)^2/Hz].
    pub q_hop: f64,
    /// Drift (integrated random walk) driving-noise intensity [(m/s^4)^2/Hz].
    pub q_drift: f64,
    /// Measurement-noise variance per sample [(m/s^2)^2].
    pub r: f64,
    /// Severity schedule of `q_hop` and `q_drift` (none: fixed at the values above).
    pub schedule: Option<SeveritySchedule>,
}

/// Severity schedule of the internal model (a production option; the tables' configuration
/// leaves it off): the driving-noise intensities follow the road, so a smooth road gets a
/// narrow filter that passes little accelerometer noise into eq (29), and a rough one a wide
/// filter that follows it. The road's severity is the power of the measured d1 (eq 23) in a
/// band-pass at the wheel hop, less the part of the accelerometer's stated noise that the band
/// passes, averaged over `time_constant_s`. The oscillator of intensity `q` has variance
/// `q / (4 zeta w_h^3)`; matched to that band power, `q = 4 zeta w_h^3 P`, and both
/// intensities are scaled by `q / q_hop`. The gains for `q` between `q_min` and `q_max`
/// (log-spaced, [`SCHEDULE_LEVELS`] levels) are solved at construction and interpolated.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeveritySchedule {
    /// Lowest oscillator intensity [(m/s^4)^2/Hz] (smoothest road).
    pub q_min: f64,
    /// Highest oscillator intensity [(m/s^4)^2/Hz].
    pub q_max: f64,
    /// Averaging time constant of the band power [s].
    pub time_constant_s: f64,
}

/// Number of gain levels of a [`SeveritySchedule`] (solved once, at construction).
pub const SCHEDULE_LEVELS: usize = 16;

impl InternalModel {
    /// Measurement variance of a white accelerometer noise `density` [(m/s^2)/sqrt(Hz)] seen
    /// through a 2nd-order Butterworth band `band_hz` (noise bandwidth pi/(2 sqrt 2) f_c) and
    /// quantised in steps `step` [m/s^2].
    pub fn accel_variance(density: f64, band_hz: f64, step: f64) -> f64 {
        density * density * std::f64::consts::PI / (2.0 * std::f64::consts::SQRT_2) * band_hz
            + step * step / 12.0
    }
}

impl Default for InternalModel {
    fn default() -> Self {
        Self {
            hop_rad_s: 56.7,
            hop_damping: 0.05,
            q_hop: 1e4,
            q_drift: 1e4,
            r: Self::accel_variance(1e-3, 500.0, 1e-4),
            schedule: None,
        }
    }
}

type M4 = nalgebra::SMatrix<f64, 4, 4>;
type V4 = nalgebra::SVector<f64, 4>;

/// Steady-state Kalman filter of the internal model (state `[c, c', o, o']`).
#[derive(Debug, Clone, PartialEq)]
struct ImFilter {
    model: InternalModel,
    f: M4,
    /// The gain in use (the fixed one, or the schedule's at the current severity).
    k: V4,
    /// Output row with the lead: `d1(t_k + lead) = out . x`.
    out_lead: V4,
    x: V4,
    pending: V4,
    severity: Severity,
}

/// The severity schedule's state and its precomputed gains (see [`SeveritySchedule`]).
#[derive(Debug, Clone, Copy, PartialEq)]
struct Severity {
    on: bool,
    /// Gains at `q_levels`.
    gains: [V4; SCHEDULE_LEVELS],
    ln_q_min: f64,
    ln_q_step: f64,
    /// Band-pass at the wheel hop (unit gain there): `y = b0 (u_k - u_{k-2}) - a1 y_{k-1} - a2 y_{k-2}`.
    b0: f64,
    a1: f64,
    a2: f64,
    /// Stated accelerometer noise variance after the band-pass [(m/s^2)^2].
    noise_power: f64,
    /// `4 zeta w_h^3`: band power to oscillator intensity.
    power_to_q: f64,
    /// EWMA weight per period.
    alpha: f64,
    /// Band-pass history (u_{k-1}, u_{k-2}, y_{k-1}, y_{k-2}) and averaged power, committed.
    state: [f64; 5],
    pending: [f64; 5],
}

impl Severity {
    fn off() -> Self {
        Self {
            on: false,
            gains: [V4::zeros(); SCHEDULE_LEVELS],
            ln_q_min: 0.0,
            ln_q_step: 0.0,
            b0: 0.0,
            a1: 0.0,
            a2: 0.0,
            noise_power: 0.0,
            power_to_q: 0.0,
            alpha: 0.0,
            state: [0.0; 5],
            pending: [0.0; 5],
        }
    }

    /// Feeds one measured d1 into `pending`; returns the scheduled gain.
    fn update(&mut self, d1: f64) -> V4 {
        let [u1, u2, y1, y2, power] = self.state;
        let y = self.b0 * (d1 - u2) - self.a1 * y1 - self.a2 * y2;
        let power = power + self.alpha * (y * y - power);
        self.pending = [d1, u1, y, y1, power];
        self.gain(power)
    }

    /// The gain at averaged band power `power`, interpolated in log q between the levels.
    fn gain(&self, power: f64) -> V4 {
        let q = self.power_to_q * (power - self.noise_power).max(0.0);
        let u = if q > 0.0 {
            ((q.ln() - self.ln_q_min) / self.ln_q_step).clamp(0.0, (SCHEDULE_LEVELS - 1) as f64)
        } else {
            0.0
        };
        let i = (u as usize).min(SCHEDULE_LEVELS - 2);
        let frac = u - i as f64;
        self.gains[i] * (1.0 - frac) + self.gains[i + 1] * frac
    }

    /// The oscillator intensity the schedule uses now [(m/s^4)^2/Hz].
    fn q_now(&self) -> f64 {
        let q = self.power_to_q * (self.state[4] - self.noise_power).max(0.0);
        q.clamp(
            self.ln_q_min.exp(),
            (self.ln_q_min + self.ln_q_step * (SCHEDULE_LEVELS - 1) as f64).exp(),
        )
    }
}

/// Discrete model (F, Q_d) of the internal model at intensities `q_hop`, `q_drift`.
fn im_discrete(m: &InternalModel, q_hop: f64, q_drift: f64, dt: f64) -> (M4, M4, M4) {
    let mut a = M4::zeros();
    a[(0, 1)] = 1.0;
    a[(2, 3)] = 1.0;
    a[(3, 2)] = -m.hop_rad_s * m.hop_rad_s;
    a[(3, 3)] = -2.0 * m.hop_damping * m.hop_rad_s;
    let mut qc = M4::zeros();
    qc[(1, 1)] = q_drift;
    qc[(3, 3)] = q_hop;
    // Van Loan: exp([[-A, Qc], [0, A^T]] dt) gives F and Q_d.
    let mut vl = nalgebra::SMatrix::<f64, 8, 8>::zeros();
    vl.fixed_view_mut::<4, 4>(0, 0).copy_from(&(-a * dt));
    vl.fixed_view_mut::<4, 4>(0, 4).copy_from(&(qc * dt));
    vl.fixed_view_mut::<4, 4>(4, 4)
        .copy_from(&(a.transpose() * dt));
    let e = vl.exp();
    let f: M4 = e.fixed_view::<4, 4>(4, 4).transpose();
    let qd: M4 = f * e.fixed_view::<4, 4>(0, 4);
    (a, f, (qd + qd.transpose()) * 0.5)
}

/// Steady-state Kalman gain of `(f, qd)` with measurement `d1 = c + o` of variance `r`.
fn im_gain(f: &M4, qd: &M4, r: f64) -> V4 {
    let h = V4::new(1.0, 0.0, 1.0, 0.0);
    let mut p = *qd;
    let mut k = V4::zeros();
    for _ in 0..20_000 {
        let pp = f * p * f.transpose() + qd;
        let s = (h.transpose() * pp * h)[(0, 0)] + r;
        let k_new = pp * h / s;
        p = (M4::identity() - k_new * h.transpose()) * pp;
        p = (p + p.transpose()) * 0.5;
        let done = (k_new - k).amax() < 1e-14;
        k = k_new;
        if done {
            break;
        }
    }
    k
}

impl ImFilter {
    fn zero() -> Self {
        Self {
            model: InternalModel::default(),
            f: M4::zeros(),
            k: V4::zeros(),
            out_lead: V4::zeros(),
            x: V4::zeros(),
            pending: V4::zeros(),
            severity: Severity::off(),
        }
    }
    fn new(m: &InternalModel, dt: f64, lead: f64) -> Self {
        let (a, f, qd) = im_discrete(m, m.q_hop, m.q_drift, dt);
        let k = im_gain(&f, &qd, m.r);
        let h = V4::new(1.0, 0.0, 1.0, 0.0);
        let out_lead = ((a * lead).exp().transpose()) * h;
        let severity = match m.schedule {
            None => Severity::off(),
            Some(sch) => Self::severity(m, &sch, dt),
        };
        Self {
            model: *m,
            f,
            k,
            out_lead,
            x: V4::zeros(),
            pending: V4::zeros(),
            severity,
        }
    }

    fn severity(m: &InternalModel, sch: &SeveritySchedule, dt: f64) -> Severity {
        let ln_q_min = sch.q_min.ln();
        let ln_q_step = (sch.q_max.ln() - ln_q_min) / (SCHEDULE_LEVELS - 1) as f64;
        let drift_ratio = if m.q_hop > 0.0 {
            m.q_drift / m.q_hop
        } else {
            1.0
        };
        let mut gains = [V4::zeros(); SCHEDULE_LEVELS];
        for (i, g) in gains.iter_mut().enumerate() {
            let q = (ln_q_min + ln_q_step * i as f64).exp();
            let (_, f, qd) = im_discrete(m, q, q * drift_ratio, dt);
            *g = im_gain(&f, &qd, m.r);
        }
        // Band-pass (RBJ constant 0 dB peak gain), centre w_h, Q = 1: the wheel-hop band.
        let w0 = m.hop_rad_s * dt;
        let alpha_bp = w0.sin() / 2.0;
        let a0 = 1.0 + alpha_bp;
        let (b0, a1, a2) = (alpha_bp / a0, -2.0 * w0.cos() / a0, (1.0 - alpha_bp) / a0);
        // Noise gain: the sum of the squared impulse response.
        let (mut y1, mut y2, mut sum) = (0.0f64, 0.0f64, 0.0f64);
        for n in 0..200_000 {
            let u = match n {
                0 => 1.0,
                2 => -1.0,
                _ => 0.0,
            };
            let y = b0 * u - a1 * y1 - a2 * y2;
            sum += y * y;
            (y2, y1) = (y1, y);
        }
        Severity {
            on: true,
            gains,
            ln_q_min,
            ln_q_step,
            b0,
            a1,
            a2,
            noise_power: m.r * sum,
            power_to_q: 4.0 * m.hop_damping * m.hop_rad_s.powi(3),
            alpha: 1.0 - (-dt / sch.time_constant_s).exp(),
            state: [0.0; 5],
            pending: [0.0; 5],
        }
    }
}

/// The paper's LDO-SMC, discretised at period `dt` (see the module docs).
#[derive(Debug, Clone)]
pub struct LdoSmc {
    params: LdoSmcParams,
    form: ObserverForm,
    dt: f64,
    alpha: f64,
    substeps: u32,
    /// Observer state p of eq (32) [m/s^2] (Paper form).
    p: f64,
    /// d1_hat held by the MeasuredAccel forms [m/s^2].
    d1_hat: f64,
    /// d1 rate of the type-2 filter [m/s^3].
    d1_rate: f64,
    pending_rate: f64,
    beta: f64,
    lead: f64,
    /// Internal-model filter ([`ObserverForm::InternalModel`] only; zero otherwise). Boxed,
    /// allocated once at construction, so the other forms stay small.
    im: Box<ImFilter>,
    /// Command applied during the last interval (feeds eqs (23) and (32)).
    v_prev: f64,
    last: ControlOutput,
    /// The state (x1, x2) of the last compute (eq (32)'s input).
    last_x: [f64; 2],
}

impl LdoSmc {
    /// A controller at period `dt` [s]. Parameters must have passed [`crate::stability`].
    pub fn new(params: LdoSmcParams, form: ObserverForm, dt: f64) -> Self {
        Self {
            params,
            form,
            dt,
            alpha: match form {
                ObserverForm::MeasuredAccel2 => 1.0 - (-2.0 * params.w * dt).exp(),
                _ => 1.0 - (-params.w * dt).exp(),
            },
            substeps: 0,
            p: 0.0,
            d1_hat: 0.0,
            d1_rate: 0.0,
            pending_rate: 0.0,
            beta: {
                let z = (-params.w * dt).exp();
                (1.0 - z) * (1.0 - z)
            },
            lead: 0.0,
            im: Box::new(ImFilter::zero()),
            v_prev: 0.0,
            last: ControlOutput::default(),
            last_x: [0.0; 2],
        }
        .rebuild_im()
    }
    /// New gains S, k1 and w (on-line calibration): the observer's discrete coefficients are
    /// recomputed in place, the state is kept. The gains must have passed [`crate::stability`].
    pub fn set_gains(&mut self, s: f64, k1: f64, w: f64) {
        self.params.s = s;
        self.params.k1 = k1;
        self.params.w = w;
        self.alpha = match self.form {
            ObserverForm::MeasuredAccel2 => 1.0 - (-2.0 * w * self.dt).exp(),
            _ => 1.0 - (-w * self.dt).exp(),
        };
        let z = (-w * self.dt).exp();
        self.beta = (1.0 - z) * (1.0 - z);
    }
    fn rebuild_im(mut self) -> Self {
        if self.form == ObserverForm::InternalModel {
            self.im = Box::new(ImFilter::new(&self.im.model, self.dt, self.lead));
        }
        self
    }
    /// Internal model of d1 ([`ObserverForm::InternalModel`] only): solves its Riccati
    /// equation once, here.
    pub fn with_internal_model(mut self, m: InternalModel) -> Self {
        self.im.model = m;
        self.rebuild_im()
    }
    /// Steady-state gain of the internal-model filter from the d1 innovation to
    /// `[c, c', o, o']` (analysis and tests; with a schedule, the gain in use).
    pub fn internal_model_gain(&self) -> [f64; 4] {
        [self.im.k[0], self.im.k[1], self.im.k[2], self.im.k[3]]
    }
    /// The scheduled gains, lowest severity first (empty without a [`SeveritySchedule`]):
    /// the stability check covers each.
    pub fn internal_model_schedule(&self) -> &[nalgebra::SVector<f64, 4>] {
        if self.im.severity.on {
            &self.im.severity.gains
        } else {
            &[]
        }
    }
    /// The oscillator intensity the severity schedule uses now [(m/s^4)^2/Hz] (`None`
    /// without one).
    pub fn scheduled_q(&self) -> Option<f64> {
        self.im.severity.on.then(|| self.im.severity.q_now())
    }
    /// Uses gain `k` (stability analysis of each scheduled gain).
    pub(crate) fn set_im_gain(&mut self, k: nalgebra::SVector<f64, 4>) {
        self.im.k = k;
        self.im.severity.on = false;
    }
    /// Discretises eq (33) (MeasuredAccel form) with `n` forward-Euler sub-steps instead of
    /// the exact exponential (`n = 0`), to show the exact form is the fine-step limit.
    pub fn with_observer_substeps(mut self, n: u32) -> Self {
        self.substeps = n;
        if n > 0 && self.form == ObserverForm::MeasuredAccel {
            self.alpha = 1.0 - (1.0 - self.params.w * self.dt / n as f64).powi(n as i32);
        }
        self
    }
    /// Damping ratio `zeta` of the type-2 observer's pole pair (natural frequency w; default
    /// 1, the double pole).
    pub fn with_damping(mut self, zeta: f64) -> Self {
        if self.form == ObserverForm::MeasuredAccel2 {
            let wt = self.params.w * self.dt;
            let (sum, prod) = if zeta < 1.0 {
                let r = (-zeta * wt).exp();
                let th = wt * (1.0 - zeta * zeta).sqrt();
                (2.0 * r * th.cos(), r * r)
            } else {
                let d = (zeta * zeta - 1.0).sqrt();
                let (r1, r2) = ((-wt * (zeta - d)).exp(), (-wt * (zeta + d)).exp());
                (r1 + r2, r1 * r2)
            };
            self.alpha = 1.0 - prod;
            self.beta = 2.0 - self.alpha - sum;
        }
        self
    }
    /// Uses `d1_hat + lead * d1_rate` (type-2 form) in eq (29): `lead` [s] predicts the
    /// disturbance into the hold interval.
    pub fn with_lead(mut self, lead_s: f64) -> Self {
        self.lead = lead_s;
        self.rebuild_im()
    }
    /// The parameters.
    pub fn params(&self) -> &LdoSmcParams {
        &self.params
    }
    /// Observer state p of eq (32) (Paper form; in MeasuredAccel form `d1_hat - w sigma`).
    pub fn p(&self) -> f64 {
        match self.form {
            ObserverForm::Paper => self.p,
            _ => self.d1_hat - self.params.w * self.last.sigma,
        }
    }
    /// Observer form.
    pub fn form(&self) -> ObserverForm {
        self.form
    }
    /// Period [s].
    pub fn dt(&self) -> f64 {
        self.dt
    }
    /// Type-2 filter rate state (stability analysis).
    pub(crate) fn set_rate(&mut self, r: f64) {
        self.d1_rate = r;
    }
    /// Type-2 filter rate state [m/s^3].
    pub fn rate(&self) -> f64 {
        self.d1_rate
    }
    /// Internal-model filter state `[c, c', o, o']` (stability analysis).
    pub(crate) fn set_im_state(&mut self, x: [f64; 4]) {
        self.im.x = V4::from(x);
    }
    /// Internal-model filter state `[c, c', o, o']` after the last commit.
    pub fn im_state(&self) -> [f64; 4] {
        [self.im.x[0], self.im.x[1], self.im.x[2], self.im.x[3]]
    }
    /// Sets the internal state (stability analysis): p, d1_hat, applied command.
    pub(crate) fn set_internal(&mut self, p: f64, d1_hat: f64, v_prev: f64) {
        self.p = p;
        self.d1_hat = d1_hat;
        self.v_prev = v_prev;
    }
}

impl Controller for LdoSmc {
    fn compute(&mut self, input: &ControllerInput) -> ControlOutput {
        let pr = &self.params;
        let sigma = pr.sigma(input.x1, input.x2); // eq (25)
        let d1_hat = match self.form {
            ObserverForm::Paper => self.p + pr.w * sigma, // eq (31)
            ObserverForm::MeasuredAccel => match input.accel {
                Some(a) => {
                    // eq (23) solved for d1 with the command that produced `a`.
                    let d1 = a - pr.nominal_accel(input.x1, input.x2, self.v_prev);
                    self.d1_hat + self.alpha * (d1 - self.d1_hat) // eq (33), exact ZOH
                }
                None => self.d1_hat,
            },
            ObserverForm::MeasuredAccel2 => match input.accel {
                Some(a) => {
                    let d1 = a - pr.nominal_accel(input.x1, input.x2, self.v_prev);
                    let pred = self.d1_hat + self.dt * self.d1_rate;
                    let e = d1 - pred;
                    self.pending_rate = self.d1_rate + self.beta / self.dt * e;
                    pred + self.alpha * e
                }
                None => self.d1_hat,
            },
            ObserverForm::InternalModel => {
                // With wheel sensors the filter follows what they leave unexplained.
                let road = input.road.map_or(0.0, |r| r.accel_mps2);
                let f = &mut *self.im;
                let pred = f.f * f.x;
                f.pending = match input.accel {
                    Some(a) => {
                        let d1 = a - pr.nominal_accel(input.x1, input.x2, self.v_prev) - road;
                        if f.severity.on {
                            f.k = f.severity.update(d1);
                        }
                        pred + f.k * (d1 - pred[0] - pred[2])
                    }
                    None => pred,
                };
                road + f.pending[0] + f.pending[2]
            }
        };
        let v_eq = pr.v_eq(input.x1, input.x2); // eq (28)
        let d1_used = match self.form {
            ObserverForm::MeasuredAccel2 => d1_hat + self.lead * self.pending_rate,
            ObserverForm::InternalModel => {
                let road = input
                    .road
                    .map_or(0.0, |r| r.accel_mps2 + self.lead * r.rate_mps3);
                road + self.im.out_lead.dot(&self.im.pending)
            }
            _ => d1_hat,
        };
        let v_n = pr.v_n(d1_used); // eq (29)
        let out = ControlOutput {
            sigma,
            d1_hat,
            v_eq,
            v_n,
            v: v_eq + v_n,
        }; // eq (27)
        self.last = out;
        self.last_x = [input.x1, input.x2];
        out
    }

    fn commit(&mut self, v_applied: f64) {
        match self.form {
            ObserverForm::Paper => {
                // eq (32), forward Euler, fed the applied command.
                let [x1, x2] = self.last_x;
                self.p += self.dt * self.params.p_dot(x1, x2, self.last.d1_hat, v_applied);
            }
            ObserverForm::MeasuredAccel => self.d1_hat = self.last.d1_hat,
            ObserverForm::MeasuredAccel2 => {
                self.d1_hat = self.last.d1_hat;
                self.d1_rate = self.pending_rate;
            }
            ObserverForm::InternalModel => {
                self.d1_hat = self.last.d1_hat;
                self.im.x = self.im.pending;
                self.im.severity.state = self.im.severity.pending;
            }
        }
        self.v_prev = v_applied;
    }

    fn reinit(&mut self, input: &ControllerInput) {
        let pr = self.params;
        let sigma = pr.sigma(input.x1, input.x2);
        // Start from the disturbance the measurement implies with v = 0 (or zero without one).
        let d1 = input
            .accel
            .map_or(0.0, |a| a - pr.nominal_accel(input.x1, input.x2, 0.0));
        self.d1_hat = d1;
        self.d1_rate = 0.0;
        self.pending_rate = 0.0;
        let residual = d1 - input.road.map_or(0.0, |r| r.accel_mps2);
        self.im.x = V4::new(residual, 0.0, 0.0, 0.0);
        self.im.pending = self.im.x;
        // The band-pass restarts at this d1; the averaged severity is kept (same road).
        let sev = &mut self.im.severity;
        sev.state = [residual, residual, 0.0, 0.0, sev.state[4]];
        sev.pending = sev.state;
        self.p = d1 - pr.w * sigma;
        self.v_prev = 0.0;
        self.last = ControlOutput {
            sigma,
            d1_hat: d1,
            ..ControlOutput::default()
        };
        self.last_x = [input.x1, input.x2];
    }

    fn name(&self) -> &'static str {
        "ldo-smc"
    }
}

/// Passive suspension: v = 0 always.
#[derive(Debug, Clone, Copy, Default)]
pub struct Passive;

impl Controller for Passive {
    fn compute(&mut self, _input: &ControllerInput) -> ControlOutput {
        ControlOutput::default()
    }
    fn commit(&mut self, _v_applied: f64) {}
    fn reinit(&mut self, _input: &ControllerInput) {}
    fn name(&self) -> &'static str {
        "passive"
    }
}

/// Skyhook damper (Karnopp): a force `-c_sky x2` from an inertial damper, the classical
/// active-suspension reference; `v = -c_sky x2 / k0`.
#[derive(Debug, Clone, Copy)]
pub struct Skyhook {
    /// Skyhook damping coefficient [N s/m].
    pub c_sky: f64,
    /// Nominal actuator gain k0 [-].
    pub k0: f64,
}

impl Controller for Skyhook {
    fn compute(&mut self, input: &ControllerInput) -> ControlOutput {
        let v = -self.c_sky * input.x2 / self.k0;
        ControlOutput {
            v,
            v_eq: v,
            ..ControlOutput::default()
        }
    }
    fn commit(&mut self, _v_applied: f64) {}
    fn reinit(&mut self, _input: &ControllerInput) {}
    fn name(&self) -> &'static str {
        "skyhook"
    }
}

/// LDO-SMC in continuous time on exact states, for the ideal path (`--path ideal`).
///
/// The observer state p of eq (32) is part of the integrated state: at every RK4 stage the
/// plant calls [`LdoSmcContinuous::eval`] with `(t, x1, x2, p)` and integrates `p_dot`
/// together with its own states.
#[derive(Debug, Clone, Copy)]
pub struct LdoSmcContinuous {
    /// Parameters (w is used as printed in eqs (31)-(32)).
    pub params: LdoSmcParams,
}

/// Result of [`LdoSmcContinuous::eval`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContinuousEval {
    /// Control v, eq (27).
    pub v: f64,
    /// Observer derivative p', eq (32), with v applied unchanged.
    pub p_dot: f64,
    /// Internals at this instant.
    pub out: ControlOutput,
}

impl LdoSmcContinuous {
    /// Continuous-time law with these parameters.
    pub fn new(params: LdoSmcParams) -> Self {
        Self { params }
    }
    /// Initial observer state p(0) = 0 (d1_hat(0) = w sigma(0), as eq (31) gives at rest).
    pub fn p0(&self) -> f64 {
        0.0
    }
    /// `(v, p')` of [`LdoSmcContinuous::eval`]: the pair a plant-side integrator needs
    /// (e.g. `plant_emulator::sim::OneStateController`).
    pub fn v_and_p_dot(&self, t: f64, x1: f64, x2: f64, p: f64) -> (f64, f64) {
        let e = self.eval(t, x1, x2, p);
        (e.v, e.p_dot)
    }
    /// Control and observer derivative at time `t` [s] for exact states `x1`, `x2` and
    /// observer state `p`. The law is time-invariant; `t` is accepted for the RK4 interface.
    pub fn eval(&self, _t: f64, x1: f64, x2: f64, p: f64) -> ContinuousEval {
        let pr = &self.params;
        let sigma = pr.sigma(x1, x2);
        let d1_hat = p + pr.w * sigma;
        let v_eq = pr.v_eq(x1, x2);
        let v_n = pr.v_n(d1_hat);
        let v = v_eq + v_n;
        ContinuousEval {
            v,
            p_dot: pr.p_dot(x1, x2, d1_hat, v),
            out: ControlOutput {
                sigma,
                d1_hat,
                v_eq,
                v_n,
                v,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn retuned_gains_give_the_same_commands_as_a_controller_built_with_them() {
        for form in [
            ObserverForm::Paper,
            ObserverForm::MeasuredAccel,
            ObserverForm::MeasuredAccel2,
        ] {
            let p = LdoSmcParams {
                w: 230.0,
                ..LdoSmcParams::car()
            };
            let tuned = LdoSmcParams {
                s: 4.0,
                k1: 30.0,
                w: 400.0,
                ..p
            };
            let mut built = LdoSmc::new(tuned, form, 1e-3);
            let mut retuned = LdoSmc::new(p, form, 1e-3);
            retuned.set_gains(4.0, 30.0, 400.0);
            for k in 0..200 {
                let t = k as f64 * 1e-3;
                let input = ControllerInput {
                    x1: 0.01 * (9.0 * t).sin(),
                    x2: 0.09 * (9.0 * t).cos(),
                    accel: Some(-0.8 * (9.0 * t).sin()),
                    road: None,
                };
                let (a, b) = (built.compute(&input), retuned.compute(&input));
                assert_eq!(a, b, "{form:?} at step {k}");
                built.commit(a.v);
                retuned.commit(b.v);
            }
        }
    }

    /// Nominal plant (eq 23) with a constant disturbance, integrated finely, exact states fed to
    /// the continuous law: d1_hat -> d1 with time constant 1/w, sigma follows eq (30).
    #[test]
    fn continuous_observer_converges_with_time_constant_one_over_w() {
        let pr = LdoSmcParams {
            w: 50.0,
            ..LdoSmcParams::car()
        };
        let law = LdoSmcContinuous::new(pr);
        let d1 = 0.3; // m/s^2
        let (mut x1, mut x2, mut p) = (0.0f64, 0.0f64, 0.0f64);
        let h = 1e-5;
        let mut sigma_pred = 0.0; // integrates eq (30) with d1_tilde from the simulation
        let t_end = 1.0 / pr.w; // one time constant
        let n = (t_end / h).round() as usize;
        for _ in 0..n {
            let e = law.eval(0.0, x1, x2, p);
            let d_tilde = d1 - e.out.d1_hat;
            let a = pr.nominal_accel(x1, x2, e.v) + d1;
            sigma_pred += h * (-pr.k1 * sigma_pred + d_tilde);
            x1 += h * x2;
            x2 += h * a;
            p += h * e.p_dot;
        }
        let e = law.eval(0.0, x1, x2, p);
        // eq (34) with d1' = 0: d1_tilde(t) = d1 exp(-w t) -> after 1/w: d1 (1 - 1/e).
        let expect = d1 * (1.0 - (-1.0f64).exp());
        assert!(
            (e.out.d1_hat - expect).abs() < 1e-3 * d1,
            "{} vs {}",
            e.out.d1_hat,
            expect
        );
        assert!(
            (e.out.sigma - sigma_pred).abs() < 1e-6,
            "{} vs {}",
            e.out.sigma,
            sigma_pred
        );
        // And analytically: sigma(t) = d1/(w - k1) (exp(-k1 t) - exp(-w t)).
        let t = n as f64 * h;
        let s_an = d1 / (pr.w - pr.k1) * ((-pr.k1 * t).exp() - (-pr.w * t).exp());
        assert!(
            (e.out.sigma - s_an).abs() < 1e-3 * s_an.abs(),
            "{} vs {}",
            e.out.sigma,
            s_an
        );
    }

    fn run_discrete(form: ObserverForm, w: f64, dt: f64, d1: f64, t_end: f64) -> (f64, f64) {
        let pr = LdoSmcParams {
            w,
            ..LdoSmcParams::car()
        };
        let mut c = LdoSmc::new(pr, form, dt);
        let (mut x1, mut x2) = (0.0f64, 0.0f64);
        let sub = 100;
        let h = dt / sub as f64;
        let mut v_prev = 0.0;
        let mut out = ControlOutput::default();
        for _ in 0..(t_end / dt).round() as usize {
            let a = pr.nominal_accel(x1, x2, v_prev) + d1;
            out = c.compute(&ControllerInput {
                x1,
                x2,
                accel: Some(a),
                road: None,
            });
            c.commit(out.v);
            v_prev = out.v;
            for _ in 0..sub {
                let a = pr.nominal_accel(x1, x2, out.v) + d1;
                x1 += h * x2;
                x2 += h * a;
            }
        }
        (out.d1_hat, out.sigma)
    }

    #[test]
    fn discrete_forms_estimate_a_constant_disturbance() {
        for form in [ObserverForm::Paper, ObserverForm::MeasuredAccel] {
            let (d1_hat, sigma) = run_discrete(form, 900.0, 1e-3, 0.5, 2.0);
            assert!((d1_hat - 0.5).abs() < 1e-6, "{form:?}: {d1_hat}");
            assert!(sigma.abs() < 1e-6, "{form:?}: {sigma}");
        }
    }

    #[test]
    fn paper_form_with_w_as_printed_diverges_at_1ms() {
        let (d1_hat, _) = run_discrete(ObserverForm::Paper, 315_000.0, 1e-3, 0.5, 0.02);
        assert!(!d1_hat.is_finite() || d1_hat.abs() > 1e6, "{d1_hat}");
    }

    #[test]
    fn exact_observer_discretisation_is_the_fine_substep_limit() {
        let pr = LdoSmcParams::car();
        let exact = LdoSmc::new(pr, ObserverForm::MeasuredAccel, 1e-3).alpha;
        let fine = LdoSmc::new(pr, ObserverForm::MeasuredAccel, 1e-3)
            .with_observer_substeps(1000)
            .alpha;
        assert!((exact - fine).abs() < 1e-3 * exact);
    }

    #[test]
    fn equation_pieces_match_the_paper() {
        let pr = LdoSmcParams::car();
        let (x1, x2, d1_hat) = (0.01, -0.02, 0.1);
        let sigma = 2.0 * x1 + x2;
        let v_eq = -350.0 * (2.0 * x2 + 20.0 * sigma - (13500.0 * x1 + 1250.0 * x2) / 350.0);
        assert!((pr.v_eq(x1, x2) - v_eq).abs() < 1e-12);
        assert!((pr.v_n(d1_hat) + 35.0).abs() < 1e-12);
        let mut c = LdoSmc::new(pr, ObserverForm::Paper, 1e-3);
        let out = c.compute(&ControllerInput {
            x1,
            x2,
            accel: None,
            road: None,
        });
        assert!((out.d1_hat - 900.0 * sigma).abs() < 1e-12); // p = 0
        assert!((out.v - (out.v_eq + out.v_n)).abs() < 1e-12);
    }

    /// Runs `c` against the nominal plant (eq 23) with disturbance `d1(t)` and exact,
    /// noise-free states; returns the RMS of `d1 - d1_hat` over the last `t_rms` seconds.
    fn estimation_error(mut c: LdoSmc, d1: impl Fn(f64) -> f64, t_end: f64, t_rms: f64) -> f64 {
        let pr = *c.params();
        let dt = c.dt();
        let (mut x1, mut x2, mut v_prev, mut t) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        let sub = 20;
        let h = dt / sub as f64;
        let (mut e2, mut n) = (0.0, 0);
        for _ in 0..(t_end / dt).round() as usize {
            let a = pr.nominal_accel(x1, x2, v_prev) + d1(t);
            let out = c.compute(&ControllerInput {
                x1,
                x2,
                accel: Some(a),
                road: None,
            });
            if t >= t_end - t_rms {
                e2 += (d1(t) - out.d1_hat).powi(2);
                n += 1;
            }
            c.commit(out.v);
            v_prev = out.v;
            for _ in 0..sub {
                let a = pr.nominal_accel(x1, x2, out.v) + d1(t);
                x1 += h * x2;
                x2 += h * a;
                t += h;
            }
        }
        (e2 / n as f64).sqrt()
    }

    fn internal_model(pr: LdoSmcParams) -> LdoSmc {
        LdoSmc::new(pr, ObserverForm::InternalModel, 1e-3).with_internal_model(InternalModel {
            hop_rad_s: 56.7,
            hop_damping: 0.03,
            q_hop: 200.0,
            q_drift: 200.0,
            r: InternalModel::accel_variance(1e-3, 500.0, 1e-4),
            schedule: None,
        })
    }

    fn scheduled(pr: LdoSmcParams) -> LdoSmc {
        let mut m = internal_model(pr).im.model;
        m.schedule = Some(SeveritySchedule {
            q_min: 1.0,
            q_max: 400.0,
            time_constant_s: 1.0,
        });
        internal_model(pr).with_internal_model(m)
    }

    /// Measured d1 = `d1(t)` plus white noise of the stated variance, on a held body.
    fn scheduled_q_after(d1: impl Fn(f64) -> f64, seconds: f64) -> f64 {
        let mut c = scheduled(LdoSmcParams::car());
        let sd = InternalModel::accel_variance(1e-3, 500.0, 1e-4).sqrt();
        let mut rng = 0x2545_f491_4f6c_dd1du64;
        for k in 0..(seconds * 1e3) as usize {
            // Sum of 12 uniforms - 6: unit variance, near Gaussian.
            let mut g = -6.0;
            for _ in 0..12 {
                rng ^= rng << 13;
                rng ^= rng >> 7;
                rng ^= rng << 17;
                g += (rng >> 11) as f64 / (1u64 << 53) as f64;
            }
            let out = c.compute(&ControllerInput {
                x1: 0.0,
                x2: 0.0,
                accel: Some(d1(k as f64 * 1e-3) + sd * g),
                road: None,
            });
            assert!(out.v.is_finite());
            c.commit(0.0);
        }
        c.scheduled_q().expect("scheduled")
    }

    #[test]
    fn severity_schedule_narrows_on_sensor_noise_alone_and_widens_on_a_wheel_hop() {
        let quiet = scheduled_q_after(|_| 0.0, 5.0);
        // 0.1 m/s^2 at the wheel hop: band power 5e-3, q = 4 zeta w^3 P = 109.
        let rough = scheduled_q_after(|t| 0.1 * (56.7 * t).sin(), 5.0);
        println!("scheduled q: noise alone {quiet:.2}, wheel hop {rough:.1}");
        assert!(quiet < 3.0, "{quiet}");
        assert!(rough > 60.0 && rough < 200.0, "{rough}");
        assert!(
            scheduled(LdoSmcParams::car())
                .internal_model_schedule()
                .len()
                == SCHEDULE_LEVELS
        );
        assert!(internal_model(LdoSmcParams::car()).scheduled_q().is_none());
    }

    #[test]
    fn every_scheduled_gain_is_checked_for_stability() {
        let c = scheduled(LdoSmcParams::car());
        let gains = c.internal_model_schedule();
        // The schedule spans narrow to wide: the innovation weight on d1 rises with q.
        let weight = |k: &nalgebra::SVector<f64, 4>| k[0] + k[2];
        assert!(weight(&gains[0]) < weight(&gains[SCHEDULE_LEVELS - 1]));
        let report = crate::stability::check_controller(&c, (0.5, 2.0));
        assert!(report.spectral_radius < 1.0, "{report:?}");
    }

    #[test]
    fn accel_variance_is_density_squared_times_butterworth_noise_bandwidth() {
        // 2nd-order Butterworth: noise bandwidth pi/(2 sqrt 2) f_c = 555.4 Hz at 500 Hz.
        let r = InternalModel::accel_variance(1e-3, 500.0, 1e-4);
        assert!(
            (r - (1e-6 * 555.360_367_3 + 1e-8 / 12.0)).abs() < 1e-12,
            "{r}"
        );
    }

    #[test]
    fn internal_model_tracks_constants_and_ramps_without_steady_error() {
        let pr = LdoSmcParams::car();
        let e = estimation_error(internal_model(pr), |_| 0.5, 3.0, 0.5);
        assert!(e < 1e-6, "constant: {e}");
        // The drift is an integrated random walk: a ramp is followed with no steady error.
        let e = estimation_error(internal_model(pr), |t| 0.2 * t, 4.0, 0.5);
        assert!(e < 1e-4, "ramp: {e}");
    }

    #[test]
    fn internal_model_follows_the_wheel_hop_where_the_type_2_filter_lags() {
        let pr = LdoSmcParams {
            w: 230.0,
            ..LdoSmcParams::car()
        };
        let hop = |t: f64| 0.1 * (56.7 * t).sin();
        let type2 = LdoSmc::new(pr, ObserverForm::MeasuredAccel2, 1e-3).with_damping(0.4);
        let e_type2 = estimation_error(type2, hop, 4.0, 1.0);
        let e_im = estimation_error(internal_model(pr), hop, 4.0, 1.0);
        println!("wheel-hop tracking error RMS: type-2 {e_type2:.2e}, internal model {e_im:.2e}");
        assert!(e_im < 0.2 * e_type2, "{e_im} vs {e_type2}");
    }

    #[test]
    fn internal_model_gain_is_the_steady_state_kalman_gain() {
        let c = internal_model(LdoSmcParams::car());
        let k = c.internal_model_gain();
        assert!(k.iter().all(|g| g.is_finite()), "{k:?}");
        // Innovation weight on d1 = c + o strictly between 0 (ignore data) and 1 (raw data).
        let w = k[0] + k[2];
        assert!(w > 0.0 && w < 1.0, "{k:?}");
        // The same gain from a model twice as noisy is smaller (the filter trusts data less).
        let noisy = LdoSmc::new(LdoSmcParams::car(), ObserverForm::InternalModel, 1e-3)
            .with_internal_model(InternalModel {
                r: 2.0 * InternalModel::accel_variance(1e-3, 500.0, 1e-4),
                q_hop: 200.0,
                q_drift: 200.0,
                hop_damping: 0.03,
                hop_rad_s: 56.7,
                schedule: None,
            })
            .internal_model_gain();
        assert!(noisy[0] + noisy[2] < w, "{noisy:?} vs {k:?}");
    }

    #[test]
    fn reinit_is_bumpless() {
        let pr = LdoSmcParams::car();
        let mut c = LdoSmc::new(pr, ObserverForm::Paper, 1e-3);
        let input = ControllerInput {
            x1: 0.01,
            x2: 0.0,
            accel: Some(-13500.0 * 0.01 / 350.0),
            road: None,
        };
        c.reinit(&input);
        let out = c.compute(&input);
        assert!(out.d1_hat.abs() < 1e-12);
    }
}
