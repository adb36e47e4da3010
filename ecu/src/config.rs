//! ECU configuration (TOML), validated once at load: every bad value is reported with its key,
//! the value and the allowed range; unknown keys are errors; LDO-SMC gains are checked for
//! discrete-time stability at the configured period ([`crate::stability`]).

use crate::compensation::{DeadZoneInverse, JumpAdaptation};
use crate::controller::{InternalModel, LdoSmc, LdoSmcParams, ObserverForm, Passive, Skyhook};
use crate::core::{AnyController, AnyEstimator, EcuCore, Limits};
use crate::estimator::{Differentiator, Kalman, KalmanModel, KinematicKalman};
use crate::supervisor::SupervisorConfig;
use serde::{Deserialize, Serialize};
use std::path::Path;
use thiserror::Error;

/// A configuration that cannot be used.
#[derive(Debug, Error)]
pub enum ConfigError {
    /// File unreadable.
    #[error("cannot read config file {path}: {source}")]
    Io {
        /// File.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// TOML syntax, wrong type or unknown key (the message names it).
    #[error("{path}: {message}")]
    Parse {
        /// File.
        path: String,
        /// toml's message (line, column, key).
        message: String,
    },
    /// A value outside its allowed range.
    #[error("invalid value for `{key}`: {value} (allowed: {allowed})")]
    Invalid {
        /// Dotted key.
        key: &'static str,
        /// Offending value.
        value: String,
        /// Allowed range.
        allowed: String,
    },
    /// Gains unstable at the configured period.
    #[error(
        "LDO-SMC gains unstable at period {period_us} us: w = {w} 1/s gives a discrete closed-loop \
         spectral radius of {radius:.3} (must be < 1){why}; {suggestion}"
    )]
    Unstable {
        /// Period.
        period_us: u64,
        /// Observer gain.
        w: f64,
        /// Worst spectral radius.
        radius: f64,
        /// Explanation.
        why: String,
        /// What would be stable.
        suggestion: String,
    },
    /// Unknown preset name.
    #[error("unknown preset `{0}` (allowed: car, car-as-printed, rig)")]
    UnknownPreset(String),
}

/// Which controller runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ControllerKind {
    /// LDO-SMC.
    #[default]
    LdoSmc,
    /// v = 0.
    Passive,
    /// Skyhook damper.
    Skyhook,
}

/// Which disturbance observer LDO-SMC uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ObserverKind {
    /// Eqs (31)-(32) as printed.
    Paper,
    /// Eq (33) from the measured acceleration, first order.
    MeasuredAccel,
    /// Eq (33) from the measured acceleration, type-2 (double pole at w).
    #[serde(rename = "measured-accel-2")]
    MeasuredAccel2,
    /// Eq (23)'s measured disturbance through a Kalman filter with an internal model of d1
    /// (drift plus wheel-hop oscillator), see [`InternalModel`].
    #[default]
    InternalModel,
}

/// Which estimator runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum EstimatorKind {
    /// Kinematic Kalman filter, accelerometer as input (default).
    #[default]
    KinematicKalman,
    /// Model-based Kalman filter with a disturbance state.
    ModelKalman,
    /// Paper's position-only filtered differentiator.
    Differentiator,
}

