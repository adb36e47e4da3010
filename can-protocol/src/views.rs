//! Typed application view: what ECU, plant and rig code use. No bit math here: every value goes
//! through the generated f64 accessors (`*_phys`), every id through the generated specs.
//!
//! Encoding saturates each physical value to its DBC range (the DBC comments of D1Hat and Sigma
//! ask for that) and fails only on a non-finite value, so NaN never reaches the bus.

use crate::e2e::{CheckResult, CheckerConfig, E2eChecker, E2eSender};
use crate::frame::CanFrame;
use crate::messages as m;
use crate::spec::{MessageSpec, SignalError};
use embedded_can::Frame as _;

/// A message with a typed view.
pub trait AppMessage: Sized + Copy {
    /// The message's spec (from the DBC).
    const SPEC: &'static MessageSpec;
    /// Write every signal except the alive counter and CRC into `payload` (length = DLC).
    fn write_payload(&self, payload: &mut [u8]) -> Result<(), SignalError>;
    /// Decode without any E2E check. `None` if the length is wrong or an enum value is unknown.
    /// Application code should use [`Receiver::receive`] instead, which yields no data for a
    /// rejected frame.
    fn decode_unchecked(payload: &[u8]) -> Option<Self>;
    /// Encode with an explicit counter (and CRC if the message has one), no sender state.
    fn encode_with_counter(&self, counter: u8) -> Result<CanFrame, SignalError> {
        let mut frame = CanFrame::zeroed(Self::SPEC.can_id(), Self::SPEC.dlc);
        let p = frame.data_mut();
        self.write_payload(p)?;
        crate::e2e::protect(Self::SPEC, p, counter);
        Ok(frame)
    }
}

