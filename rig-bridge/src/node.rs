//! The bridge node (sans-IO): the PLANT node of the DBC on top of any [`crate::bench::Bench`].
//!
//! Per bus cycle the shell calls, in order:
//! 1. [`BridgeNode::sense`] with the bench sample: returns the `SprungSensors` frame;
//! 2. [`BridgeNode::on_frame`] for every received frame (the ECU's `ActuatorCommand`
//!    answering that sensor frame, in lockstep within the same cycle);
//! 3. [`BridgeNode::actuate`]: applies the latest valid command through the emulated
//!    non-ideality (the paper's Section 6 introduces dead-zone and hysteresis in logic), the
//!    safety rules and the force-to-drive mapping; runs the road servo's position loop;
//!    returns the [`BenchDrive`] to write and the status frames that are due
//!    (`PlantStatus` every 10 ms, `UnsprungMonitor` every 100 ms).
//!
//! [`BridgeNode::on_bus_error`] takes the CAN controller's error reports whenever they come:
//! bus-off is motor off through the safety rules until the restart and a later valid command;
//! `PlantStatus` carries FlagErrorPassive, FlagBusOff and ErrorFrames.
//!
//! The node reads no clock: time is `now_us` [us].

use crate::bench::{BenchDrive, BenchSample, MotorDrive};
use crate::calibration::{ActuatorModel, Calibration, DriveMode};
use crate::drive::{DriveReport, ForceDrive};
use crate::road_servo::{RoadServoLoop, ServoStep};
use crate::safety::{RigState, Safety, SafetyInputs, SafetyVerdict};
use can_protocol::{
    AppMessage, BusErrorReport, BusEvent, BusHealth, CanFrame, Command, EcuMode, PlantState,
    PlantStatus, Receiver, RxFrame, SecondSenderDetector, Sender, SenderCheckConfig, SensorSample,
    UnsprungMonitor,
};
use plant_emulator::actuator::{Actuator, ActuatorConfig, ActuatorModel as _};
use plant_emulator::road::{Road, RoadSample};

/// Period of `PlantStatus` [us] (DBC `GenMsgCycleTime`).
pub const STATUS_PERIOD_US: u64 = PlantStatus::SPEC.cycle_time_us();
/// Period of `UnsprungMonitor` [us] (DBC `GenMsgCycleTime`).
pub const MONITOR_PERIOD_US: u64 = UnsprungMonitor::SPEC.cycle_time_us();

/// Up to four frames out of one call, no heap.
#[derive(Debug, Clone, Copy)]
pub struct Frames {
    buf: [CanFrame; 4],
    len: usize,
}

impl Default for Frames {
    fn default() -> Self {
        Self {
            buf: [CanFrame::zeroed(SensorSample::SPEC.can_id(), 0); 4],
            len: 0,
        }
    }
}

impl Frames {
    /// Appends `f` (a full set keeps its four).
    pub fn push(&mut self, f: CanFrame) {
        if self.len < self.buf.len() {
            self.buf[self.len] = f;
            self.len += 1;
        }
    }
    /// Number of frames.
    pub fn len(&self) -> usize {
        self.len
    }
    /// No frames.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    /// The frames in send order.
    pub fn iter(&self) -> impl Iterator<Item = &CanFrame> {
        self.buf[..self.len].iter()
    }
}

impl AsRef<[CanFrame]> for Frames {
    fn as_ref(&self) -> &[CanFrame] {
        &self.buf[..self.len]
    }
}

/// What one [`BridgeNode::actuate`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Actuation {
    /// Write this to the bench.
    pub drive: BenchDrive,
    /// Control input v applied to the emulated actuator logic (0 when the motor is off).
    pub v_applied: f64,
    /// Force demand N(v) [N] (0 when the motor is off).
    pub force_demand_n: f64,
    /// Safety verdict.
    pub verdict: SafetyVerdict,
    /// Suspension motor drive mapping.
    pub drive_report: DriveReport,
    /// Road servo loop.
    pub servo: ServoStep,
}

/// Road played on the road servo.
pub enum RoadPlay {
    /// Hold the road plate at its start position.
    Hold,
    /// Play this profile from the node's first cycle (t = 0).
    Profile(Box<dyn Road>),
}

