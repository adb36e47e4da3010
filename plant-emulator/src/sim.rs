//! The quarter car, eqs (1)-(10), integrated with fixed-step RK4 inside each bus cycle.
//!
//! Two ways to drive it:
//! * [`QuarterCarSim::step`]: sampled-data path. The command v is zero-order held over the
//!   cycle (what a 1 kHz ECU on CAN does).
//! * [`QuarterCarSim::step_with_controller`]: the continuous-time "ideal path". The controller
//!   (with its own states, integrated jointly) is evaluated on the exact states at every RK4
//!   stage: no sampling, no quantisation, no delay.

use crate::actuator::{Actuator, ActuatorModel};
use crate::metrics::{MetricSample, RideMetrics};
use crate::params::{DamperForm, LiftOff, QuarterCarParams};
use crate::road::{Road, RoadSample};
use crate::sensors::{SensorConfig, SensorError, SensorModel, SensorReading};
use nalgebra::{SVector, Vector4};
use serde::Serialize;
use thiserror::Error;

/// Plant state `x = [x1, x2, x3, x4]` of eqs (1)-(4): sprung displacement \[m\] and velocity
/// \[m/s\], unsprung displacement \[m\] and velocity \[m/s\], deviations from static equilibrium,
/// positive up.
pub type State = Vector4<f64>;

/// Suspension and tyre forces at one instant \[N\].
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Forces {
    /// Spring force f_s, eq (5).
    pub spring_n: f64,
    /// Damper force f_d, eq (6).
    pub damper_n: f64,
    /// Tyre force f_t about the static load, eqs (7)-(10) (lift-off applied).
    pub tyre_n: f64,
    /// The tyre is off the road (eq (10)'s condition).
    pub tyre_lifted: bool,
}

/// Spring (5), damper (6) and tyre (7)-(10) forces.
#[inline]
pub fn forces(p: &QuarterCarParams, x: &State, road: RoadSample) -> Forces {
    let defl = x[0] - x[2];
    let rel_v = x[1] - x[3];
    let spring_n = p.k_sl_n_per_m * defl + p.k_snl_n_per_m3 * defl * defl * defl; // eq (5)
    let quad = match p.damper_form {
        DamperForm::Printed => rel_v * rel_v, // eq (6) as printed
        DamperForm::SignPreserving => rel_v * rel_v.abs(),
    };
    let damper_n = p.b_sl_n_s_per_m * rel_v + p.b_snl_n_s2_per_m2 * quad;
    // eqs (8), (9)
    let f_t = p.k_t_n_per_m * (x[2] - road.z_m) + p.b_t_n_s_per_m * (x[3] - road.dz_mps);
    let load = p.static_tyre_load_n();
    let lifted = f_t >= load; // eq (10)'s condition
    let tyre_n = if lifted {
        match p.lift_off {
            LiftOff::Physical => load, // zero contact force: the tyre cannot pull
            LiftOff::AsPrinted => 0.0,
        }
    } else {
        f_t
    };
    Forces {
        spring_n,
        damper_n,
        tyre_n,
        tyre_lifted: lifted,
    }
}

/// dx/dt of eqs (1)-(4) for actuator force `n_force` \[N\]; also returns the forces.
#[inline]
pub fn derivative(
    p: &QuarterCarParams,
    x: &State,
    road: RoadSample,
    n_force: f64,
) -> (State, Forces) {
    let f = forces(p, x, road);
    let a_s = (-f.spring_n - f.damper_n + n_force) / p.m_s_kg; // eq (2)
    let a_us = (f.spring_n + f.damper_n - f.tyre_n - n_force) / p.m_us_kg; // eq (4)
    (Vector4::new(x[1], a_s, x[3], a_us), f)
}

/// A continuous-time controller for the ideal path, with `NC` states of its own (e.g. the
/// observer's p of eq (32)) that the plant's RK4 integrates jointly with the plant.
/// `output` and `derivative` must be pure functions of their arguments.
pub trait ContinuousController<const NC: usize> {
    /// Control input v at time `t_s` for plant state `x` and controller state `z`.
    fn output(&mut self, t_s: f64, x: &State, z: &SVector<f64, NC>) -> f64;
    /// dz/dt given the control input `v` it produced.
    fn derivative(&mut self, t_s: f64, x: &State, z: &SVector<f64, NC>, v: f64)
        -> SVector<f64, NC>;
    /// Current controller state.
    fn state(&self) -> SVector<f64, NC>;
    /// Store the integrated controller state.
    fn set_state(&mut self, z: SVector<f64, NC>);
}

/// A stateless controller from a closure `FnMut(t_s, &State) -> v`.
pub struct FnController<F>(pub F);