macro_rules! enum_u8 {
    ($(#[$doc:meta])* $name:ident { $($(#[$vdoc:meta])* $v:ident = $n:expr),* $(,)? }) => {
        $(#[$doc])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        #[repr(u8)]
        pub enum $name { $($(#[$vdoc])* $v = $n),* }
        impl $name {
            /// All values in order.
            pub const ALL: &'static [$name] = &[$($name::$v),*];
            /// From the raw value; `None` if unknown.
            pub fn from_raw(raw: u8) -> Option<Self> {
                match raw { $($n => Some($name::$v),)* _ => None }
            }
        }
        impl From<$name> for u8 {
            fn from(v: $name) -> u8 { v as u8 }
        }
    };
}

enum_u8!(
    /// ECU supervisor state (VAL_ table of `ActuatorCommand.EcuMode` and `EcuStatus.EcuState`).
    EcuMode {
        /// Starting up, no force.
        Init = 0,
        /// Control law active.
        Active = 1,
        /// Holding or extrapolating after bad data.
        Degraded = 2,
        /// Safe state, zero force.
        Safe = 3,
        /// Latched internal fault, zero force.
        Fault = 4,
    }
);

enum_u8!(
    /// Plant node state (VAL_ table of `PlantStatus.PlantState`).
    PlantState {
        /// Starting up.
        Init = 0,
        /// Running, applying commands.
        Running = 1,
        /// Command timeout: zero force.
        CmdTimeout = 2,
        /// Emergency stop.
        EStop = 3,
        /// Fault.
        Fault = 4,
        /// Stopped.
        Stopped = 5,
    }
);

enum_u8!(
    /// Why the ECU last entered SAFE or FAULT (VAL_ table of `EcuSafety.SafetyReason`).
    SafetyReason {
        /// Not in SAFE for a reason (ACTIVE, DEGRADED, INIT).
        None = 0,
        /// No good sensor frame within T_safe.
        SensorTimeout = 1,
        /// A plausibility check failed on a well-formed sensor frame.
        ImplausibleSensor = 2,
        /// A second sender on the sensor id.
        SecondSender = 3,
        /// ACTIVE/DEGRADED flapping above the allowed rate.
        StateFlapping = 4,
        /// The CAN controller went bus-off.
        BusOff = 5,
        /// Orderly stop.
        Shutdown = 6,
        /// Non-finite computation (FAULT).
        NonFinite = 7,
    }
);

fn enum_raw(v: f64) -> Option<u8> {
    u8::try_from(v as i64).ok()
}

/// `SprungSensors`: plant -> ECU every 1 ms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorSample {
    /// Sprung-mass displacement x1 (m).
    pub position_m: f64,
    /// Sprung-mass acceleration (m/s^2).
    pub accel_mps2: f64,
}

impl AppMessage for SensorSample {
    const SPEC: &'static MessageSpec = m::SprungSensors::SPEC;
    fn write_payload(&self, payload: &mut [u8]) -> Result<(), SignalError> {
        let mut msg = m::SprungSensors::zeroed();
        msg.set_sprung_position_phys_saturating(self.position_m)?;
        msg.set_sprung_accel_phys_saturating(self.accel_mps2)?;
        copy(payload, msg.raw());
        Ok(())
    }
    fn decode_unchecked(payload: &[u8]) -> Option<Self> {
        let msg = m::SprungSensors::try_from(payload).ok()?;
        Some(Self {
            position_m: msg.sprung_position_phys(),
            accel_mps2: msg.sprung_accel_phys(),
        })
    }
}

/// `ActuatorCommand`: ECU -> plant every 1 ms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// ECU supervisor state when the command was computed.
    pub mode: EcuMode,
    /// Alive counter of the sensor frame this command answers.
    pub sensor_counter_echo: u8,
    /// Control input v (paper's units) (N).
    pub v: f64,
}

impl AppMessage for Command {
    const SPEC: &'static MessageSpec = m::ActuatorCommand::SPEC;
    fn write_payload(&self, payload: &mut [u8]) -> Result<(), SignalError> {
        let mut msg = m::ActuatorCommand::zeroed();
        // Raw, no float round trip (the ECU's reaction path): both are integers in range by
        // construction (an enum of the VAL_ table; a 4-bit echo), which command_round_trips
        // checks for every value.
        msg.set_ecu_mode_raw_i64(i64::from(u8::from(self.mode)));
        msg.set_sensor_counter_echo_raw_i64(i64::from(self.sensor_counter_echo & 0x0F));
        msg.set_control_input_phys_saturating(self.v)?;
        copy(payload, msg.raw());
        Ok(())
    }
    fn decode_unchecked(payload: &[u8]) -> Option<Self> {
        let msg = m::ActuatorCommand::try_from(payload).ok()?;
        Some(Self {
            mode: EcuMode::from_raw(enum_raw(msg.ecu_mode_phys())?)?,
            sensor_counter_echo: msg.sensor_counter_echo_phys() as u8,
            v: msg.control_input_phys(),
        })
    }
}

/// `EcuStatus`: ECU -> all every 10 ms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EcuStatus {
    /// Supervisor state.
    pub state: EcuMode,
    /// No good sensor frame within T_safe.
    pub fault_sensor_timeout: bool,
    /// A sensor frame was rejected in the last period.
    pub fault_sensor_invalid: bool,
    /// Non-finite controller output (latched).
    pub fault_non_finite: bool,
    /// A cycle missed its deadline in the last period.
    pub fault_overrun: bool,
    /// A frame could not be queued in the last period.
    pub fault_tx_overflow: bool,
    /// Command saturated in the last period.
    pub fault_saturated: bool,
    /// Command rate limited in the last period.
    pub fault_rate_limited: bool,
    /// Held or extrapolated a cycle in the last period.
    pub fault_degraded: bool,
    /// Disturbance estimate d1_hat (m/s^2) (saturated to the DBC range on encode).
    pub d1_hat: f64,
    /// Sliding variable sigma (m/s) (saturated to the DBC range on encode).
    pub sigma: f64,
    /// Rejected sensor frames since start, mod 256.
    pub rejected_frames: u8,
    /// Overruns since start, mod 256.
    pub overruns: u8,
}

fn b(v: bool) -> f64 {
    if v {
        1.0
    } else {
        0.0
    }
}

impl AppMessage for EcuStatus {
    const SPEC: &'static MessageSpec = m::EcuStatus::SPEC;
    fn write_payload(&self, payload: &mut [u8]) -> Result<(), SignalError> {
        let mut msg = m::EcuStatus::zeroed();
        msg.set_ecu_state_phys_saturating(f64::from(u8::from(self.state)))?;
        msg.set_fault_sensor_timeout_phys_saturating(b(self.fault_sensor_timeout))?;
        msg.set_fault_sensor_invalid_phys_saturating(b(self.fault_sensor_invalid))?;
        msg.set_fault_non_finite_phys_saturating(b(self.fault_non_finite))?;
        msg.set_fault_overrun_phys_saturating(b(self.fault_overrun))?;
        msg.set_fault_tx_overflow_phys_saturating(b(self.fault_tx_overflow))?;
        msg.set_fault_saturated_phys_saturating(b(self.fault_saturated))?;
        msg.set_fault_rate_limited_phys_saturating(b(self.fault_rate_limited))?;
        msg.set_fault_degraded_phys_saturating(b(self.fault_degraded))?;
        msg.set_d1_hat_phys_saturating(self.d1_hat)?;
        msg.set_sigma_phys_saturating(self.sigma)?;
        msg.set_rejected_frames_phys_saturating(f64::from(self.rejected_frames))?;
        msg.set_overruns_phys_saturating(f64::from(self.overruns))?;
        copy(payload, msg.raw());
        Ok(())
    }
    fn decode_unchecked(payload: &[u8]) -> Option<Self> {
        let msg = m::EcuStatus::try_from(payload).ok()?;
        Some(Self {
            state: EcuMode::from_raw(enum_raw(msg.ecu_state_phys())?)?,
            fault_sensor_timeout: msg.fault_sensor_timeout_phys() != 0.0,
            fault_sensor_invalid: msg.fault_sensor_invalid_phys() != 0.0,
            fault_non_finite: msg.fault_non_finite_phys() != 0.0,
            fault_overrun: msg.fault_overrun_phys() != 0.0,
            fault_tx_overflow: msg.fault_tx_overflow_phys() != 0.0,
            fault_saturated: msg.fault_saturated_phys() != 0.0,
            fault_rate_limited: msg.fault_rate_limited_phys() != 0.0,
            fault_degraded: msg.fault_degraded_phys() != 0.0,
            d1_hat: msg.d1_hat_phys(),
            sigma: msg.sigma_phys(),
            rejected_frames: msg.rejected_frames_phys() as u8,
            overruns: msg.overruns_phys() as u8,
        })
    }
}

/// `EcuSafety`: ECU -> all at its DBC cycle time: the safety monitors (docs/SAFETY.md).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EcuSafety {
    /// Why SAFE (or FAULT) was last entered.
    pub reason: SafetyReason,
    /// Encoder and accelerometer disagree (innovation test).
    pub flag_innovation: bool,
    /// A sensor value changed faster than the car can move.
    pub flag_rate_of_change: bool,
    /// The accelerometer value is frozen.
    pub flag_frozen: bool,
    /// The command stayed saturated too long.
    pub flag_saturation_sustained: bool,
    /// A second sender on the sensor id.
    pub flag_second_sender: bool,
    /// ACTIVE/DEGRADED flapping.
    pub flag_flapping: bool,
    /// CAN controller error-passive or warning.
    pub flag_error_passive: bool,
    /// CAN controller bus-off.
    pub flag_bus_off: bool,
    /// Encoder innovation statistic (saturated to the DBC range on encode).
    pub innovation_position: f64,
    /// Accelerometer innovation statistic (saturated to the DBC range on encode).
    pub innovation_accel: f64,
    /// Counter conflicts in the second-sender window.
    pub sender_conflicts: u8,
    /// CAN error frames since start, mod 256.
    pub error_frames: u8,
    /// Controller restarts since start, mod 256.
    pub bus_restarts: u8,
    /// Plausibility detections since start, mod 256.
    pub plausibility_trips: u8,
}

impl AppMessage for EcuSafety {
    const SPEC: &'static MessageSpec = m::EcuSafety::SPEC;
    fn write_payload(&self, payload: &mut [u8]) -> Result<(), SignalError> {
        let mut msg = m::EcuSafety::zeroed();
        msg.set_safety_reason_phys_saturating(f64::from(u8::from(self.reason)))?;
        msg.set_flag_innovation_phys_saturating(b(self.flag_innovation))?;
        msg.set_flag_rate_of_change_phys_saturating(b(self.flag_rate_of_change))?;
        msg.set_flag_frozen_phys_saturating(b(self.flag_frozen))?;
        msg.set_flag_saturation_sustained_phys_saturating(b(self.flag_saturation_sustained))?;
        msg.set_flag_second_sender_phys_saturating(b(self.flag_second_sender))?;
        msg.set_flag_flapping_phys_saturating(b(self.flag_flapping))?;
        msg.set_flag_error_passive_phys_saturating(b(self.flag_error_passive))?;
        msg.set_flag_bus_off_phys_saturating(b(self.flag_bus_off))?;
        msg.set_innovation_position_phys_saturating(self.innovation_position)?;
        msg.set_innovation_accel_phys_saturating(self.innovation_accel)?;
        msg.set_sender_conflicts_phys_saturating(f64::from(self.sender_conflicts))?;
        msg.set_error_frames_phys_saturating(f64::from(self.error_frames))?;
        msg.set_bus_restarts_phys_saturating(f64::from(self.bus_restarts))?;
        msg.set_plausibility_trips_phys_saturating(f64::from(self.plausibility_trips))?;
        copy(payload, msg.raw());
        Ok(())
    }
    fn decode_unchecked(payload: &[u8]) -> Option<Self> {
        let msg = m::EcuSafety::try_from(payload).ok()?;
        Some(Self {
            reason: SafetyReason::from_raw(enum_raw(msg.safety_reason_phys())?)?,
            flag_innovation: msg.flag_innovation_phys() != 0.0,
            flag_rate_of_change: msg.flag_rate_of_change_phys() != 0.0,
            flag_frozen: msg.flag_frozen_phys() != 0.0,
            flag_saturation_sustained: msg.flag_saturation_sustained_phys() != 0.0,
            flag_second_sender: msg.flag_second_sender_phys() != 0.0,
            flag_flapping: msg.flag_flapping_phys() != 0.0,
            flag_error_passive: msg.flag_error_passive_phys() != 0.0,
            flag_bus_off: msg.flag_bus_off_phys() != 0.0,
            innovation_position: msg.innovation_position_phys(),
            innovation_accel: msg.innovation_accel_phys(),
            sender_conflicts: msg.sender_conflicts_phys() as u8,
            error_frames: msg.error_frames_phys() as u8,
            bus_restarts: msg.bus_restarts_phys() as u8,
            plausibility_trips: msg.plausibility_trips_phys() as u8,
        })
    }
}

/// `EcuStats`: ECU -> all every 100 ms. Counters saturate at 65535 on encode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct EcuStats {
    /// Supervisor state transitions since start.
    pub state_transitions: u16,
    /// Rejected sensor frames since start.
    pub rejected_total: u16,
    /// Overruns since start.
    pub overruns_total: u16,
    /// Frames dropped on a full transmit queue since start.
    pub tx_dropped: u16,
}

