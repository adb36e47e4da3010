//! The ECU's computation for one sample: estimate, control, protect (saturation and rate
//! limit), then feed the applied command back to the controller (eq 32) and the estimator.
//! Static dispatch over enums: no heap, no virtual call per cycle.

use crate::compensation::{DeadZoneInverse, JumpAdaptation};
use crate::controller::{
    ControlOutput, Controller, ControllerInput, LdoSmc, LdoSmcParams, ObserverForm, Passive,
    Skyhook,
};
use crate::estimator::{
    Differentiator, Estimator, Kalman, KalmanModel, KinematicKalman, Measurement, WheelEstimator,
    WheelMeasurement,
};

/// Any of the ECU's control laws.
#[derive(Debug, Clone)]
pub enum AnyController {
    /// LDO-SMC, eqs (25)-(32).
    LdoSmc(LdoSmc),
    /// v = 0.
    Passive(Passive),
    /// Skyhook damper.
    Skyhook(Skyhook),
}

macro_rules! dispatch {
    ($s:expr, $c:ident => $e:expr) => {
        match $s {
            AnyController::LdoSmc($c) => $e,
            AnyController::Passive($c) => $e,
            AnyController::Skyhook($c) => $e,
        }
    };
}

impl Controller for AnyController {
    fn compute(&mut self, input: &ControllerInput) -> ControlOutput {
        dispatch!(self, c => c.compute(input))
    }
    fn commit(&mut self, v_applied: f64) {
        dispatch!(self, c => c.commit(v_applied))
    }
    fn reinit(&mut self, input: &ControllerInput) {
        dispatch!(self, c => c.reinit(input))
    }
    fn name(&self) -> &'static str {
        dispatch!(self, c => c.name())
    }
}

/// Any of the ECU's estimators.
#[derive(Debug, Clone)]
pub enum AnyEstimator {
    /// Steady-state Kalman filter fusing encoder and accelerometer.
    Kalman(Box<Kalman>),
    /// Paper's position-only filtered differentiator.
    Differentiator(Differentiator),
    /// Kinematic Kalman filter, accelerometer as input.
    Kinematic(KinematicKalman),
}

impl Estimator for AnyEstimator {
    fn update(&mut self, y: &Measurement, v_applied: f64) -> ControllerInput {
        match self {
            Self::Kalman(k) => k.update(y, v_applied),
            Self::Differentiator(d) => d.update(y, v_applied),
            Self::Kinematic(k) => k.update(y, v_applied),
        }
    }
    fn predict(&mut self, v_applied: f64) {
        match self {
            Self::Kalman(k) => k.predict(v_applied),
            Self::Differentiator(d) => d.predict(v_applied),
            Self::Kinematic(k) => k.predict(v_applied),
        }
    }
    fn reinit(&mut self, y: &Measurement) -> ControllerInput {
        match self {
            Self::Kalman(k) => k.reinit(y),
            Self::Differentiator(d) => d.reinit(y),
            Self::Kinematic(k) => k.reinit(y),
        }
    }
    fn innovation(&self) -> crate::estimator::Innovation {
        match self {
            Self::Kalman(k) => k.innovation(),
            Self::Differentiator(d) => d.innovation(),
            Self::Kinematic(k) => k.innovation(),
        }
    }
    fn name(&self) -> &'static str {
        match self {
            Self::Kalman(k) => k.name(),
            Self::Differentiator(d) => d.name(),
            Self::Kinematic(k) => k.name(),
        }
    }
}

/// Saturation and rate limit of the command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// |v| <= v_max.
    pub v_max: f64,
    /// |dv/dt| <= rate_max [1/s] (per second; per cycle it is rate_max * T).
    pub rate_max: f64,
}

/// What protection (and the optional actuator compensation) did to a command.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Protected {
    /// The command to apply (sent in the command frame): after the actuator compensation
    /// when one is configured.
    pub v: f64,
    /// The applied command as eq (23)/(32) and the estimator see it, in the law's units: the
    /// limited law command, or with a compensation the force its model says `v` gives
    /// ([`DeadZoneInverse::modelled_force`]). Equal to `v` without compensation.
    pub v_effective: f64,
    /// Saturation was active.
    pub saturated: bool,
    /// Rate limit was active.
    pub rate_limited: bool,
}

impl Limits {
    /// Applies rate limit (relative to `v_prev`, over `dt`) then saturation.
    #[inline]
    pub fn apply(&self, v: f64, v_prev: f64, dt: f64) -> Protected {
        let dv = self.rate_max * dt;
        let r = v.clamp(v_prev - dv, v_prev + dv);
        let s = r.clamp(-self.v_max, self.v_max);
        Protected {
            v: s,
            v_effective: s,
            saturated: s != r,
            rate_limited: r != v,
        }
    }
}

/// Result of one core step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CoreOutput {
    /// Estimator output.
    pub estimate: ControllerInput,
    /// Controller internals (v is the requested command).
    pub control: ControlOutput,
    /// Applied command and protection flags.
    pub applied: Protected,
}