/// The bridge node.
pub struct BridgeNode {
    cal: Calibration,
    cycle_s: f64,
    drive: ForceDrive,
    road_drive: ForceDrive,
    safety: Safety,
    servo: RoadServoLoop,
    actuator: Actuator,
    road: RoadPlay,
    stillness: plant_emulator::road::Stillness,
    stationary: bool,
    cmd_rx: Receiver<Command>,
    sensor_tx: Sender<SensorSample>,
    status_tx: Sender<PlantStatus>,
    monitor_tx: Sender<UnsprungMonitor>,
    zero: Option<[i64; 3]>,
    start_us: Option<u64>,
    last_cmd: Option<Command>,
    last_v: f64,
    defl_prev: Option<f64>,
    defl_rate: f64,
    x3_prev: Option<f64>,
    x3_rate: f64,
    last_sample: BenchSample,
    last_drive: BenchDrive,
    rejected_total: u32,
    rejected_in_period: bool,
    spoof: SecondSenderDetector,
    saturated_in_period: bool,
    deadline_misses: u32,
    deadline_miss_in_period: bool,
    next_status_us: u64,
    next_monitor_us: u64,
    last_verdict: Option<SafetyVerdict>,
    last_sensor_counter: Option<u8>,
    last_sensor: Option<SensorSample>,
    /// Bit c set: a SprungSensors frame with alive counter c was sent for this cycle.
    cycle_counters: u16,
    answered: bool,
    bus: BusHealth,
}

/// Cut-off of the relative-velocity filter used for back-EMF compensation and the current
/// model [Hz].
pub const REL_VELOCITY_FILTER_HZ: f64 = 30.0;

impl BridgeNode {
    /// A node for validated `cal`, bus period `cycle_us` [us], playing `road`.
    pub fn new(cal: Calibration, cycle_us: u64, road: RoadPlay) -> BridgeNode {
        let actuator_cfg = match cal.actuator_model {
            ActuatorModel::Ideal => ActuatorConfig::ideal(1.8),
            ActuatorModel::DeadZone => ActuatorConfig::paper_dead_zone(),
            ActuatorModel::Hysteresis => ActuatorConfig::paper_hysteresis(),
        };
        let actuator = actuator_cfg
            .build()
            .expect("the paper's actuator presets are valid");
        let l = &cal.limits;
        let d = &cal.drive;
        BridgeNode {
            drive: {
                let fd = ForceDrive::new(
                    cal.motor,
                    d.supply_voltage_v,
                    l.voltage_v,
                    l.current_a,
                    d.back_emf_compensation,
                );
                match d.mode {
                    DriveMode::Voltage => fd,
                    DriveMode::Current => fd.current_mode(d.current_full_scale_a),
                }
            },
            road_drive: ForceDrive::new(
                cal.road_servo.motor,
                d.supply_voltage_v,
                l.voltage_v,
                cal.road_servo.current_limit_a,
                true,
            ),
            safety: Safety::new(&cal.limits),
            servo: RoadServoLoop::new(&cal.road_servo),
            actuator,
            road,
            stillness: plant_emulator::road::Stillness::default(),
            stationary: false,
            cmd_rx: Receiver::new(),
            sensor_tx: Sender::new(),
            status_tx: Sender::new(),
            monitor_tx: Sender::new(),
            zero: None,
            start_us: None,
            last_cmd: None,
            last_v: 0.0,
            defl_prev: None,
            defl_rate: 0.0,
            x3_prev: None,
            x3_rate: 0.0,
            last_sample: BenchSample::default(),
            last_drive: BenchDrive::OFF,
            rejected_total: 0,
            rejected_in_period: false,
            spoof: SecondSenderDetector::new(SenderCheckConfig::DEFAULT),
            saturated_in_period: false,
            deadline_misses: 0,
            deadline_miss_in_period: false,
            next_status_us: 0,
            next_monitor_us: 0,
            last_verdict: None,
            last_sensor_counter: None,
            last_sensor: None,
            cycle_counters: 0,
            answered: false,
            bus: BusHealth::new(),
            cycle_s: cycle_us as f64 * 1e-6,
            cal,
        }
    }

    /// The calibration.
    pub fn calibration(&self) -> &Calibration {
        &self.cal
    }