impl AppMessage for EcuStats {
    const SPEC: &'static MessageSpec = m::EcuStats::SPEC;
    fn write_payload(&self, payload: &mut [u8]) -> Result<(), SignalError> {
        let mut msg = m::EcuStats::zeroed();
        msg.set_state_transitions_phys_saturating(f64::from(self.state_transitions))?;
        msg.set_rejected_total_phys_saturating(f64::from(self.rejected_total))?;
        msg.set_overruns_total_phys_saturating(f64::from(self.overruns_total))?;
        msg.set_tx_dropped_phys_saturating(f64::from(self.tx_dropped))?;
        copy(payload, msg.raw());
        Ok(())
    }
    fn decode_unchecked(payload: &[u8]) -> Option<Self> {
        let msg = m::EcuStats::try_from(payload).ok()?;
        Some(Self {
            state_transitions: msg.state_transitions_phys() as u16,
            rejected_total: msg.rejected_total_phys() as u16,
            overruns_total: msg.overruns_total_phys() as u16,
            tx_dropped: msg.tx_dropped_phys() as u16,
        })
    }
}

/// `EcuLatency`: ECU -> all every 1000 ms, the reaction-time percentiles since start \[us\].
/// Values saturate at the signal's maximum on encode.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EcuLatency {
    /// Median.
    pub p50_us: f64,
    /// 99th percentile.
    pub p99_us: f64,
    /// 99.9th percentile.
    pub p999_us: f64,
    /// Largest.
    pub max_us: f64,
}

