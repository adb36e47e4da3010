//! The ECU's computation for one sample: estimate, control, protect (saturation and rate
//! limit), then feed the applied command back to the controller (eq 32) and the estimator.
//! Static dispatch over enums: no heap, no virtual call per cycle.

use crate::controller::{
    ControlOutput, Controller, ControllerInput, LdoSmc, LdoSmcParams, ObserverForm, Passive,
    Skyhook,
};
use crate::estimator::{
    Differentiator, Estimator, Kalman, KalmanModel, KinematicKalman, Measurement,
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

/// What protection did to a command.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Protected {
    /// The command to apply.
    pub v: f64,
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
    v_applied: f64,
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
            v_applied: 0.0,
        }
    }

    /// The command applied during the last period.
    pub fn v_applied(&self) -> f64 {
        self.v_applied
    }

    /// One sample: estimate, compute, protect, commit. With `active == false` (INIT, SAFE)
    /// the estimator and observer keep tracking with the applied command 0, so re-activation
    /// is bumpless. Returns `None` if anything computed is non-finite (nothing is committed).
    #[inline]
    pub fn step(&mut self, y: &Measurement, active: bool) -> Option<CoreOutput> {
        let estimate = self.estimator.update(y, self.v_applied);
        let control = self.controller.compute(&estimate);
        let applied = if active {
            self.limits.apply(control.v, self.v_applied, self.dt)
        } else {
            Protected::default()
        };
        let finite = estimate.x1.is_finite()
            && estimate.x2.is_finite()
            && estimate.accel.is_none_or(f64::is_finite)
            && control.v.is_finite()
            && control.d1_hat.is_finite()
            && control.sigma.is_finite()
            && applied.v.is_finite();
        if !finite {
            return None;
        }
        self.controller.commit(applied.v);
        self.v_applied = applied.v;
        Some(CoreOutput {
            estimate,
            control,
            applied,
        })
    }

    /// A missed sample (DEGRADED): the last applied command is held for another period and
    /// the estimator extrapolates its state with it (time update only).
    pub fn hold(&mut self) -> f64 {
        self.estimator.predict(self.v_applied);
        self.v_applied
    }

    /// Forces the applied command (SAFE: 0) so eq (32) and the estimator see what happened.
    pub fn set_applied(&mut self, v: f64) {
        self.v_applied = v;
    }

    /// Bumpless re-initialisation on a fresh sample, command 0 applied.
    pub fn reinit(&mut self, y: &Measurement) {
        let est = self.estimator.reinit(y);
        self.controller.reinit(&est);
        self.v_applied = 0.0;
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