impl<F: FnMut(f64, &State) -> f64> ContinuousController<0> for FnController<F> {
    fn output(&mut self, t_s: f64, x: &State, _z: &SVector<f64, 0>) -> f64 {
        (self.0)(t_s, x)
    }
    fn derivative(&mut self, _: f64, _: &State, _: &SVector<f64, 0>, _: f64) -> SVector<f64, 0> {
        SVector::zeros()
    }
    fn state(&self) -> SVector<f64, 0> {
        SVector::zeros()
    }
    fn set_state(&mut self, _z: SVector<f64, 0>) {}
}

/// A controller with one state of its own, from a closure `(t_s, &x, z) -> (v, dz/dt)`: e.g.
/// LDO-SMC on the ideal path, whose observer state p of eq (32) is integrated with the plant.
/// A non-finite integrated state is not stored (NaN never enters state).
pub struct OneStateController<F> {
    /// The law: control input and state derivative.
    pub law: F,
    /// The controller's state.
    pub z: f64,
}

impl<F: FnMut(f64, &State, f64) -> (f64, f64)> ContinuousController<1> for OneStateController<F> {
    fn output(&mut self, t_s: f64, x: &State, z: &SVector<f64, 1>) -> f64 {
        (self.law)(t_s, x, z[0]).0
    }
    fn derivative(&mut self, t_s: f64, x: &State, z: &SVector<f64, 1>, _v: f64) -> SVector<f64, 1> {
        SVector::<f64, 1>::new((self.law)(t_s, x, z[0]).1)
    }
    fn state(&self) -> SVector<f64, 1> {
        SVector::<f64, 1>::new(self.z)
    }
    fn set_state(&mut self, z: SVector<f64, 1>) {
        if z[0].is_finite() {
            self.z = z[0];
        }
    }
}

/// The zero-order-held command of the sampled path.
struct Held(f64);

impl ContinuousController<0> for Held {
    #[inline]
    fn output(&mut self, _: f64, _: &State, _: &SVector<f64, 0>) -> f64 {
        self.0
    }
    #[inline]
    fn derivative(&mut self, _: f64, _: &State, _: &SVector<f64, 0>, _: f64) -> SVector<f64, 0> {
        SVector::zeros()
    }
    fn state(&self) -> SVector<f64, 0> {
        SVector::zeros()
    }
    fn set_state(&mut self, _z: SVector<f64, 0>) {}
}

/// Everything true about the plant at the end of one bus cycle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StepOutput {
    /// Time at the end of the cycle \[s\].
    pub t_s: f64,
    /// True state x at the end of the cycle.
    pub state: [f64; 4],
    /// Road under the tyre.
    pub road: RoadSample,
    /// Control input v applied at the end of the cycle (0 while the actuator is disabled).
    pub command_v: f64,
    /// Actuator force N(v) \[N\].
    pub actuator_force_n: f64,
    /// Sprung acceleration x2' \[m/s^2\].
    pub sprung_accel_mps2: f64,
    /// Tyre force f_t \[N\] (about the static load).
    pub tyre_force_n: f64,
    /// Tyre off the road at the end of the cycle.
    pub tyre_lifted: bool,
    /// Force saturation active at any sub-step of the cycle.
    pub actuator_saturated: bool,
    /// Bouc-Wen d_h (0 without hysteresis).
    pub hysteresis_d_h: f64,
    /// RSD xi, eq (16).
    pub rsd: f64,
    /// RTF psi, eq (17).
    pub rtf: f64,
    /// What the sensors read at the end of the cycle.
    pub sensors: SensorReading,
}