impl AppMessage for EcuLatency {
    const SPEC: &'static MessageSpec = m::EcuLatency::SPEC;
    fn write_payload(&self, payload: &mut [u8]) -> Result<(), SignalError> {
        let mut msg = m::EcuLatency::zeroed();
        msg.set_reaction_p50_phys_saturating(self.p50_us)?;
        msg.set_reaction_p99_phys_saturating(self.p99_us)?;
        msg.set_reaction_p999_phys_saturating(self.p999_us)?;
        msg.set_reaction_max_phys_saturating(self.max_us)?;
        copy(payload, msg.raw());
        Ok(())
    }
    fn decode_unchecked(payload: &[u8]) -> Option<Self> {
        let msg = m::EcuLatency::try_from(payload).ok()?;
        Some(Self {
            p50_us: msg.reaction_p50_phys(),
            p99_us: msg.reaction_p99_phys(),
            p999_us: msg.reaction_p999_phys(),
            max_us: msg.reaction_max_phys(),
        })
    }
}

/// `PlantStatus`: plant -> all every 10 ms.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlantStatus {
    /// Plant node state.
    pub state: PlantState,
    /// No valid command within the timeout.
    pub flag_cmd_timeout: bool,
    /// A command was rejected in the last period.
    pub flag_cmd_invalid: bool,
    /// A second command sender was detected.
    pub flag_spoof_detected: bool,
    /// Emergency stop active or latched.
    pub flag_e_stop: bool,
    /// Actuator force saturated in the last period.
    pub flag_actuator_saturated: bool,
    /// Travel limit reached.
    pub flag_travel_limit: bool,
    /// Current or voltage limit reached.
    pub flag_current_limit: bool,
    /// Real-time deadline missed in the last period.
    pub flag_deadline_miss: bool,
    /// Rejected commands since start, mod 256.
    pub rejected_commands: u8,
    /// Deadline misses since start, mod 256.
    pub deadline_misses: u8,
    /// CAN controller error-passive or warning in the last period.
    pub flag_error_passive: bool,
    /// CAN controller bus-off.
    pub flag_bus_off: bool,
    /// The road input has been still for at least 1 s.
    pub flag_stationary: bool,
    /// CAN error frames since start, mod 256.
    pub error_frames: u8,
}