    /// Positions [m] of the sprung, unsprung and road plates from a sample, relative to the
    /// counts at the first sample (the static equilibrium).
    pub fn positions_m(&self, s: &BenchSample) -> [f64; 3] {
        let z = self
            .zero
            .unwrap_or([s.sprung_counts, s.unsprung_counts, s.road_counts]);
        let e = &self.cal.encoders;
        let sign = e.polarity.sign();
        [
            sign * (s.sprung_counts - z[0]) as f64 / e.sprung_counts_per_metre,
            sign * (s.unsprung_counts - z[1]) as f64 / e.unsprung_counts_per_metre,
            sign * (s.road_counts - z[2]) as f64 / e.road_counts_per_metre,
        ]
    }

    /// Step 1 of a cycle: records the bench sample, returns the `SprungSensors` frame.
    pub fn sense(&mut self, now_us: u64, s: &BenchSample) -> Frames {
        self.start_us.get_or_insert(now_us);
        self.zero
            .get_or_insert([s.sprung_counts, s.unsprung_counts, s.road_counts]);
        self.last_sample = *s;
        let [x1, x3, _] = self.positions_m(s);
        let alpha =
            1.0 - (-2.0 * std::f64::consts::PI * REL_VELOCITY_FILTER_HZ * self.cycle_s).exp();
        let defl = x1 - x3;
        if let Some(p) = self.defl_prev {
            self.defl_rate += alpha * ((defl - p) / self.cycle_s - self.defl_rate);
        }
        self.defl_prev = Some(defl);
        if let Some(p) = self.x3_prev {
            self.x3_rate += alpha * ((x3 - p) / self.cycle_s - self.x3_rate);
        }
        self.x3_prev = Some(x3);
        let a = &self.cal.accelerometer;
        let accel = a.polarity.sign() * s.accel_mps2 - a.gravity_mps2;
        self.answered = false;
        self.cycle_counters = 0;
        let sample = SensorSample {
            position_m: x1,
            accel_mps2: accel,
        };
        self.last_sensor = Some(sample);
        self.encode_sensor(&sample)
    }

    fn encode_sensor(&mut self, sample: &SensorSample) -> Frames {
        let mut out = Frames::default();
        let counter = self.sensor_tx.next_counter();
        if let Ok(f) = self.sensor_tx.encode(sample) {
            out.push(f);
            self.last_sensor_counter = Some(counter);
            self.cycle_counters |= 1 << (counter & 0x0F);
        }
        out
    }

    /// Lockstep: the cycle's `SprungSensors` value again, in a new frame (next alive counter),
    /// for an ECU that has not answered it (e.g. it rejected the frame as stale). Filters and
    /// the bench state are untouched; an answer to any frame sent for this cycle counts.
    /// Empty before the first [`BridgeNode::sense`].
    pub fn resend_sensor(&mut self) -> Frames {
        match self.last_sensor {
            Some(sample) => self.encode_sensor(&sample),
            None => Frames::default(),
        }
    }

    /// A valid `ActuatorCommand` answering this cycle's `SprungSensors` frame (its
    /// SensorCounterEcho equals the alive counter of a frame sent since [`BridgeNode::sense`],
    /// re-sends included) arrived. The lockstep shell waits for this before the next cycle.
    pub fn answered(&self) -> bool {
        self.answered
    }

    /// The road has been still long enough (what `PlantStatus.FlagStationary` reports).
    pub fn stationary(&self) -> bool {
        self.stationary
    }

    /// Alive counter of the last `SprungSensors` frame sent (None before the first).
    pub fn last_sensor_counter(&self) -> Option<u8> {
        self.last_sensor_counter
    }

    /// Step 2: a received frame. Only `ActuatorCommand` is used; it is E2E-checked and a
    /// rejected frame is counted and never applied.
    pub fn on_frame(&mut self, rx: &RxFrame) {
        if rx.frame.raw_id() != Command::SPEC.id {
            return;
        }
        let r = self.cmd_rx.receive_frame(&rx.frame, rx.t_us);
        self.spoof.on_frame(r.check.verdict, rx.t_us);
        match r.value {
            Some(cmd) => {
                self.answered |= self.cycle_counters & (1 << (cmd.sensor_counter_echo & 0x0F)) != 0;
                self.last_cmd = Some(cmd);
                self.safety.on_valid_command(rx.t_us);
            }
            None => {
                self.rejected_total = self.rejected_total.wrapping_add(1);
                self.rejected_in_period = true;
            }
        }
    }

