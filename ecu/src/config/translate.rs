//! A validated configuration turned into each part's own settings: the controller, the
//! estimator and the core, the supervisor.

use super::{ControllerKind, EcuConfig, EstimatorKind, ObserverKind};
use crate::compensation::{DeadZoneInverse, JumpAdaptation};
use crate::controller::{
    InternalModel, LdoSmc, LdoSmcParams, ObserverForm, Passive, SeveritySchedule, Skyhook,
};
use crate::core::{AnyController, AnyEstimator, EcuCore, Limits};
use crate::estimator::{Differentiator, Kalman, KalmanModel, KinematicKalman};
use crate::monitor::MonitorSettings;
use crate::supervisor::SupervisorConfig;
use can_protocol::SenderCheckConfig;

impl EcuConfig {
    /// ECU period [s].
    pub fn dt(&self) -> f64 {
        self.period_us as f64 * 1e-6
    }

    /// The LDO-SMC parameters.
    pub fn ldo_params(&self) -> LdoSmcParams {
        let c = &self.controller;
        LdoSmcParams {
            k0: c.k0,
            m_s0: c.m_s0,
            k_s0: c.k_s0,
            b_s0: c.b_s0,
            k1: c.k1,
            s: c.s,
            w: c.w,
        }
    }

    pub(super) fn form(&self) -> ObserverForm {
        match self.controller.observer {
            ObserverKind::Paper => ObserverForm::Paper,
            ObserverKind::MeasuredAccel => ObserverForm::MeasuredAccel,
            ObserverKind::MeasuredAccel2 => ObserverForm::MeasuredAccel2,
            ObserverKind::InternalModel => ObserverForm::InternalModel,
        }
    }

    /// The internal model of d1, its measurement noise from the accelerometer's data.
    pub fn internal_model(&self) -> InternalModel {
        let (c, e) = (&self.controller, &self.estimator);
        InternalModel {
            hop_rad_s: c.observer_hop_rad_s,
            hop_damping: c.observer_hop_damping,
            q_hop: c.observer_q_hop,
            q_drift: c.observer_q_drift,
            r: InternalModel::accel_variance(e.accel_noise_density, e.accel_band_hz, e.accel_step)
                .max(1e-12),
            schedule: c.observer_schedule.then_some(SeveritySchedule {
                q_min: c.observer_q_min,
                q_max: c.observer_q_max,
                time_constant_s: c.observer_severity_s,
            }),
        }
    }

    /// The LDO-SMC controller exactly as configured (observer form, lead, damping, model).
    pub fn ldo_smc(&self) -> LdoSmc {
        LdoSmc::new(self.ldo_params(), self.form(), self.dt())
            .with_lead(self.controller.d1_lead_s)
            .with_damping(self.controller.observer_damping)
            .with_internal_model(self.internal_model())
    }

    /// The configured compensator (None when absent, `kind = "none"` or invalid; call
    /// [`Self::validate`] first).
    pub fn compensation(&self) -> Option<DeadZoneInverse> {
        self.actuator_compensation
            .and_then(|a| a.build().ok().flatten())
    }

    /// Builds the ECU core (estimator + controller + limits). Call after [`Self::validate`].
    pub fn build_core(&self) -> EcuCore {
        let dt = self.dt();
        let p = self.ldo_params();
        let e = &self.estimator;
        let model = KalmanModel {
            position_step_m: e.position_step_m,
            accel_noise_density: e.accel_noise_density,
            accel_band_hz: e.accel_band_hz,
            accel_step: e.accel_step,
            q_disturbance: e.q_disturbance,
            ..KalmanModel::default()
        };
        let estimator = match e.kind {
            EstimatorKind::KinematicKalman => {
                AnyEstimator::Kinematic(KinematicKalman::new(&model, dt))
            }
            EstimatorKind::ModelKalman => AnyEstimator::Kalman(Box::new(Kalman::new(
                &p,
                &KalmanModel {
                    kinematic: false,
                    ..model
                },
                dt,
            ))),
            EstimatorKind::Differentiator => AnyEstimator::Differentiator(Differentiator::new(
                2.0 * std::f64::consts::PI * e.differentiator_hz,
                dt,
            )),
        };
        let controller = match self.controller.kind {
            ControllerKind::LdoSmc => AnyController::LdoSmc(self.ldo_smc()),
            ControllerKind::Passive => AnyController::Passive(Passive),
            ControllerKind::Skyhook => AnyController::Skyhook(Skyhook {
                c_sky: self.controller.skyhook_c,
                k0: p.k0,
            }),
        };
        let limits = Limits {
            v_max: self.limits.v_max,
            rate_max: self.limits.rate_max_per_s,
        };
        let comp = self.compensation();
        let adaptation = match (comp, self.actuator_compensation) {
            (Some(inv), Some(a)) if a.adapt_gain > 0.0 => {
                Some(JumpAdaptation::new(&inv, a.adapt_gain, p.m_s0))
            }
            _ => None,
        };
        EcuCore::new(estimator, controller, limits, dt)
            .with_compensation(comp)
            .with_adaptation(adaptation, p)
    }

    /// The supervisor configuration.
    pub fn supervisor_config(&self) -> SupervisorConfig {
        let s = &self.supervisor;
        SupervisorConfig {
            init_good_frames: s.init_good_frames,
            max_hold_cycles: s.max_hold_cycles,
            t_safe_us: s.t_safe_us,
            recover_good_frames: s.recover_good_frames,
            max_degrades_per_window: self.monitor.max_degrades_per_100ms,
            flap_clear_us: self.monitor.flap_clear_ms * 1000,
        }
    }

    /// The plausibility monitor's settings.
    pub fn monitor_settings(&self) -> MonitorSettings {
        let m = &self.monitor;
        let e = &self.estimator;
        MonitorSettings {
            enabled: m.plausibility,
            innovation_threshold: m.innovation_threshold,
            innovation_alpha: 1.0 / m.innovation_time_constant_frames,
            settle_frames: m.settle_frames,
            max_position_rate_mps: m.max_position_rate_mps,
            position_step_m: e.position_step_m,
            max_accel_step_mps2: m.max_accel_step_mps2,
            frozen_frames: m.frozen_frames,
            accel_step: e.accel_step,
            saturation_max_us: m.saturation_max_ms * 1000,
            latch_until_restart: m.latch_until_restart,
            recover_us: m.recover_ms * 1000,
            max_gap_us: self.supervisor.t_safe_us,
            sample_period_s: self.dt(),
        }
    }

    /// The second-sender detector's settings (`None`: off).
    pub fn sender_check(&self) -> Option<SenderCheckConfig> {
        let m = &self.monitor;
        (m.sender_conflicts > 0).then_some(SenderCheckConfig {
            window: m.sender_window,
            conflicts_to_detect: m.sender_conflicts,
            min_interval_us: m.sender_min_interval_us,
            clear_frames: m.sender_clear_frames,
        })
    }

    /// Command ramp to zero on a monitor's SAFE [command units per second] (`None`: a step).
    pub fn safe_ramp_per_s(&self) -> Option<f64> {
        let ms = self.monitor.safe_ramp_ms;
        (ms > 0.0).then(|| self.limits.v_max / (ms * 1e-3))
    }
}