/// `[controller]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControllerConfig {
    /// Controller kind.
    pub kind: ControllerKind,
    /// Nominal actuator gain k0.
    pub k0: f64,
    /// Nominal sprung mass m_s0 [kg].
    pub m_s0: f64,
    /// Nominal stiffness k_s0 [N/m].
    pub k_s0: f64,
    /// Nominal damping b_s0 [N s/m].
    pub b_s0: f64,
    /// Reaching gain k1 [1/s].
    pub k1: f64,
    /// Sliding-surface slope S [1/s].
    #[serde(rename = "S")]
    pub s: f64,
    /// Observer gain w [1/s].
    pub w: f64,
    /// Observer form.
    pub observer: ObserverKind,
    /// Damping ratio of the type-2 observer's pole pair (natural frequency w).
    pub observer_damping: f64,
    /// Prediction of d1 into the hold interval for eq (29), `d1_hat + lead d1_rate` [s]
    /// (type-2 observer only; T/2 compensates the zero-order hold).
    pub d1_lead_s: f64,
    /// Internal-model observer: oscillator frequency [rad/s], the wheel hop with the body
    /// held, `sqrt(k_t / m_us)`.
    pub observer_hop_rad_s: f64,
    /// Internal-model observer: oscillator damping ratio.
    pub observer_hop_damping: f64,
    /// Internal-model observer: oscillator driving-noise intensity [(m/s^4)^2/Hz].
    pub observer_q_hop: f64,
    /// Internal-model observer: drift (integrated random walk) intensity [(m/s^4)^2/Hz].
    /// The measurement noise comes from `[estimator]` (accelerometer density, band, step).
    pub observer_q_drift: f64,
    /// Skyhook damping [N s/m] (skyhook only).
    pub skyhook_c: f64,
    /// Actuator-gain ratio range over which stability is required.
    pub gain_ratio_min: f64,
    /// Upper end of that range.
    pub gain_ratio_max: f64,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        let p = LdoSmcParams::car();
        Self {
            kind: ControllerKind::LdoSmc,
            k0: p.k0,
            m_s0: p.m_s0,
            k_s0: p.k_s0,
            b_s0: p.b_s0,
            k1: p.k1,
            s: p.s,
            w: 230.0,
            observer: ObserverKind::InternalModel,
            observer_damping: 0.4,
            d1_lead_s: 0.00075,
            observer_hop_rad_s: 56.7,
            observer_hop_damping: 0.03,
            observer_q_hop: 200.0,
            observer_q_drift: 200.0,
            skyhook_c: 2500.0,
            gain_ratio_min: 0.5,
            gain_ratio_max: 2.0,
        }
    }
}

/// `[estimator]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EstimatorConfig {
    /// Estimator kind.
    pub kind: EstimatorKind,
    /// Differentiator corner [Hz].
    pub differentiator_hz: f64,
    /// Encoder resolution [m].
    pub position_step_m: f64,
    /// Accelerometer noise density [(m/s^2)/sqrt(Hz)] (the sensor's data sheet).
    pub accel_noise_density: f64,
    /// Accelerometer anti-alias band [Hz] (0 = none).
    pub accel_band_hz: f64,
    /// Accelerometer resolution [m/s^2].
    pub accel_step: f64,
    /// Disturbance random-walk intensity (model-kalman).
    pub q_disturbance: f64,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        let m = KalmanModel::default();
        Self {
            kind: EstimatorKind::KinematicKalman,
            differentiator_hz: 100.0,
            position_step_m: m.position_step_m,
            accel_noise_density: m.accel_noise_density,
            accel_band_hz: m.accel_band_hz,
            accel_step: m.accel_step,
            q_disturbance: m.q_disturbance,
        }
    }
}

/// `[limits]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LimitsConfig {
    /// |v| limit.
    pub v_max: f64,
    /// |dv/dt| limit [1/s].
    pub rate_max_per_s: f64,
}

impl Default for LimitsConfig {
    fn default() -> Self {
        Self {
            v_max: 2000.0,
            rate_max_per_s: 1.0e6,
        }
    }
}

/// `[supervisor]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SupervisorToml {
    /// N.
    pub init_good_frames: u32,
    /// K.
    pub max_hold_cycles: u32,
    /// T_safe [us].
    pub t_safe_us: u64,
    /// M.
    pub recover_good_frames: u32,
    /// A sensor frame older than this when processed is stale and rejected [us].
    pub max_frame_age_us: u64,
    /// A cycle counts as missed when no good frame arrived within period + this [us].
    pub deadline_slack_us: u64,
}

impl Default for SupervisorToml {
    fn default() -> Self {
        let s = SupervisorConfig::default();
        Self {
            init_good_frames: s.init_good_frames,
            max_hold_cycles: s.max_hold_cycles,
            t_safe_us: s.t_safe_us,
            recover_good_frames: s.recover_good_frames,
            max_frame_age_us: 500,
            deadline_slack_us: 500,
        }
    }
}

/// `[realtime]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct RealtimeConfig {
    /// SCHED_FIFO priority (1-99), 0 = normal scheduling.
    pub sched_fifo_priority: u8,
    /// Lock memory (mlockall).
    pub mlockall: bool,
}

/// Which actuator pre-compensation runs after the law (`[actuator_compensation] kind`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum CompensationKind {
    /// None: the limited law command is sent as it is.
    #[default]
    None,
    /// Dead-zone inverse ([`DeadZoneInverse`]) with the table's m, b_l, b_r, blend.
    DeadZoneInverse,
}