    /// A CAN error report from the controller at `now_us` (bus-off: motor off from the next
    /// [`BridgeNode::actuate`]; restart: a new valid command is needed).
    pub fn on_bus_error(&mut self, report: &BusErrorReport, now_us: u64) -> BusEvent {
        let event = self.bus.on_report(report, now_us);
        match event {
            BusEvent::BusOff => self.safety.on_bus_off(now_us),
            BusEvent::Restarted => self.safety.on_bus_restart(now_us),
            BusEvent::Unchanged | BusEvent::StateChanged(_) => {}
        }
        event
    }

    /// The CAN controller's health.
    pub fn bus_health(&self) -> &BusHealth {
        &self.bus
    }

    /// Counts a missed real-time deadline (reported by the real-time shell).
    pub fn note_deadline_miss(&mut self) {
        self.deadline_misses = self.deadline_misses.wrapping_add(1);
        self.deadline_miss_in_period = true;
    }

    /// Clears a latched e-stop if the input is released now; returns whether it is cleared.
    pub fn reset_estop(&mut self) -> bool {
        self.safety.reset_estop(self.last_sample.estop_active)
    }

    /// Latches a fault (bench I/O error): motor off until restart.
    pub fn fault(&mut self) {
        self.safety.fault();
    }

    fn road_reference(&mut self, now_us: u64) -> Option<RoadSample> {
        let t = now_us.saturating_sub(self.start_us.unwrap_or(now_us)) as f64 * 1e-6;
        let sample = match &mut self.road {
            RoadPlay::Hold => RoadSample::default(),
            RoadPlay::Profile(r) => r.sample(t),
        };
        self.stationary = self.stillness.on_sample(sample.dz_mps, now_us);
        Some(sample)
    }

    /// Step 3: drives for this cycle plus the status frames that are due.
    pub fn actuate(&mut self, now_us: u64) -> (Actuation, Frames) {
        let s = self.last_sample;
        let [x1, x3, zp] = self.positions_m(&s);
        let current = s.motor_current_a.unwrap_or_else(|| {
            self.drive
                .modelled_current(&self.last_drive.actuator, self.defl_rate)
        });
        let verdict = self.safety.evaluate(&SafetyInputs {
            now_us,
            estop_input: s.estop_active,
            deflection_m: x1 - x3,
            motor_current_a: current,
        });
        // SAFE carries the ECU's ramp of a force to zero; with a second sender on the command
        // id no command is trustworthy.
        let v_cmd = match self.last_cmd {
            Some(c)
                if matches!(c.mode, EcuMode::Active | EcuMode::Degraded | EcuMode::Safe)
                    && !self.spoof.detected() =>
            {
                c.v
            }
            _ => 0.0,
        };
        let v = if verdict.motor_enabled && v_cmd.is_finite() {
            v_cmd
        } else {
            0.0
        };
        // The emulated non-ideality, eq. (15), advanced along the applied input.
        self.actuator.kind.advance(self.last_v, v);
        self.last_v = v;
        let (force, force_sat) = self.actuator.output(v);
        let (mut act, report) = self.drive.drive(force, self.defl_rate);
        if !verdict.motor_enabled {
            act = MotorDrive::OFF;
        }
        self.saturated_in_period |= verdict.motor_enabled && (report.saturated || force_sat);

        let road_ok = !matches!(
            verdict.state,
            RigState::EStop | RigState::Stopped | RigState::Fault
        );
        let servo = match self.road_reference(now_us) {
            Some(r) if road_ok => self.servo.step(r, zp, self.cycle_s),
            _ => ServoStep::default(),
        };
        let road = if road_ok {
            self.road_drive.drive(servo.force_n, servo.velocity_mps).0
        } else {
            MotorDrive::OFF
        };
        let drive = BenchDrive {
            actuator: act,
            road,
        };
        self.last_drive = drive;
        self.last_verdict = Some(verdict);

        let mut out = Frames::default();
        if now_us >= self.next_status_us {
            self.next_status_us = now_us + STATUS_PERIOD_US;
            if let Ok(f) = self.status_tx.encode(&self.status(&verdict)) {
                out.push(f);
            }
            self.rejected_in_period = false;
            self.saturated_in_period = false;
            self.deadline_miss_in_period = false;
            self.bus.end_period();
        }
        if now_us >= self.next_monitor_us {
            self.next_monitor_us = now_us + MONITOR_PERIOD_US;
            if let Ok(f) = self.monitor_tx.encode(&UnsprungMonitor {
                unsprung_position_m: x3,
                unsprung_velocity_mps: self.x3_rate,
                road_height_m: zp,
            }) {
                out.push(f);
            }
        }
        (
            Actuation {
                drive,
                v_applied: v,
                force_demand_n: if verdict.motor_enabled { force } else { 0.0 },
                verdict,
                drive_report: report,
                servo,
            },
            out,
        )
    }