impl AppMessage for PlantStatus {
    const SPEC: &'static MessageSpec = m::PlantStatus::SPEC;
    fn write_payload(&self, payload: &mut [u8]) -> Result<(), SignalError> {
        let mut msg = m::PlantStatus::zeroed();
        msg.set_plant_state_phys_saturating(f64::from(u8::from(self.state)))?;
        msg.set_flag_cmd_timeout_phys_saturating(b(self.flag_cmd_timeout))?;
        msg.set_flag_cmd_invalid_phys_saturating(b(self.flag_cmd_invalid))?;
        msg.set_flag_spoof_detected_phys_saturating(b(self.flag_spoof_detected))?;
        msg.set_flag_e_stop_phys_saturating(b(self.flag_e_stop))?;
        msg.set_flag_actuator_saturated_phys_saturating(b(self.flag_actuator_saturated))?;
        msg.set_flag_travel_limit_phys_saturating(b(self.flag_travel_limit))?;
        msg.set_flag_current_limit_phys_saturating(b(self.flag_current_limit))?;
        msg.set_flag_deadline_miss_phys_saturating(b(self.flag_deadline_miss))?;
        msg.set_rejected_commands_phys_saturating(f64::from(self.rejected_commands))?;
        msg.set_deadline_misses_phys_saturating(f64::from(self.deadline_misses))?;
        msg.set_flag_error_passive_phys_saturating(b(self.flag_error_passive))?;
        msg.set_flag_bus_off_phys_saturating(b(self.flag_bus_off))?;
        msg.set_flag_stationary_phys_saturating(b(self.flag_stationary))?;
        msg.set_error_frames_phys_saturating(f64::from(self.error_frames))?;
        copy(payload, msg.raw());
        Ok(())
    }
    fn decode_unchecked(payload: &[u8]) -> Option<Self> {
        let msg = m::PlantStatus::try_from(payload).ok()?;
        Some(Self {
            state: PlantState::from_raw(enum_raw(msg.plant_state_phys())?)?,
            flag_cmd_timeout: msg.flag_cmd_timeout_phys() != 0.0,
            flag_cmd_invalid: msg.flag_cmd_invalid_phys() != 0.0,
            flag_spoof_detected: msg.flag_spoof_detected_phys() != 0.0,
            flag_e_stop: msg.flag_e_stop_phys() != 0.0,
            flag_actuator_saturated: msg.flag_actuator_saturated_phys() != 0.0,
            flag_travel_limit: msg.flag_travel_limit_phys() != 0.0,
            flag_current_limit: msg.flag_current_limit_phys() != 0.0,
            flag_deadline_miss: msg.flag_deadline_miss_phys() != 0.0,
            rejected_commands: msg.rejected_commands_phys() as u8,
            deadline_misses: msg.deadline_misses_phys() as u8,
            flag_error_passive: msg.flag_error_passive_phys() != 0.0,
            flag_bus_off: msg.flag_bus_off_phys() != 0.0,
            flag_stationary: msg.flag_stationary_phys() != 0.0,
            error_frames: msg.error_frames_phys() as u8,
        })
    }
}