fn default_blend() -> f64 {
    0.05
}

/// `[actuator_compensation]` (optional; absent = none). Assumes the actuator's dead-zone,
/// eqs (11)-(12), is known: slope `m`, bounds `b_l <= 0 <= b_r` in command units, and a blend
/// half-width `blend` around a zero law command (see [`crate::compensation`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActuatorCompensationConfig {
    /// `"none"` or `"dead-zone-inverse"`.
    pub kind: CompensationKind,
    /// Dead-zone slope m (> 0).
    pub m: f64,
    /// Left bound b_l (<= 0).
    pub b_l: f64,
    /// Right bound b_r (>= 0).
    pub b_r: f64,
    /// Blend half-width around v = 0 in law units (> 0, default 0.05).
    #[serde(default = "default_blend")]
    pub blend: f64,
    /// Fraction of each measured branch-change step corrected in the bounds
    /// ([`JumpAdaptation`]; 0 = fixed bounds, the default; at most 1).
    #[serde(default)]
    pub adapt_gain: f64,
}

impl ActuatorCompensationConfig {
    /// Section 6's emulated dead-zone (m = 1.8, b_l = -3, b_r = 2), blend 0.05, bounds
    /// corrected on line with gain 0.5.
    pub const fn rig_dead_zone() -> Self {
        Self {
            kind: CompensationKind::DeadZoneInverse,
            m: 1.8,
            b_l: -3.0,
            b_r: 2.0,
            blend: 0.05,
            adapt_gain: 0.5,
        }
    }

    /// Validates and builds the compensator (`None` for kind = none).
    pub fn build(&self) -> Result<Option<DeadZoneInverse>, ConfigError> {
        let inv = DeadZoneInverse::new(self.m, self.b_l, self.b_r, self.blend).map_err(|e| {
            ConfigError::Invalid {
                key: match e.param {
                    "m" => "actuator_compensation.m",
                    "b_l" => "actuator_compensation.b_l",
                    "b_r" => "actuator_compensation.b_r",
                    _ => "actuator_compensation.blend",
                },
                value: e.value.to_string(),
                allowed: e.allowed.to_string(),
            }
        })?;
        range("actuator_compensation.m", self.m, 1e-3, 1e3)?;
        range("actuator_compensation.b_l", self.b_l, -1e3, 0.0)?;
        range("actuator_compensation.b_r", self.b_r, 0.0, 1e3)?;
        range("actuator_compensation.blend", self.blend, 1e-6, 1e3)?;
        range(
            "actuator_compensation.adapt_gain",
            self.adapt_gain,
            0.0,
            1.0,
        )?;
        Ok(match self.kind {
            CompensationKind::None => None,
            CompensationKind::DeadZoneInverse => Some(inv),
        })
    }
}

/// The whole configuration file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EcuConfig {
    /// ECU period [us] (the sensor frame period).
    pub period_us: u64,
    /// Controller.
    pub controller: ControllerConfig,
    /// Estimator.
    pub estimator: EstimatorConfig,
    /// Command limits.
    pub limits: LimitsConfig,
    /// Supervisor.
    pub supervisor: SupervisorToml,
    /// Real-time options.
    pub realtime: RealtimeConfig,
    /// Actuator pre-compensation after the law (optional table; absent = none).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub actuator_compensation: Option<ActuatorCompensationConfig>,
}

impl Default for EcuConfig {
    fn default() -> Self {
        Self {
            period_us: 1000,
            controller: ControllerConfig::default(),
            estimator: EstimatorConfig::default(),
            limits: LimitsConfig::default(),
            supervisor: SupervisorToml::default(),
            realtime: RealtimeConfig::default(),
            actuator_compensation: None,
        }
    }
}

fn range(key: &'static str, v: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err(ConfigError::Invalid {
            key,
            value: v.to_string(),
            allowed: format!("{lo} ..= {hi}"),
        })
    }
}

fn range_u(key: &'static str, v: u64, lo: u64, hi: u64) -> Result<(), ConfigError> {
    if v >= lo && v <= hi {
        Ok(())
    } else {
        Err(ConfigError::Invalid {
            key,
            value: v.to_string(),
            allowed: format!("{lo} ..= {hi}"),
        })
    }
}