    fn status(&self, v: &SafetyVerdict) -> PlantStatus {
        PlantStatus {
            state: match v.state {
                RigState::Init => PlantState::Init,
                RigState::Running => PlantState::Running,
                RigState::CmdTimeout => PlantState::CmdTimeout,
                RigState::EStop => PlantState::EStop,
                RigState::Fault => PlantState::Fault,
                RigState::Stopped => PlantState::Stopped,
            },
            flag_cmd_timeout: v.flags.cmd_timeout,
            flag_cmd_invalid: self.rejected_in_period,
            // A second sender interleaving its own counter sequence with the ECU's
            // (`can_protocol::sender_check`).
            flag_spoof_detected: self.spoof.detected(),
            flag_e_stop: v.flags.estop,
            flag_actuator_saturated: self.saturated_in_period,
            flag_travel_limit: v.flags.travel_limit,
            flag_current_limit: v.flags.current_limit,
            flag_deadline_miss: self.deadline_miss_in_period,
            rejected_commands: (self.rejected_total & 0xFF) as u8,
            deadline_misses: (self.deadline_misses & 0xFF) as u8,
            flag_error_passive: self.bus.period_flags().error_passive,
            flag_bus_off: self.bus.period_flags().bus_off,
            flag_stationary: self.stationary,
            error_frames: (self.bus.error_frames() % 256) as u8,
        }
    }

    /// SIGTERM: motor off for good. Returns the drive to write (both off) and the final
    /// `PlantStatus` (state STOPPED).
    pub fn shutdown(&mut self, now_us: u64) -> (BenchDrive, Option<CanFrame>) {
        self.safety.stop();
        let s = self.last_sample;
        let [x1, x3, _] = self.positions_m(&s);
        let verdict = self.safety.evaluate(&SafetyInputs {
            now_us,
            estop_input: s.estop_active,
            deflection_m: x1 - x3,
            motor_current_a: 0.0,
        });
        self.last_drive = BenchDrive::OFF;
        let frame = self.status_tx.encode(&self.status(&verdict)).ok();
        (BenchDrive::OFF, frame)
    }

    /// Rejected actuator commands since start.
    pub fn rejected_commands(&self) -> u32 {
        self.rejected_total
    }