/// Estimator + controller + limits at a fixed period.
#[derive(Debug, Clone)]
pub struct EcuCore {
    /// The estimator.
    pub estimator: AnyEstimator,
    /// The controller.
    pub controller: AnyController,
    /// Command limits.
    pub limits: Limits,
    /// ECU period [s].
    pub dt: f64,
    /// Actuator pre-compensation after the limits (None: the command goes out as computed).
    pub compensation: Option<DeadZoneInverse>,
    /// Optional on-line correction of the compensation's bounds (None: fixed).
    pub adaptation: Option<JumpAdaptation>,
    nominal: Option<LdoSmcParams>,
    /// Wheel sensors (the `sensors` study; the DBC carries none): their estimator and the
    /// sample for the next step.
    wheel: Option<WheelEstimator>,
    wheel_sample: Option<WheelMeasurement>,
    v_eff: f64,
    v_sent: f64,
}

impl EcuCore {
    /// A core from its parts.
    pub fn new(
        estimator: AnyEstimator,
        controller: AnyController,
        limits: Limits,
        dt: f64,
    ) -> Self {
        Self {
            estimator,
            controller,
            limits,
            dt,
            compensation: None,
            adaptation: None,
            nominal: None,
            wheel: None,
            wheel_sample: None,
            v_eff: 0.0,
            v_sent: 0.0,
        }
    }

    /// Fits wheel sensors: each [`EcuCore::step`] hands the controller the road force
    /// ([`crate::controller::RoadForce`]) of the sample given by [`EcuCore::set_wheel_sample`]
    /// before it. Only the internal-model observer uses it
    /// ([`crate::controller::ObserverForm::InternalModel`]); the other laws ignore it.
    pub fn fit_wheel(&mut self, w: Option<WheelEstimator>) {
        self.wheel = w;
        self.wheel_sample = None;
    }

    /// The wheel sensors' sample for the next step (ignored without a wheel estimator).
    pub fn set_wheel_sample(&mut self, w: WheelMeasurement) {
        self.wheel_sample = Some(w);
    }

    /// The same core with a dead-zone inverse applied after the limits (see
    /// [`crate::compensation`]).
    pub fn with_compensation(mut self, c: Option<DeadZoneInverse>) -> Self {
        self.compensation = c;
        self
    }

    /// The same core correcting its compensation's bounds on line ([`JumpAdaptation`]) with
    /// the law's nominal model `nominal` (eq 23). Without a compensation it does nothing.
    pub fn with_adaptation(mut self, a: Option<JumpAdaptation>, nominal: LdoSmcParams) -> Self {
        self.adaptation = a;
        self.nominal = Some(nominal);
        self
    }

    /// The command sent for the last period (after the compensation, if any).
    pub fn v_applied(&self) -> f64 {
        self.v_sent
    }

    /// The last applied command as eq (32) and the estimator see it (law units).
    pub fn v_effective(&self) -> f64 {
        self.v_eff
    }

    /// Compensation of a limited law command: (sent command, its modelled effect).
    #[inline]
    fn compensate(&self, comp: Option<DeadZoneInverse>, p: Protected) -> Protected {
        match comp {
            None => p,
            Some(c) => {
                let u_raw = c.invert(p.v);
                let u = u_raw.clamp(-self.limits.v_max, self.limits.v_max);
                Protected {
                    v: u,
                    v_effective: c.modelled_force(u),
                    saturated: p.saturated || u != u_raw,
                    rate_limited: p.rate_limited,
                }
            }
        }
    }

    /// One sample: estimate, compute, protect, commit. With `active == false` (INIT, SAFE)
    /// the estimator and observer keep tracking with the applied command 0, so re-activation
    /// is bumpless. Returns `None` if anything computed is non-finite (nothing is committed).
    #[inline]
    pub fn step(&mut self, y: &Measurement, active: bool) -> Option<CoreOutput> {
        let mut estimate = self.estimator.update(y, self.v_eff);
        if let Some(we) = self.wheel.as_mut() {
            let w = self.wheel_sample.take().unwrap_or_default();
            estimate.road = we.update(&w, y.position_m);
        }
        let control = self.controller.compute(&estimate);
        // The adaptation steps on a copy, committed with the rest (copied only when it runs:
        // it carries two sample windows).
        let mut adapted = None;
        let comp = match (
            self.compensation,
            self.adaptation.as_ref(),
            self.nominal,
            estimate.accel,
        ) {
            (Some(c), Some(a), Some(p), Some(acc)) if active => {
                let mut a = *a;
                let d1 = acc - p.nominal_accel(estimate.x1, estimate.x2, self.v_eff);
                let comp = a.push(&c, self.v_eff, d1);
                adapted = Some(a);
                Some(comp)
            }
            (c, ..) => c,
        };
        let applied = if active {
            self.compensate(comp, self.limits.apply(control.v, self.v_eff, self.dt))
        } else {
            Protected::default()
        };
        let finite = estimate.x1.is_finite()
            && estimate.x2.is_finite()
            && estimate.accel.is_none_or(f64::is_finite)
            && estimate
                .road
                .is_none_or(|r| r.accel_mps2.is_finite() && r.rate_mps3.is_finite())
            && control.v.is_finite()
            && control.d1_hat.is_finite()
            && control.sigma.is_finite()
            && applied.v.is_finite()
            && applied.v_effective.is_finite();
        if !finite {
            return None;
        }
        self.controller.commit(applied.v_effective);
        self.compensation = comp;
        if adapted.is_some() {
            self.adaptation = adapted;
        }
        self.v_eff = applied.v_effective;
        self.v_sent = applied.v;
        Some(CoreOutput {
            estimate,
            control,
            applied,
        })
    }