/// Sprung-plate encoder step of the paper's bench [m]: a 10-bit encoder on a 6.35 mm pinion,
/// 1 / 25 664.7 counts/m (`sprung_counts_per_metre` of `rig-bridge/config/*.toml`; a
/// rig-bridge test keeps the two equal).
pub const RIG_ENCODER_STEP_M: f64 = 1.0 / 25_664.7;

impl EcuConfig {
    /// The shipped car configuration (paper's Section 5 gains, this ECU's observer design).
    pub fn car() -> Self {
        Self::default()
    }
    /// Section 5 with w literally as printed (315,000 1/s) and the paper's observer: refused
    /// by [`EcuConfig::validate`] at 1 ms.
    pub fn car_as_printed() -> Self {
        let p = LdoSmcParams::car_as_printed();
        Self {
            controller: ControllerConfig {
                w: p.w,
                observer: ObserverKind::Paper,
                ..ControllerConfig::default()
            },
            ..Self::default()
        }
    }
    /// Section 6 rig values (m_s0 = 2, k_s0 = 800, b_s0 = 6, w = 100, S = 2).
    pub fn rig() -> Self {
        let p = LdoSmcParams::rig();
        Self {
            controller: ControllerConfig {
                m_s0: p.m_s0,
                k_s0: p.k_s0,
                b_s0: p.b_s0,
                w: p.w,
                observer: ObserverKind::MeasuredAccel2,
                observer_damping: 1.0,
                d1_lead_s: 0.0005,
                ..ControllerConfig::default()
            },
            limits: LimitsConfig {
                v_max: 50.0,
                rate_max_per_s: 1.0e5,
            },
            // The bench's 10-bit plate encoder: one count is 39 um, not the DBC's 2 um bit.
            estimator: EstimatorConfig {
                position_step_m: RIG_ENCODER_STEP_M,
                ..EstimatorConfig::default()
            },
            // The bench's emulated dead-zone, known but off (the paper's law alone);
            // [`Self::with_compensation_kind`] switches the inverse on.
            actuator_compensation: Some(ActuatorCompensationConfig {
                kind: CompensationKind::None,
                ..ActuatorCompensationConfig::rig_dead_zone()
            }),
            ..Self::default()
        }
    }

    /// The same configuration with `[actuator_compensation] kind` set to `kind`. The table's
    /// parameters are kept; without a table, switching on uses Section 6's dead-zone
    /// ([`ActuatorCompensationConfig::rig_dead_zone`]).
    pub fn with_compensation_kind(mut self, kind: CompensationKind) -> Self {
        self.actuator_compensation = match (self.actuator_compensation, kind) {
            (None, CompensationKind::None) => None,
            (None, k) => Some(ActuatorCompensationConfig {
                kind: k,
                ..ActuatorCompensationConfig::rig_dead_zone()
            }),
            (Some(a), k) => Some(ActuatorCompensationConfig { kind: k, ..a }),
        };
        self
    }
    /// A preset by name: `car`, `car-as-printed`, `rig` (not validated).
    pub fn preset(name: &str) -> Result<Self, ConfigError> {
        match name {
            "car" => Ok(Self::car()),
            "car-as-printed" => Ok(Self::car_as_printed()),
            "rig" => Ok(Self::rig()),
            _ => Err(ConfigError::UnknownPreset(name.to_string())),
        }
    }

    /// Parses TOML text (`origin` names it in errors) and validates.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let cfg: Self = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: origin.to_string(),
            message: e.to_string(),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Reads, parses and validates a file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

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