/// A simulation that cannot be built.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum SimError {
    /// Bad physical parameters.
    #[error(transparent)]
    Params(#[from] crate::params::ParamsError),
    /// Bad sensor configuration.
    #[error(transparent)]
    Sensors(#[from] SensorError),
    /// Bad step configuration.
    #[error("integrator: {0}")]
    Step(String),
}

/// Default RK4 sub-steps per 1 ms bus cycle (h = 500 us). The test
/// `halving_the_step_changes_every_metric_less_than_half_percent` checks 2 vs 4 (every metric
/// changes < 0.5 %). A stiff controller on the ideal path (e.g. LDO-SMC with
/// a 900 rad/s observer) should pass a smaller sub-step to [`QuarterCarSim::new`] and check
/// convergence itself.
pub const DEFAULT_SUBSTEPS: u32 = 2;

/// The quarter-car simulation (pure: no clock, no I/O).
pub struct QuarterCarSim {
    params: QuarterCarParams,
    actuator: Actuator,
    road: Box<dyn Road>,
    sensors: SensorModel,
    metrics: RideMetrics,
    x: State,
    /// lag state u (the model's input when a lag is configured)
    u: f64,
    /// last input seen by the hysteresis
    w_last: f64,
    h_s: f64,
    n_sub: u64,
    enabled: bool,
    road_cache: [(f64, RoadSample); 2],
    road_slot: usize,
}

impl QuarterCarSim {
    /// Build a simulation at static equilibrium (x = 0) at t = 0. `substep_s` is the RK4 step
    /// \[s\] (a bus cycle should be a whole number of them, e.g. 1 ms / [`DEFAULT_SUBSTEPS`]).
    pub fn new(
        params: QuarterCarParams,
        actuator: Actuator,
        road: Box<dyn Road>,
        sensors: SensorConfig,
        substep_s: f64,
    ) -> Result<Self, SimError> {
        params.validate()?;
        if !(substep_s.is_finite() && substep_s > 0.0 && substep_s <= 0.01) {
            return Err(SimError::Step(format!(
                "sub-step {substep_s} s is invalid: allowed is 0 < h <= 0.01 s"
            )));
        }
        Ok(Self {
            params,
            actuator,
            road,
            sensors: SensorModel::new(sensors)?,
            metrics: RideMetrics::new(substep_s),
            x: State::zeros(),
            u: 0.0,
            w_last: 0.0,
            h_s: substep_s,
            n_sub: 0,
            enabled: true,
            road_cache: [(f64::NAN, RoadSample::default()); 2],
            road_slot: 0,
        })
    }

    /// Parameters.
    pub fn params(&self) -> &QuarterCarParams {
        &self.params
    }
    /// The actuator (with its hysteresis state).
    pub fn actuator(&self) -> &Actuator {
        &self.actuator
    }
    /// True state x.
    pub fn state(&self) -> State {
        self.x
    }
    /// Overwrite the state (tests, initial conditions). Non-finite entries are rejected.
    pub fn set_state(&mut self, x: State) -> Result<(), SimError> {
        if x.iter().all(|v| v.is_finite()) {
            self.x = x;
            Ok(())
        } else {
            Err(SimError::Step("state must be finite".into()))
        }
    }
    /// Simulated time \[s\].
    pub fn t_s(&self) -> f64 {
        self.n_sub as f64 * self.h_s
    }
    /// RK4 sub-step \[s\].
    pub fn substep_s(&self) -> f64 {
        self.h_s
    }
    /// Ride-metric accumulator (whole record since t = 0).
    pub fn metrics(&self) -> &RideMetrics {
        &self.metrics
    }
    /// Enable / disable the actuator: disabled, it produces zero force whatever the command
    /// (the rig watchdog: command timeout, ECU not ACTIVE/DEGRADED).
    pub fn set_actuator_enabled(&mut self, enabled: bool) {
        self.enabled = enabled;
    }
    /// Whether the actuator is enabled.
    pub fn actuator_enabled(&self) -> bool {
        self.enabled
    }

    #[inline]
    fn road_at(&mut self, t: f64) -> RoadSample {
        for (ct, s) in &self.road_cache {
            if *ct == t {
                return *s;
            }
        }
        let s = self.road.sample(t);
        self.road_cache[self.road_slot] = (t, s);
        self.road_slot ^= 1;
        s
    }

    #[inline]
    fn force_of(&self, w: f64) -> (f64, bool) {
        if self.enabled {
            self.actuator.output(w)
        } else {
            (0.0, false)
        }
    }

    /// Joint derivative of plant, lag and controller states.
    #[inline]
    fn eval<const NC: usize, C: ContinuousController<NC>>(
        &mut self,
        ctrl: &mut C,
        t: f64,
        x: &State,
        u: f64,
        z: &SVector<f64, NC>,
    ) -> (State, f64, SVector<f64, NC>) {
        let v = sanitize(ctrl.output(t, x, z));
        let (w, du) = match self.actuator.lag_s {
            Some(tau) => (u, (v - u) / tau),
            None => (v, 0.0),
        };
        let (n, _) = self.force_of(w);
        let road = self.road_at(t);
        let (dx, _) = derivative(&self.params, x, road, n);
        (dx, du, ctrl.derivative(t, x, z, v))
    }

    /// Sampled-data path: advance one bus cycle of `dt_cycle_s` with the command `command_v`
    /// zero-order held (a non-finite command is applied as 0).
    pub fn step(&mut self, command_v: f64, dt_cycle_s: f64) -> StepOutput {
        self.step_with_controller(&mut Held(sanitize(command_v)), dt_cycle_s)
    }

    /// Ideal path: advance `dt_s` with `ctrl` evaluated on the exact states at every RK4 stage;
    /// the controller's own states are integrated jointly. `dt_s` is rounded to whole sub-steps.
    pub fn step_with_controller<const NC: usize, C: ContinuousController<NC>>(
        &mut self,
        ctrl: &mut C,
        dt_s: f64,
    ) -> StepOutput {
        let n = ((dt_s / self.h_s).round() as u64).max(1);
        let h = self.h_s;
        let mut saturated = false;
        let mut last = None;
        for _ in 0..n {
            let t0 = self.t_s();
            let (x0, u0, z0) = (self.x, self.u, ctrl.state());
            // hysteresis input: advanced along the input path (rate independent, see actuator)
            let w0 = match self.actuator.lag_s {
                Some(_) => u0,
                None => sanitize(ctrl.output(t0, &x0, &z0)),
            };
            if self.enabled {
                self.actuator.kind.advance(self.w_last, w0);
                self.w_last = w0;
            }
            let th = t0 + 0.5 * h;
            let t1 = (self.n_sub + 1) as f64 * h; // bitwise equal to the next t0 (road cache)
            let (k1x, k1u, k1z) = self.eval(ctrl, t0, &x0, u0, &z0);
            let (k2x, k2u, k2z) = self.eval(
                ctrl,
                th,
                &(x0 + k1x * (0.5 * h)),
                u0 + 0.5 * h * k1u,
                &(z0 + k1z * (0.5 * h)),
            );
            let (k3x, k3u, k3z) = self.eval(
                ctrl,
                th,
                &(x0 + k2x * (0.5 * h)),
                u0 + 0.5 * h * k2u,
                &(z0 + k2z * (0.5 * h)),
            );
            let (k4x, k4u, k4z) =
                self.eval(ctrl, t1, &(x0 + k3x * h), u0 + h * k3u, &(z0 + k3z * h));
            let x1 = x0 + (k1x + (k2x + k3x) * 2.0 + k4x) * (h / 6.0);
            let u1 = u0 + (k1u + 2.0 * (k2u + k3u) + k4u) * (h / 6.0);
            let z1 = z0 + (k1z + (k2z + k3z) * 2.0 + k4z) * (h / 6.0);
            // NaN never enters state: a non-finite result keeps the previous state
            if x1.iter().all(|v| v.is_finite()) && u1.is_finite() {
                self.x = x1;
                self.u = u1;
            }
            ctrl.set_state(z1);
            self.n_sub += 1;

            // end-of-sub-step sample
            let v1 = if self.enabled {
                sanitize(ctrl.output(t1, &self.x, &z1))
            } else {
                0.0
            };
            let w1 = match self.actuator.lag_s {
                Some(_) => self.u,
                None => v1,
            };
            let (n_force, sat) = self.force_of(w1);
            saturated |= sat;
            let road = self.road_at(t1);
            let (dx, f) = derivative(&self.params, &self.x, road, n_force);
            let p = &self.params;
            let rsd = (self.x[0] - self.x[2]) / p.x_r_m; // eq (16)
            let rtf = f.tyre_n / p.static_tyre_load_n(); // eq (17)
            self.metrics.push(&MetricSample {
                accel_mps2: dx[1],
                v: v1,
                rsd,
                rtf,
                force_n: n_force,
                lifted: f.tyre_lifted,
            });
            self.sensors.substep(dx[1], h);
            self.sensors.substep_wheel(dx[3], h);
            last = Some((road, v1, n_force, dx[1], dx[3], f, rsd, rtf));
        }
        let (road, v, n_force, accel, accel_us, f, rsd, rtf) =
            last.expect("at least one sub-step per cycle");
        let mut sensors = self.sensors.read(self.x[0], accel, n as f64 * h);
        sensors.wheel = self
            .sensors
            .read_wheel(self.x[0] - self.x[2], accel_us, n as f64 * h);
        StepOutput {
            t_s: self.t_s(),
            state: [self.x[0], self.x[1], self.x[2], self.x[3]],
            road,
            command_v: v,
            actuator_force_n: n_force,
            sprung_accel_mps2: accel,
            tyre_force_n: f.tyre_n,
            tyre_lifted: f.tyre_lifted,
            actuator_saturated: saturated,
            hysteresis_d_h: self.actuator.kind.hysteresis_state(),
            rsd,
            rtf,
            sensors,
        }
    }
}

#[inline]
fn sanitize(v: f64) -> f64 {
    if v.is_finite() {
        v
    } else {
        0.0
    }
}

/// Test fixture shared by the crate's unit tests: the car (paper-fit) with an ideal actuator
/// (k = 1) on road 1, default sensors, 250 us sub-steps.
#[cfg(test)]
pub(crate) fn test_car_sim() -> QuarterCarSim {
    use crate::prelude::*;
    QuarterCarSim::new(
        QuarterCarParams::car(),
        ActuatorConfig::ideal(1.0).build().unwrap(),
        RoadSpec::from_name("bump-dip", 0)
            .unwrap()
            .build(None)
            .unwrap(),
        SensorConfig::default(),
        2.5e-4,
    )
    .unwrap()
}