    /// A missed sample (DEGRADED): the last applied command is held for another period and
    /// the estimator extrapolates its state with it (time update only).
    pub fn hold(&mut self) -> f64 {
        self.estimator.predict(self.v_eff);
        if let Some(we) = self.wheel.as_mut() {
            we.predict();
        }
        self.v_sent
    }

    /// Forces the sent command (SAFE: 0) so eq (32) and the estimator see what happened
    /// (through the compensation's model when one is configured).
    pub fn set_applied(&mut self, v: f64) {
        self.v_sent = v;
        self.v_eff = match self.compensation {
            Some(c) => c.modelled_force(v),
            None => v,
        };
    }

    /// Bumpless re-initialisation on a fresh sample, command 0 applied.
    pub fn reinit(&mut self, y: &Measurement) {
        let mut est = self.estimator.reinit(y);
        if let Some(we) = self.wheel.as_mut() {
            est.road = we.reinit(self.wheel_sample.as_ref(), y.position_m);
        }
        self.controller.reinit(&est);
        self.v_eff = 0.0;
        self.v_sent = 0.0;
    }
}

/// Convenience constructor for studies and tests: LDO-SMC with a Kalman estimator.
pub fn ldo_smc_kalman(
    params: LdoSmcParams,
    form: ObserverForm,
    model: &KalmanModel,
    limits: Limits,
    dt: f64,
) -> EcuCore {
    EcuCore::new(
        AnyEstimator::Kalman(Box::new(Kalman::new(&params, model, dt))),
        AnyController::LdoSmc(LdoSmc::new(params, form, dt)),
        limits,
        dt,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{CompensationKind, EcuConfig};

    fn cores() -> (EcuCore, EcuCore) {
        let cfg = EcuConfig::rig();
        let on = cfg.with_compensation_kind(CompensationKind::DeadZoneInverse);
        (cfg.build_core(), on.build_core())
    }

    #[test]
    fn the_inverse_goes_out_and_its_modelled_force_goes_to_eq_32() {
        let (mut off, mut on) = cores();
        for k in 0..200 {
            let t = f64::from(k) * 1e-3;
            let y = Measurement {
                position_m: 0.01 * (20.0 * t).sin(),
                accel_mps2: -4.0 * (20.0 * t).sin(),
            };
            let a = off.step(&y, true).unwrap();
            let b = on.step(&y, true).unwrap();
            let inv = on.compensation.unwrap(); // the (adapted) inverse this step used
            assert_eq!(
                a.applied.v, a.applied.v_effective,
                "no compensation: unchanged"
            );
            assert_eq!(b.applied.v, inv.invert(b.control.v.clamp(-50.0, 50.0)));
            assert_eq!(b.applied.v_effective, inv.modelled_force(b.applied.v));
            assert_eq!(on.v_applied(), b.applied.v);
            assert_eq!(on.v_effective(), b.applied.v_effective);
        }
        // A held cycle repeats the sent command; SAFE sends 0, which the model says is 0 N.
        let u = on.v_applied();
        assert_eq!(on.hold(), u);
        on.set_applied(0.0);
        assert_eq!((on.v_applied(), on.v_effective()), (0.0, 0.0));
        on.set_applied(4.0);
        let inv = on.compensation.unwrap();
        assert_eq!(on.v_effective(), inv.modelled_force(4.0));
        assert!((on.v_effective() - 1.8 * (4.0 - inv.b_r())).abs() < 1e-12);
    }

    #[test]
    fn nan_never_enters_the_compensated_core() {
        let (_, mut on) = cores();
        let y = Measurement {
            position_m: 0.0,
            accel_mps2: 0.0,
        };
        for _ in 0..10 {
            on.step(&y, true).unwrap();
        }
        let (u, e) = (on.v_applied(), on.v_effective());
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let yb = Measurement {
                position_m: bad,
                accel_mps2: bad,
            };
            assert!(on.step(&yb, true).is_none());
            assert_eq!(
                (on.v_applied(), on.v_effective()),
                (u, e),
                "nothing committed"
            );
        }
        // Huge but finite states: the command stays finite and inside the limit.
        let yh = Measurement {
            position_m: 1e300,
            accel_mps2: -1e300,
        };
        if let Some(o) = on.step(&yh, true) {
            assert!(o.applied.v.is_finite() && o.applied.v.abs() <= 50.0);
            assert!(o.applied.v_effective.is_finite());
        }
        assert!(on.v_applied().is_finite() && on.v_effective().is_finite());
    }
}