    fn form(&self) -> ObserverForm {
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
        }
    }

    /// The LDO-SMC controller exactly as configured (observer form, lead, damping, model).
    pub fn ldo_smc(&self) -> LdoSmc {
        LdoSmc::new(self.ldo_params(), self.form(), self.dt())
            .with_lead(self.controller.d1_lead_s)
            .with_damping(self.controller.observer_damping)
            .with_internal_model(self.internal_model())
    }

    /// Checks every value and the discrete-time stability of the gains.
    pub fn validate(&self) -> Result<(), ConfigError> {
        range_u("period_us", self.period_us, 100, 100_000)?;
        let c = &self.controller;
        range("controller.k0", c.k0, 1e-6, 1e6)?;
        range("controller.m_s0", c.m_s0, 1e-3, 1e5)?;
        range("controller.k_s0", c.k_s0, 0.0, 1e8)?;
        range("controller.b_s0", c.b_s0, 0.0, 1e7)?;
        range("controller.k1", c.k1, 0.0, 1e4)?;
        range("controller.S", c.s, 0.0, 1e4)?;
        range("controller.w", c.w, 1e-3, 1e7)?;
        range("controller.d1_lead_s", c.d1_lead_s, 0.0, self.dt())?;
        range(
            "controller.observer_damping",
            c.observer_damping,
            0.05,
            10.0,
        )?;
        range(
            "controller.observer_hop_rad_s",
            c.observer_hop_rad_s,
            1.0,
            0.5 * std::f64::consts::TAU / self.dt(),
        )?;
        range(
            "controller.observer_hop_damping",
            c.observer_hop_damping,
            0.001,
            2.0,
        )?;
        range("controller.observer_q_hop", c.observer_q_hop, 0.0, 1e12)?;
        range(
            "controller.observer_q_drift",
            c.observer_q_drift,
            1e-6,
            1e12,
        )?;
        range("controller.skyhook_c", c.skyhook_c, 0.0, 1e6)?;
        range("controller.gain_ratio_min", c.gain_ratio_min, 0.01, 1.0)?;
        range("controller.gain_ratio_max", c.gain_ratio_max, 1.0, 100.0)?;
        let e = &self.estimator;
        range(
            "estimator.differentiator_hz",
            e.differentiator_hz,
            0.1,
            0.5e6 / self.period_us as f64,
        )?;
        range("estimator.position_step_m", e.position_step_m, 0.0, 1e-2)?;
        range(
            "estimator.accel_noise_density",
            e.accel_noise_density,
            0.0,
            1.0,
        )?;
        range("estimator.accel_band_hz", e.accel_band_hz, 0.0, 1e5)?;
        range("estimator.accel_step", e.accel_step, 0.0, 1.0)?;
        range("estimator.q_disturbance", e.q_disturbance, 1e-9, 1e12)?;
        if c.kind == ControllerKind::LdoSmc
            && e.kind == EstimatorKind::Differentiator
            && c.observer != ObserverKind::Paper
        {
            return Err(ConfigError::Invalid {
                key: "controller.observer",
                value: format!("{:?}", c.observer),
                allowed: "\"paper\" with estimator.kind = \"differentiator\" (no accelerometer)"
                    .into(),
            });
        }
        range("limits.v_max", self.limits.v_max, 1e-3, 2000.0)?;
        range(
            "limits.rate_max_per_s",
            self.limits.rate_max_per_s,
            1e-3,
            1e9,
        )?;
        let s = &self.supervisor;
        range_u(
            "supervisor.init_good_frames",
            s.init_good_frames.into(),
            1,
            10_000,
        )?;
        range_u(
            "supervisor.max_hold_cycles",
            s.max_hold_cycles.into(),
            0,
            100,
        )?;
        range_u(
            "supervisor.t_safe_us",
            s.t_safe_us,
            self.period_us,
            10_000_000,
        )?;
        range_u(
            "supervisor.recover_good_frames",
            s.recover_good_frames.into(),
            1,
            100_000,
        )?;
        range_u(
            "supervisor.max_frame_age_us",
            s.max_frame_age_us,
            1,
            1_000_000,
        )?;
        range_u(
            "supervisor.deadline_slack_us",
            s.deadline_slack_us,
            0,
            self.period_us,
        )?;
        range_u(
            "realtime.sched_fifo_priority",
            self.realtime.sched_fifo_priority.into(),
            0,
            99,
        )?;
        if let Some(a) = &self.actuator_compensation {
            a.build()?;
        }
        if c.kind == ControllerKind::LdoSmc {
            self.check_stability()?;
        }
        Ok(())
    }

    /// The configured compensator (None when absent, `kind = "none"` or invalid; call
    /// [`Self::validate`] first).
    pub fn compensation(&self) -> Option<DeadZoneInverse> {
        self.actuator_compensation
            .and_then(|a| a.build().ok().flatten())
    }

    fn check_stability(&self) -> Result<(), ConfigError> {
        let p = self.ldo_params();
        let dt = self.dt();
        let gr = (
            self.controller.gain_ratio_min,
            self.controller.gain_ratio_max,
        );
        let r = crate::stability::check_controller(&self.ldo_smc(), gr);
        if r.spectral_radius < 1.0 {
            return Ok(());
        }
        let why = if self.form() == ObserverForm::Paper {
            format!(
                ": eq (32) integrated at T makes d1_hat a filter with pole 1 - wT = {:.1}, \
                 outside the unit circle unless wT < 2 (here wT = {:.1}; at gain ratio {:.2})",
                1.0 - p.w * dt,
                p.w * dt,
                r.worst_gamma
            )
        } else {
            format!(" at actuator-gain ratio {:.2}", r.worst_gamma)
        };
        let suggestion = match crate::stability::max_stable_w(&p, self.form(), dt, gr, 1.0) {
            Some(w) => format!(
                "stable for w <= {w:.0} 1/s at this period (the paper-fit reading is w = 900, \
                 an observer pole of 900 rad/s), or a period <= {:.1} us for this w",
                max_stable_period_us(&p, self.form(), gr).unwrap_or(0.0)
            ),
            None => "no w is stable with these k1, S at this period".to_string(),
        };
        Err(ConfigError::Unstable {
            period_us: self.period_us,
            w: p.w,
            radius: r.spectral_radius,
            why,
            suggestion,
        })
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
        }
    }
}