/// `UnsprungMonitor`: plant -> tester every 100 ms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UnsprungMonitor {
    /// Unsprung-mass displacement x3 (m).
    pub unsprung_position_m: f64,
    /// Unsprung-mass velocity x4 (m/s).
    pub unsprung_velocity_mps: f64,
    /// Road height z_r (m).
    pub road_height_m: f64,
}

impl AppMessage for UnsprungMonitor {
    const SPEC: &'static MessageSpec = m::UnsprungMonitor::SPEC;
    fn write_payload(&self, payload: &mut [u8]) -> Result<(), SignalError> {
        let mut msg = m::UnsprungMonitor::zeroed();
        msg.set_unsprung_position_phys_saturating(self.unsprung_position_m)?;
        msg.set_unsprung_velocity_phys_saturating(self.unsprung_velocity_mps)?;
        msg.set_road_height_phys_saturating(self.road_height_m)?;
        copy(payload, msg.raw());
        Ok(())
    }
    fn decode_unchecked(payload: &[u8]) -> Option<Self> {
        let msg = m::UnsprungMonitor::try_from(payload).ok()?;
        Some(Self {
            unsprung_position_m: msg.unsprung_position_phys(),
            unsprung_velocity_mps: msg.unsprung_velocity_phys(),
            road_height_m: msg.road_height_phys(),
        })
    }
}

fn copy(dst: &mut [u8], src: &[u8]) {
    let n = dst.len().min(src.len());
    dst[..n].copy_from_slice(&src[..n]);
}

/// Sender of one message type: owns its alive counter, fills counter and CRC.
#[derive(Debug, Clone)]
pub struct Sender<T: AppMessage> {
    e2e: E2eSender,
    _t: core::marker::PhantomData<T>,
}

impl<T: AppMessage> Default for Sender<T> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: AppMessage> Sender<T> {
    /// Sender starting at counter 0.
    pub fn new() -> Self {
        Self {
            e2e: E2eSender::new(T::SPEC),
            _t: core::marker::PhantomData,
        }
    }
    /// Counter the next frame will carry.
    pub fn next_counter(&self) -> u8 {
        self.e2e.next_counter()
    }
    /// Encode `value` (saturated to the DBC ranges), set counter and CRC, advance the counter.
    /// Fails (counter not advanced) only on a non-finite value.
    pub fn encode(&mut self, value: &T) -> Result<CanFrame, SignalError> {
        let frame = value.encode_with_counter(self.e2e.next_counter())?;
        self.e2e.advance();
        Ok(frame)
    }
}

/// What a [`Receiver`] returns: the check result and the data only if accepted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Received<T> {
    /// Verdict and stream status.
    pub check: CheckResult,
    /// `Some` only when `check.accepted`.
    pub value: Option<T>,
}

/// Receiver of one message type: E2E check + decode in one call.
#[derive(Debug, Clone)]
pub struct Receiver<T: AppMessage> {
    checker: E2eChecker,
    _t: core::marker::PhantomData<T>,
}