    /// The last safety verdict.
    pub fn last_verdict(&self) -> Option<SafetyVerdict> {
        self.last_verdict
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use can_protocol::RxFrame;
    use embedded_can::Frame as _;

    fn node() -> BridgeNode {
        BridgeNode::new(Calibration::sim_default(), 1000, RoadPlay::Hold)
    }

    /// The alive counter of the one SprungSensors frame of a cycle, as the node recorded it.
    fn sensor_counter(n: &BridgeNode, frames: &Frames) -> u8 {
        let f = frames.iter().next().expect("a SprungSensors frame");
        assert_eq!(f.raw_id(), SensorSample::SPEC.id);
        n.last_sensor_counter().expect("recorded")
    }

    fn command(tx: &mut Sender<Command>, echo: u8, t_us: u64) -> RxFrame {
        RxFrame {
            frame: tx
                .encode(&Command {
                    mode: EcuMode::Active,
                    sensor_counter_echo: echo,
                    v: 1.0,
                })
                .unwrap(),
            t_us,
        }
    }

    #[test]
    fn answered_only_by_a_valid_command_echoing_the_last_sensor_counter() {
        let mut n = node();
        let mut tx = Sender::<Command>::new();
        assert!(!n.answered());
        let f = n.sense(0, &BenchSample::default());
        let c0 = sensor_counter(&n, &f);
        assert!(!n.answered());
        // An answer to another sensor frame does not count (but is applied as a command).
        n.on_frame(&command(&mut tx, c0.wrapping_add(1) & 0x0F, 0));
        assert!(!n.answered());
        n.on_frame(&command(&mut tx, c0, 0));
        assert!(n.answered());
        n.actuate(0);
        assert!(n.answered(), "stays answered until the next sensor frame");
        let f = n.sense(1000, &BenchSample::default());
        let c1 = sensor_counter(&n, &f);
        assert_ne!(c0, c1);
        assert!(!n.answered(), "a new sensor frame needs a new answer");
        // A corrupted frame with the right echo is rejected whole: not an answer. (Encoded on
        // a copy of the sender so the good frame after it carries the same, in-sequence counter.)
        let mut bad = command(&mut tx.clone(), c1, 1000);
        let mut data = [0u8; 8];
        let len = bad.frame.data().len();
        data[..len].copy_from_slice(bad.frame.data());
        data[len - 1] ^= 0x40;
        bad.frame = CanFrame::new(bad.frame.id(), &data[..len]).unwrap();
        n.on_frame(&bad);
        assert!(!n.answered());
        assert_eq!(n.rejected_commands(), 1);
        n.on_frame(&command(&mut tx, c1, 1000));
        assert!(n.answered());
    }

    #[test]
    fn bus_off_turns_the_motor_off_and_reports_until_restart_and_a_new_command() {
        use can_protocol::bus_error::linux::{CAN_ERR_BUSOFF, CAN_ERR_RESTARTED};
        let mut n = node();
        let mut tx = Sender::<Command>::new();
        let mut cycle = |n: &mut BridgeNode, t: u64, with_cmd: bool| {
            let f = n.sense(t, &BenchSample::default());
            let c = sensor_counter(n, &f);
            if with_cmd {
                n.on_frame(&command(&mut tx, c, t));
            }
            let (a, frames) = n.actuate(t);
            let st = frames
                .iter()
                .find(|f| f.raw_id() == PlantStatus::SPEC.id)
                .and_then(|f| PlantStatus::decode_unchecked(f.data()));
            (a, st)
        };
        for k in 0..5 {
            assert!(cycle(&mut n, k * 1000, true).0.verdict.motor_enabled || k == 0);
        }
        assert!(cycle(&mut n, 5000, true).0.verdict.motor_enabled);
        assert_eq!(
            n.on_bus_error(&BusErrorReport::new(CAN_ERR_BUSOFF, 0), 5500),
            BusEvent::BusOff
        );
        let mut last = None;
        for k in 6..30 {
            let (a, st) = cycle(&mut n, k * 1000, true);
            assert!(!a.verdict.motor_enabled && a.drive.actuator == MotorDrive::OFF);
            last = st.or(last);
        }
        let st = last.expect("a status frame");
        assert!(st.flag_bus_off && st.state == PlantState::CmdTimeout);
        assert_eq!(st.error_frames, 1);
        n.on_bus_error(&BusErrorReport::new(CAN_ERR_RESTARTED, 0), 30_500);
        assert!(!cycle(&mut n, 31_000, false).0.verdict.motor_enabled);
        assert!(cycle(&mut n, 32_000, true).0.verdict.motor_enabled);
        assert_eq!(n.bus_health().restarts(), 1);
    }

    #[test]
    fn a_resent_sensor_frame_repeats_the_value_and_either_answer_counts() {
        let mut n = node();
        let mut tx = Sender::<Command>::new();
        assert!(
            n.resend_sensor().is_empty(),
            "nothing to re-send before the first sample"
        );
        let sample = BenchSample {
            sprung_counts: 0,
            accel_mps2: 9.80665,
            ..BenchSample::default()
        };
        n.sense(0, &sample);
        let moved = BenchSample {
            sprung_counts: 7,
            ..sample
        };
        let f0 = n.sense(1000, &moved);
        let c0 = sensor_counter(&n, &f0);
        let f1 = n.resend_sensor();
        let c1 = sensor_counter(&n, &f1);
        assert_ne!(c0, c1, "a re-send is a new frame");
        let value =
            |f: &Frames| SensorSample::decode_unchecked(f.iter().next().unwrap().data()).unwrap();
        assert_eq!(value(&f0), value(&f1));
        assert!(value(&f0).position_m > 0.0);
        // The previous cycle's counter is not an answer; the first frame's counter is.
        n.on_frame(&command(&mut tx, c0.wrapping_sub(1) & 0x0F, 1000));
        assert!(!n.answered());
        n.on_frame(&command(&mut tx, c0, 1000));
        assert!(n.answered());
        // After the next sense() only that cycle's frames count.
        let f2 = n.sense(2000, &moved);
        let c2 = sensor_counter(&n, &f2);
        n.on_frame(&command(&mut tx, c1, 2000));
        assert!(!n.answered());
        n.on_frame(&command(&mut tx, c2, 2000));
        assert!(n.answered());
    }
}
