//! The configuration's schema: serde types of every table. Unknown keys are errors; a key
//! left out takes the car preset's value (`ecu/config/car.toml`, see [`super::presets`]), or
//! for the bus timing the DBC's.

use can_protocol::{AppMessage as _, SensorSample};
use serde::{Deserialize, Serialize};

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
    /// (drift plus wheel-hop oscillator), see [`crate::controller::InternalModel`].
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
#[serde(deny_unknown_fields)]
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
    /// Internal-model observer: schedule both intensities on the road's severity
    /// ([`crate::controller::SeveritySchedule`]); off reproduces the fixed filter.
    pub observer_schedule: bool,
    /// Severity schedule: lowest oscillator intensity [(m/s^4)^2/Hz].
    pub observer_q_min: f64,
    /// Severity schedule: highest oscillator intensity [(m/s^4)^2/Hz].
    pub observer_q_max: f64,
    /// Severity schedule: averaging time constant of the road's band power [s].
    pub observer_severity_s: f64,
    /// Skyhook damping [N s/m] (skyhook only).
    pub skyhook_c: f64,
    /// Actuator-gain ratio range over which stability is required.
    pub gain_ratio_min: f64,
    /// Upper end of that range.
    pub gain_ratio_max: f64,
}

/// `[estimator]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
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

/// `[limits]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LimitsConfig {
    /// |v| limit.
    pub v_max: f64,
    /// |dv/dt| limit [1/s].
    pub rate_max_per_s: f64,
}

/// `[supervisor]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SupervisorToml {
    /// N.
    pub init_good_frames: u32,
    /// K.
    pub max_hold_cycles: u32,
    /// T_safe [us]; default SprungSensors' `E2ETimeoutMs`.
    #[serde(default = "default_t_safe_us")]
    pub t_safe_us: u64,
    /// M.
    pub recover_good_frames: u32,
    /// A sensor frame older than this when processed is stale and rejected [us].
    pub max_frame_age_us: u64,
    /// A cycle counts as missed when no good frame arrived within period + this [us].
    pub deadline_slack_us: u64,
}

/// `[monitor]`: plausibility, second-sender and flapping monitors (docs/SAFETY.md).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MonitorToml {
    /// Plausibility monitor on (the second-sender and flapping checks have their own switches).
    pub plausibility: bool,
    /// Averaged normalised innovation squared above which the sensors disagree.
    pub innovation_threshold: f64,
    /// Averaging time constant of the innovation statistic [frames].
    pub innovation_time_constant_frames: f64,
    /// Frames after a (re)start of the estimator before its innovation is judged.
    pub settle_frames: u32,
    /// Fastest plausible sprung-mass speed [m/s].
    pub max_position_rate_mps: f64,
    /// Largest plausible acceleration change between consecutive frames [m/s^2].
    pub max_accel_step_mps2: f64,
    /// Frames the accelerometer may repeat bit for bit (0 = off; judged only while its recent
    /// variation makes repeats implausible: [`crate::monitor::FROZEN_MIN_STEPS`]).
    pub frozen_frames: u32,
    /// Longest time the command may stay at its saturation limit [ms].
    pub saturation_max_ms: u64,
    /// A plausibility detection holds SAFE until restart.
    pub latch_until_restart: bool,
    /// Clean time that releases a plausibility detection [ms] (without
    /// `latch_until_restart`).
    pub recover_ms: u64,
    /// Second-sender window [frames] (1-64).
    pub sender_window: u8,
    /// Counter conflicts in the window that mean a second sender (0 = off).
    pub sender_conflicts: u8,
    /// A sensor frame sooner than this after the previous one is a conflict [us] (0 = off;
    /// only for real-time timing: in lockstep frames follow as fast as the nodes answer).
    pub sender_min_interval_us: u64,
    /// Frames without a conflict that release a second-sender detection.
    pub sender_clear_frames: u32,
    /// ACTIVE -> DEGRADED transitions per 100 ms above which SAFE is held (0 = off).
    pub max_degrades_per_100ms: u32,
    /// Time without flapping that releases the flapping hold [ms].
    pub flap_clear_ms: u64,
    /// Time to ramp a full-scale command to zero on a monitor's SAFE [ms] (0 = a step).
    pub safe_ramp_ms: f64,
}

/// `[realtime]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealtimeConfig {
    /// SCHED_FIFO priority (1-99), 0 = normal scheduling.
    pub sched_fifo_priority: u8,
    /// Lock memory (mlockall).
    pub mlockall: bool,
    /// Pin the control thread to this CPU (absent: the scheduler chooses).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cpu: Option<u16>,
    /// How the control thread waits for a sensor frame until its deadline.
    #[serde(default)]
    pub receive: ReceiveWait,
}

/// `[realtime] receive`: the control thread's wait (can-transport's `DeadlineWait`; what each
/// costs: `tests/python/tools/echo_paths.py`, docs/LATENCY.md).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum ReceiveWait {
    /// A blocking read that a per-thread timer signal interrupts at the deadline: one system
    /// call and one wake-up per frame.
    #[default]
    SignalledRead,
    /// `ppoll` to the deadline, then a read.
    Ppoll,
}

/// Which actuator pre-compensation runs after the law (`[actuator_compensation] kind`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum CompensationKind {
    /// None: the limited law command is sent as it is.
    #[default]
    None,
    /// Dead-zone inverse ([`crate::compensation::DeadZoneInverse`]) with the table's m, b_l, b_r, blend.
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
    /// ([`crate::compensation::JumpAdaptation`]; 0 = fixed bounds, the default; at most 1).
    #[serde(default)]
    pub adapt_gain: f64,
}

/// The whole configuration file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EcuConfig {
    /// ECU period [us]; default SprungSensors' `GenMsgCycleTime` (the sensor frame period).
    #[serde(default = "default_period_us")]
    pub period_us: u64,
    /// Controller.
    pub controller: ControllerConfig,
    /// Estimator.
    pub estimator: EstimatorConfig,
    /// Command limits.
    pub limits: LimitsConfig,
    /// Supervisor.
    pub supervisor: SupervisorToml,
    /// Safety monitors.
    pub monitor: MonitorToml,
    /// Real-time options.
    pub realtime: RealtimeConfig,
    /// Actuator pre-compensation after the law (optional table; absent = none).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub actuator_compensation: Option<ActuatorCompensationConfig>,
}

fn default_period_us() -> u64 {
    SensorSample::SPEC.cycle_time_us()
}

fn default_t_safe_us() -> u64 {
    SensorSample::SPEC.timeout_us()
}