impl<T: AppMessage> Default for Receiver<T> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: AppMessage> Receiver<T> {
    /// Receiver with default tolerances ([`CheckerConfig::for_spec`]).
    pub fn new() -> Self {
        Self {
            checker: E2eChecker::new(T::SPEC),
            _t: core::marker::PhantomData,
        }
    }
    /// Receiver with explicit tolerances.
    pub fn with_config(cfg: CheckerConfig) -> Self {
        Self {
            checker: E2eChecker::with_config(T::SPEC, cfg),
            _t: core::marker::PhantomData,
        }
    }
    /// Check and decode a payload received at `now_us`. Never panics.
    pub fn receive(&mut self, payload: &[u8], now_us: u64) -> Received<T> {
        let mut check = self.checker.check(payload, now_us);
        let value = if check.accepted {
            T::decode_unchecked(payload)
        } else {
            None
        };
        if check.accepted && value.is_none() {
            // Cannot happen after the range check (enums are range-checked); reject whole anyway.
            check.accepted = false;
        }
        Received { check, value }
    }
    /// Check and decode a frame (its id is not checked here: route by id first).
    pub fn receive_frame(&mut self, frame: &CanFrame, now_us: u64) -> Received<T> {
        self.receive(frame.data(), now_us)
    }
    /// Stream status at `now_us` (`NoData`, `Valid`, `Invalid`, `TimedOut`).
    pub fn status(&self, now_us: u64) -> crate::MessageStatus {
        self.checker.status(now_us)
    }
    /// The underlying checker (status, timeout, stats).
    pub fn checker(&self) -> &E2eChecker {
        &self.checker
    }
    /// Mutable access to the checker (e.g. `reset`).
    pub fn checker_mut(&mut self) -> &mut E2eChecker {
        &mut self.checker
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn val_table(spec: &MessageSpec, signal: &str) -> Vec<(i64, &'static str)> {
        spec.signal(signal).unwrap().values.to_vec()
    }

    #[test]
    fn enums_match_dbc_val_tables() {
        let norm = |s: &str| s.replace('_', "").to_lowercase();
        for (spec, sig) in [
            (m::ActuatorCommand::SPEC, "EcuMode"),
            (m::EcuStatus::SPEC, "EcuState"),
        ] {
            let t = val_table(spec, sig);
            assert_eq!(t.len(), EcuMode::ALL.len());
            for (v, label) in t {
                let e = EcuMode::from_raw(v as u8).unwrap();
                assert_eq!(norm(&format!("{e:?}")), norm(label));
            }
        }
        let t = val_table(m::EcuSafety::SPEC, "SafetyReason");
        assert_eq!(t.len(), SafetyReason::ALL.len());
        for (v, label) in t {
            let e = SafetyReason::from_raw(v as u8).unwrap();
            assert_eq!(norm(&format!("{e:?}")), norm(label));
        }
        let t = val_table(m::PlantStatus::SPEC, "PlantState");
        assert_eq!(t.len(), PlantState::ALL.len());
        for (v, label) in t {
            let e = PlantState::from_raw(v as u8).unwrap();
            assert_eq!(norm(&format!("{e:?}")), norm(label));
        }
    }

    #[test]
    fn sender_receiver_round_trip() {
        let mut tx = Sender::<Command>::new();
        let mut rx = Receiver::<Command>::new();
        for i in 0..40u8 {
            let c = Command {
                mode: EcuMode::Active,
                sensor_counter_echo: i % 16,
                v: f64::from(i) * 10.001 - 200.0,
            };
            let f = tx.encode(&c).unwrap();
            let r = rx.receive_frame(&f, u64::from(i) * 1000);
            let got = r.value.expect("accepted");
            assert_eq!(got.mode, c.mode);
            assert_eq!(got.sensor_counter_echo, c.sensor_counter_echo);
            assert!((got.v - c.v).abs() <= 0.001 + 1e-9);
        }
        // A corrupted frame yields no value.
        let mut f = tx
            .encode(&Command {
                mode: EcuMode::Safe,
                sensor_counter_echo: 0,
                v: 0.0,
            })
            .unwrap();
        f.data_mut()[2] ^= 1;
        let r = rx.receive_frame(&f, 50_000);
        assert_eq!(r.check.verdict, crate::Verdict::CrcError);
        assert!(r.value.is_none());
    }

    #[test]
    fn encode_saturates_and_rejects_nan() {
        let f = SensorSample {
            position_m: 1.0,
            accel_mps2: -100.0,
        }
        .encode_with_counter(0)
        .unwrap();
        let s = SensorSample::decode_unchecked(embedded_can::Frame::data(&f)).unwrap();
        assert_eq!((s.position_m, s.accel_mps2), (0.25, -13.0));
        let e = SensorSample {
            position_m: f64::NAN,
            accel_mps2: 0.0,
        }
        .encode_with_counter(0);
        assert!(matches!(
            e,
            Err(SignalError::NonFinite {
                signal: "SprungPosition",
                ..
            })
        ));
        let mut tx = Sender::<SensorSample>::new();
        assert!(tx
            .encode(&SensorSample {
                position_m: 0.0,
                accel_mps2: f64::INFINITY
            })
            .is_err());
        assert_eq!(
            tx.next_counter(),
            0,
            "a failed encode does not consume a counter"
        );
    }

    #[test]
    fn rounds_to_nearest_not_truncate() {
        let mut msg = m::SprungSensors::zeroed();
        msg.set_sprung_position_phys(0.0000039).unwrap(); // 1.95 steps -> 2
        assert_eq!(msg.sprung_position_raw_val(), 2);
        msg.set_sprung_position_phys(-0.0000039).unwrap();
        assert_eq!(msg.sprung_position_raw_val(), -2);
        assert!(msg.set_sprung_position_phys(0.2500011).is_err());
        assert!(
            msg.set_sprung_position_phys(0.2500009).is_ok(),
            "within half a step of the max"
        );
        assert_eq!(msg.sprung_position_phys(), 0.25);
    }

    #[test]
    fn all_views_round_trip() {
        let st = EcuStatus {
            state: EcuMode::Degraded,
            fault_sensor_timeout: true,
            fault_sensor_invalid: false,
            fault_non_finite: true,
            fault_overrun: false,
            fault_tx_overflow: true,
            fault_saturated: false,
            fault_rate_limited: true,
            fault_degraded: true,
            d1_hat: -12.345,
            sigma: 0.12345,
            rejected_frames: 200,
            overruns: 7,
        };
        let f = st.encode_with_counter(9).unwrap();
        assert_eq!(
            EcuStatus::decode_unchecked(embedded_can::Frame::data(&f)),
            Some(st)
        );
        let ps = PlantStatus {
            state: PlantState::EStop,
            flag_cmd_timeout: false,
            flag_cmd_invalid: true,
            flag_spoof_detected: false,
            flag_e_stop: true,
            flag_actuator_saturated: false,
            flag_travel_limit: true,
            flag_current_limit: false,
            flag_deadline_miss: true,
            rejected_commands: 3,
            deadline_misses: 250,
            flag_error_passive: true,
            flag_bus_off: false,
            flag_stationary: true,
            error_frames: 17,
        };
        let f = ps.encode_with_counter(1).unwrap();
        assert_eq!(
            PlantStatus::decode_unchecked(embedded_can::Frame::data(&f)),
            Some(ps)
        );
        let sf = EcuSafety {
            reason: SafetyReason::SecondSender,
            flag_innovation: true,
            flag_rate_of_change: false,
            flag_frozen: true,
            flag_saturation_sustained: false,
            flag_second_sender: true,
            flag_flapping: false,
            flag_error_passive: true,
            flag_bus_off: false,
            innovation_position: 12.5,
            innovation_accel: 0.5,
            sender_conflicts: 9,
            error_frames: 200,
            bus_restarts: 2,
            plausibility_trips: 1,
        };
        let f = sf.encode_with_counter(4).unwrap();
        assert_eq!(
            EcuSafety::decode_unchecked(embedded_can::Frame::data(&f)),
            Some(sf)
        );
        let es = EcuStats {
            state_transitions: 1,
            rejected_total: 65535,
            overruns_total: 3,
            tx_dropped: 4,
        };
        let f = es.encode_with_counter(0).unwrap();
        assert_eq!(
            EcuStats::decode_unchecked(embedded_can::Frame::data(&f)),
            Some(es)
        );
        let um = UnsprungMonitor {
            unsprung_position_m: -0.1,
            unsprung_velocity_mps: 1.2345,
            road_height_m: 0.05,
        };
        let f = um.encode_with_counter(0).unwrap();
        let got = UnsprungMonitor::decode_unchecked(embedded_can::Frame::data(&f)).unwrap();
        assert!((got.unsprung_position_m + 0.1).abs() < 1.1e-6);
        assert!((got.unsprung_velocity_mps - 1.2345).abs() < 0.51e-4);
        assert!((got.road_height_m - 0.05).abs() < 1.1e-6);
    }
}