/// Largest period [us] at which `p` is stable (bisection), `None` if not even at 0.1 us.
fn max_stable_period_us(p: &LdoSmcParams, form: ObserverForm, gr: (f64, f64)) -> Option<f64> {
    let ok = |us: f64| crate::stability::check(p, form, us * 1e-6, gr).spectral_radius < 1.0;
    let (mut lo, mut hi) = (0.1f64, 1000.0f64);
    if !ok(lo) {
        return None;
    }
    for _ in 0..40 {
        let mid = (lo * hi).sqrt();
        if ok(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Some(lo)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_validate_except_as_printed() {
        EcuConfig::car().validate().unwrap();
        EcuConfig::rig().validate().unwrap();
        let e = EcuConfig::car_as_printed().validate().unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("315000") && msg.contains("stable for w <="),
            "{msg}"
        );
        assert!(msg.contains("wT < 2"), "{msg}");
        println!("{msg}");
    }

    #[test]
    fn unknown_key_and_bad_value_are_named() {
        let e = EcuConfig::from_toml_str("[controller]\nwx = 3\n", "t.toml").unwrap_err();
        assert!(e.to_string().contains("wx"), "{e}");
        let e = EcuConfig::from_toml_str("[controller]\nk1 = -1.0\n", "t.toml").unwrap_err();
        let m = e.to_string();
        assert!(
            m.contains("controller.k1") && m.contains("-1") && m.contains("0 ..="),
            "{m}"
        );
    }

    #[test]
    fn internal_model_is_the_shipped_observer_and_its_keys_are_checked() {
        let car = EcuConfig::car();
        assert_eq!(car.controller.observer, ObserverKind::InternalModel);
        assert_eq!(car.ldo_smc().form(), ObserverForm::InternalModel);
        // Measurement noise from the accelerometer's data (density, band, step).
        let r = car.internal_model().r;
        assert!((r - InternalModel::accel_variance(1e-3, 500.0, 1e-4)).abs() < 1e-15);
        for (key, bad) in [
            ("observer_hop_damping", "0.0"),
            ("observer_hop_rad_s", "5000.0"),
            ("observer_q_drift", "-1.0"),
            ("observer_q_hop", "nan"),
        ] {
            let text = format!("[controller]\n{key} = {bad}\n");
            let e = EcuConfig::from_toml_str(&text, "t.toml").unwrap_err();
            assert!(e.to_string().contains(&format!("controller.{key}")), "{e}");
        }
        // A drift model far too fast for the hold interval is refused by the stability check.
        let e = EcuConfig::from_toml_str("[controller]\nobserver_q_drift = 1e12\n", "t.toml")
            .unwrap_err();
        assert!(matches!(e, ConfigError::Unstable { .. }), "{e}");
    }

    #[test]
    fn shipped_toml_files_are_the_presets() {
        let car = include_str!("../config/car.toml");
        assert_eq!(
            EcuConfig::from_toml_str(car, "car.toml").unwrap(),
            EcuConfig::car()
        );
        // rig.toml adds real-time settings for the bench PC; its control design is the preset's.
        let rig = EcuConfig::from_toml_str(include_str!("../config/rig.toml"), "rig.toml");
        let rig = rig.unwrap();
        assert_eq!(rig.controller, EcuConfig::rig().controller);
        assert_eq!(rig.estimator, EcuConfig::rig().estimator);
        assert_eq!(
            rig.actuator_compensation,
            EcuConfig::rig().actuator_compensation
        );
        // Shipped off: the paper's law alone; the car has no table.
        assert!(rig.compensation().is_none());
        assert!(EcuConfig::car().actuator_compensation.is_none());
    }

    #[test]
    fn actuator_compensation_is_validated_and_built() {
        let on = EcuConfig::rig().with_compensation_kind(CompensationKind::DeadZoneInverse);
        on.validate().unwrap();
        let inv = on.compensation().unwrap();
        assert_eq!(
            (inv.m(), inv.b_l(), inv.b_r(), inv.blend()),
            (1.8, -3.0, 2.0, 0.05)
        );
        assert_eq!(on.build_core().compensation, Some(inv));
        assert_eq!(EcuConfig::rig().build_core().compensation, None);
        let text = "[actuator_compensation]\nkind = \"dead-zone-inverse\"\nm = 1.5\nb_l = -1.0\nb_r = 0.5\n";
        let c = EcuConfig::from_toml_str(text, "t.toml").unwrap();
        assert_eq!(
            c.compensation().unwrap().blend(),
            0.05,
            "blend defaults to 0.05"
        );
        for (key, bad) in [
            ("m", "0.0"),
            ("m", "nan"),
            ("b_l", "1.0"),
            ("b_r", "-0.5"),
            ("b_r", "inf"),
            ("blend", "0.0"),
            ("blend", "-1.0"),
            ("adapt_gain", "1.5"),
            ("adapt_gain", "-0.1"),
            ("adapt_gain", "nan"),
        ] {
            let mut t = String::from("[actuator_compensation]\nkind = \"dead-zone-inverse\"\n");
            for (k, v) in [
                ("m", "1.8"),
                ("b_l", "-3.0"),
                ("b_r", "2.0"),
                ("blend", "0.05"),
                ("adapt_gain", "0.5"),
            ] {
                let v = if k == key { bad } else { v };
                t.push_str(&format!("{k} = {v}\n"));
            }
            let e = EcuConfig::from_toml_str(&t, "t.toml").unwrap_err();
            let msg = e.to_string();
            assert!(
                msg.contains(&format!("actuator_compensation.{key}")),
                "{msg}"
            );
        }
        // Bad values are refused even while the compensation is off.
        let e = EcuConfig::from_toml_str(
            "[actuator_compensation]\nkind = \"none\"\nm = -1.0\nb_l = -3.0\nb_r = 2.0\n",
            "t.toml",
        )
        .unwrap_err();
        assert!(e.to_string().contains("actuator_compensation.m"), "{e}");
        // Unknown keys and kinds are named; the bounds are required.
        let e = EcuConfig::from_toml_str(
            "[actuator_compensation]\nkind = \"dead-zone-inverse\"\nm = 1.8\nb_l = -3.0\nb_r = 2.0\nwidth = 1.0\n",
            "t.toml",
        )
        .unwrap_err();
        assert!(e.to_string().contains("width"), "{e}");
        let e = EcuConfig::from_toml_str(
            "[actuator_compensation]\nkind = \"inverse\"\nm = 1.8\nb_l = -3.0\nb_r = 2.0\n",
            "t.toml",
        )
        .unwrap_err();
        assert!(e.to_string().contains("inverse"), "{e}");
        let e = EcuConfig::from_toml_str(
            "[actuator_compensation]\nkind = \"dead-zone-inverse\"\nm = 1.8\nb_l = -3.0\n",
            "t.toml",
        )
        .unwrap_err();
        assert!(e.to_string().contains("b_r"), "{e}");
    }

    #[test]
    fn round_trips_through_toml() {
        let c = EcuConfig::rig();
        let t = toml::to_string(&c).unwrap();
        assert_eq!(EcuConfig::from_toml_str(&t, "x").unwrap(), c);
    }
}
