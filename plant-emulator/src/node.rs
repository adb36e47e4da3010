//! The plant as a sans-IO CAN node (docs/DESIGN.md "Node cores").
//!
//! * [`PlantNode::on_frame`] feeds a received frame (ActuatorCommand through the E2E checker;
//!   other ids are ignored).
//! * [`PlantNode::cycle`] advances the physics by one bus period with the command in force and
//!   returns the frames to send: SprungSensors every cycle, PlantStatus every 10 ms,
//!   UnsprungMonitor every 100 ms.
//!
//! Watchdog: without a valid command for longer than `cmd_timeout_us` (default: the DBC's
//! ActuatorCommand `E2ETimeoutMs`) the actuator produces zero force and PlantStatus says
//! CMD_TIMEOUT. Force is applied only while the command's EcuMode is ACTIVE, DEGRADED or SAFE (the ECU's ramp to zero) and no second sender is detected. A second sender (a conflicting alive-counter
//! sequence: several CRC-valid commands with counter errors within a short window) sets
//! FlagSpoofDetected.
//!
//! CAN controller ([`PlantNode::on_bus_error`]): error-warning / error-passive set
//! FlagErrorPassive, every error frame counts in ErrorFrames; bus-off sets FlagBusOff and is a
//! command timeout (zero force, CMD_TIMEOUT) until the controller restarts and a command
//! accepted after the restart arrives.

use crate::sim::{QuarterCarSim, StepOutput};
use can_protocol::{
    AppMessage, BusErrorReport, BusEvent, BusHealth, CanFrame, Command, EcuMode, PlantState,
    PlantStatus, Receiver, RxFrame, SecondSenderDetector, Sender, SenderCheckConfig, SensorSample,
    UnsprungMonitor, Verdict,
};
use embedded_can::Frame as _;
use serde::{Deserialize, Serialize};

/// Node timing and watchdog configuration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantNodeConfig {
    /// Bus period \[us\]; default SprungSensors' `GenMsgCycleTime`.
    #[serde(default = "d_cycle")]
    pub cycle_us: u64,
    /// Command watchdog timeout \[us\]; default ActuatorCommand's `E2ETimeoutMs`.
    #[serde(default = "d_timeout")]
    pub cmd_timeout_us: u64,
    /// PlantStatus period \[us\]; default its `GenMsgCycleTime`.
    #[serde(default = "d_status")]
    pub status_period_us: u64,
    /// UnsprungMonitor period \[us\]; default its `GenMsgCycleTime`.
    #[serde(default = "d_monitor")]
    pub monitor_period_us: u64,
    /// Counter conflicts (CRC-valid commands with a repeated or jumping counter) within
    /// `spoof_window` consecutive commands that flag a second sender.
    #[serde(default = "d_spoof_conflicts")]
    pub spoof_conflicts: u32,
    /// Window for the spoof detector \[commands\] (at most 64).
    #[serde(default = "d_spoof_window")]
    pub spoof_window: u32,
    /// Commands without a conflict that clear a detection.
    #[serde(default = "d_spoof_clear")]
    pub spoof_clear_commands: u32,
}

impl PlantNodeConfig {
    /// The second-sender detector's tuning (`can_protocol::sender_check`).
    pub fn sender_check(&self) -> SenderCheckConfig {
        SenderCheckConfig {
            window: self.spoof_window.clamp(1, 64) as u8,
            conflicts_to_detect: self
                .spoof_conflicts
                .clamp(1, self.spoof_window.clamp(1, 64)) as u8,
            min_interval_us: 0,
            clear_frames: self.spoof_clear_commands.max(1),
        }
    }
}

fn d_cycle() -> u64 {
    SensorSample::SPEC.cycle_time_us()
}
fn d_timeout() -> u64 {
    Command::SPEC.timeout_us()
}
fn d_status() -> u64 {
    PlantStatus::SPEC.cycle_time_us()
}
fn d_monitor() -> u64 {
    UnsprungMonitor::SPEC.cycle_time_us()
}
fn d_spoof_conflicts() -> u32 {
    3
}
fn d_spoof_window() -> u32 {
    20
}
fn d_spoof_clear() -> u32 {
    500
}

impl Default for PlantNodeConfig {
    fn default() -> Self {
        Self {
            cycle_us: d_cycle(),
            cmd_timeout_us: d_timeout(),
            status_period_us: d_status(),
            monitor_period_us: d_monitor(),
            spoof_conflicts: d_spoof_conflicts(),
            spoof_window: d_spoof_window(),
            spoof_clear_commands: d_spoof_clear(),
        }
    }
}

/// Frames produced by one call (fixed capacity, no heap).
#[derive(Debug, Clone, Copy)]
pub struct Outgoing {
    frames: [CanFrame; 3],
    len: usize,
}

impl Outgoing {
    /// No frames.
    pub fn new() -> Self {
        Self {
            frames: [CanFrame::zeroed(SensorSample::SPEC.can_id(), 0); 3],
            len: 0,
        }
    }
    /// Appends `f` (a full set keeps its three).
    pub fn push(&mut self, f: CanFrame) {
        if self.len < self.frames.len() {
            self.frames[self.len] = f;
            self.len += 1;
        }
    }
    /// The frames, in send order.
    pub fn iter(&self) -> impl Iterator<Item = &CanFrame> {
        self.frames[..self.len].iter()
    }
    /// Number of frames.
    pub fn len(&self) -> usize {
        self.len
    }
    /// No frames.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

impl Default for Outgoing {
    fn default() -> Self {
        Self::new()
    }
}

impl AsRef<[CanFrame]> for Outgoing {
    fn as_ref(&self) -> &[CanFrame] {
        &self.frames[..self.len]
    }
}

/// What `on_frame` did with a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FrameEvent {
    /// Not a frame for the plant.
    Ignored,
    /// A valid command was accepted.
    Accepted(Command),
    /// A command frame was rejected by the E2E check.
    Rejected(Verdict),
}

/// Node counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct PlantNodeStats {
    /// Commands accepted.
    pub commands_accepted: u64,
    /// Commands rejected by the E2E check.
    pub commands_rejected: u64,
    /// Cycles run with the actuator disabled because of the watchdog.
    pub timeout_cycles: u64,
    /// Cycles run with the actuator disabled because the ECU was not ACTIVE/DEGRADED.
    pub inactive_cycles: u64,
    /// Real-time deadline misses reported by the shell.
    pub deadline_misses: u64,
    /// Counter conflicts seen (spoof detector input).
    pub counter_conflicts: u64,
    /// Frames that could not be encoded (never expected).
    pub encode_errors: u64,
}

/// The plant node core.
pub struct PlantNode {
    sim: QuarterCarSim,
    cfg: PlantNodeConfig,
    cmd_rx: Receiver<Command>,
    sensor_tx: Sender<SensorSample>,
    status_tx: Sender<PlantStatus>,
    monitor_tx: Sender<UnsprungMonitor>,
    last_cmd: Option<(Command, u64)>,
    started_us: Option<u64>,
    cycles: u64,
    state: PlantState,
    period_invalid: bool,
    period_saturated: bool,
    stillness: crate::road::Stillness,
    stationary: bool,
    period_deadline_miss: bool,
    spoof: SecondSenderDetector,
    estop: bool,
    last_sensor_counter: Option<u8>,
    answered: bool,
    last_out: Option<StepOutput>,
    stats: PlantNodeStats,
    bus: BusHealth,
}

impl PlantNode {
    /// A node around a built simulation.
    pub fn new(sim: QuarterCarSim, cfg: PlantNodeConfig) -> Self {
        Self {
            sim,
            cfg,
            cmd_rx: Receiver::new(),
            sensor_tx: Sender::new(),
            status_tx: Sender::new(),
            monitor_tx: Sender::new(),
            last_cmd: None,
            started_us: None,
            cycles: 0,
            state: PlantState::Init,
            period_invalid: false,
            period_saturated: false,
            stillness: crate::road::Stillness::default(),
            stationary: false,
            period_deadline_miss: false,
            spoof: SecondSenderDetector::new(cfg.sender_check()),
            estop: false,
            last_sensor_counter: None,
            answered: false,
            last_out: None,
            stats: PlantNodeStats::default(),
            bus: BusHealth::new(),
        }
    }

    /// Ground truth: the simulation (states, metrics accumulators).
    pub fn sim(&self) -> &QuarterCarSim {
        &self.sim
    }
    /// The last cycle's true outputs.
    pub fn last_output(&self) -> Option<&StepOutput> {
        self.last_out.as_ref()
    }
    /// Node counters.
    pub fn stats(&self) -> PlantNodeStats {
        self.stats
    }
    /// Current plant state.
    pub fn state(&self) -> PlantState {
        self.state
    }
    /// Configuration.
    pub fn config(&self) -> &PlantNodeConfig {
        &self.cfg
    }
    /// Alive counter of the last SprungSensors frame sent.
    pub fn last_sensor_counter(&self) -> Option<u8> {
        self.last_sensor_counter
    }
    /// Whether a valid command answering the last sensor frame (SensorCounterEcho) arrived.
    pub fn answered(&self) -> bool {
        self.answered
    }
    /// Whether a second command sender was detected (zero force until it clears).
    pub fn spoof_detected(&self) -> bool {
        self.spoof.detected()
    }
    /// The last accepted command and its receive time.
    pub fn last_command(&self) -> Option<(Command, u64)> {
        self.last_cmd
    }
    /// Emergency stop input: while set (latched until cleared), the actuator is off.
    pub fn set_estop(&mut self, on: bool) {
        self.estop = on;
    }
    /// The shell reports `n` missed real-time deadlines.
    pub fn note_deadline_misses(&mut self, n: u64) {
        if n > 0 {
            self.stats.deadline_misses += n;
            self.period_deadline_miss = true;
        }
    }

    /// Feed one received frame (`t_us` on the node's time base).
    pub fn on_frame(&mut self, rx: &RxFrame) -> FrameEvent {
        if rx.frame.raw_id() != Command::SPEC.id || rx.frame.is_extended() {
            return FrameEvent::Ignored;
        }
        let r = self.cmd_rx.receive(rx.frame.data(), rx.t_us);
        if r.check.verdict.is_counter_error() {
            self.stats.counter_conflicts += 1;
        }
        self.spoof.on_frame(r.check.verdict, rx.t_us);
        match r.value {
            Some(cmd) => {
                self.stats.commands_accepted += 1;
                self.last_cmd = Some((cmd, rx.t_us));
                if Some(cmd.sensor_counter_echo) == self.last_sensor_counter {
                    self.answered = true;
                }
                FrameEvent::Accepted(cmd)
            }
            None => {
                self.stats.commands_rejected += 1;
                self.period_invalid = true;
                FrameEvent::Rejected(r.check.verdict)
            }
        }
    }

    /// A CAN error report from the controller at `now_us`. Bus-off: zero force from the next
    /// cycle (as a command timeout). Restart: the commands taken before it are forgotten, so
    /// force needs a valid command received after the restart.
    pub fn on_bus_error(&mut self, report: &BusErrorReport, now_us: u64) -> BusEvent {
        let event = self.bus.on_report(report, now_us);
        if event == BusEvent::Restarted {
            self.last_cmd = None;
        }
        event
    }

    /// The CAN controller's health.
    pub fn bus_health(&self) -> &BusHealth {
        &self.bus
    }

    /// Whether the last accepted command came from an ACTIVE ECU.
    pub fn ecu_active(&self) -> bool {
        matches!(self.last_cmd, Some((cmd, _)) if cmd.mode == EcuMode::Active)
    }

    /// A cycle of the car standing still before its road starts (parked while the ECU comes
    /// up): the SprungSensors frame of the resting state (no noise: the sensor model is not
    /// drawn from, so the road's run sees the same noise as without the hold), and no physics
    /// step, metrics, status or watchdog. Received commands are taken as usual.
    pub fn hold_cycle(&mut self) -> Outgoing {
        let mut o = Outgoing::new();
        let sample = SensorSample {
            position_m: self.sim.state()[0],
            accel_mps2: 0.0,
        };
        self.answered = false;
        self.push_sensor(&mut o, &sample);
        o
    }

    /// Encode `sample` as the next SprungSensors frame into `o` (the counter the ECU's answer
    /// must echo is remembered).
    fn push_sensor(&mut self, o: &mut Outgoing, sample: &SensorSample) {
        let counter = self.sensor_tx.next_counter();
        match self.sensor_tx.encode(sample) {
            Ok(f) => {
                o.push(f);
                self.last_sensor_counter = Some(counter);
            }
            Err(_) => self.stats.encode_errors += 1,
        }
    }

    /// The command in force at `now_us` and the resulting plant state.
    fn command_in_force(&self, now_us: u64) -> (f64, bool, PlantState) {
        if self.estop {
            return (0.0, false, PlantState::EStop);
        }
        if self.bus.is_bus_off() {
            return (0.0, false, PlantState::CmdTimeout);
        }
        let started = self.started_us.unwrap_or(now_us);
        match self.last_cmd {
            Some((cmd, t)) if now_us.saturating_sub(t) <= self.cfg.cmd_timeout_us => {
                // SAFE carries the ECU's ramp of a force to zero; a second sender on the
                // command id leaves no command trustworthy.
                let active = matches!(
                    cmd.mode,
                    EcuMode::Active | EcuMode::Degraded | EcuMode::Safe
                ) && !self.spoof.detected();
                (
                    if active { cmd.v } else { 0.0 },
                    active,
                    PlantState::Running,
                )
            }
            None if now_us.saturating_sub(started) <= self.cfg.cmd_timeout_us => {
                (0.0, false, PlantState::Init)
            }
            _ => (0.0, false, PlantState::CmdTimeout),
        }
    }

    /// Advance the physics by one bus period starting at `now_us` and return the frames to send.
    pub fn cycle(&mut self, now_us: u64) -> Outgoing {
        if self.started_us.is_none() {
            self.started_us = Some(now_us);
        }
        let (v, enabled, state) = self.command_in_force(now_us);
        self.state = state;
        match state {
            PlantState::CmdTimeout => self.stats.timeout_cycles += 1,
            PlantState::Running if !enabled => self.stats.inactive_cycles += 1,
            _ => {}
        }
        self.sim.set_actuator_enabled(enabled);
        let dt = self.cfg.cycle_us as f64 * 1e-6;
        let out = self.sim.step(v, dt);
        self.period_saturated |= out.actuator_saturated;
        self.stationary = self.stillness.on_sample(out.road.dz_mps, now_us);
        self.last_out = Some(out);
        self.cycles += 1;
        self.answered = false;

        let mut o = Outgoing::new();
        let sample = SensorSample {
            position_m: out.sensors.position_m,
            accel_mps2: out.sensors.accel_mps2,
        };
        self.push_sensor(&mut o, &sample);
        let t_end = self.cycles * self.cfg.cycle_us;
        if t_end.is_multiple_of(self.cfg.status_period_us.max(1)) {
            let st = self.status(self.state);
            match self.status_tx.encode(&st) {
                Ok(f) => o.push(f),
                Err(_) => self.stats.encode_errors += 1,
            }
            self.period_invalid = false;
            self.period_saturated = false;
            self.period_deadline_miss = false;
            self.bus.end_period();
        }
        if t_end.is_multiple_of(self.cfg.monitor_period_us.max(1)) {
            let m = UnsprungMonitor {
                unsprung_position_m: out.state[2],
                unsprung_velocity_mps: out.state[3],
                road_height_m: out.road.z_m,
            };
            match self.monitor_tx.encode(&m) {
                Ok(f) => o.push(f),
                Err(_) => self.stats.encode_errors += 1,
            }
        }
        o
    }

    fn status(&self, state: PlantState) -> PlantStatus {
        PlantStatus {
            state,
            flag_cmd_timeout: state == PlantState::CmdTimeout,
            flag_cmd_invalid: self.period_invalid,
            flag_spoof_detected: self.spoof.detected(),
            flag_e_stop: self.estop,
            flag_actuator_saturated: self.period_saturated,
            flag_travel_limit: false,
            flag_current_limit: false,
            flag_deadline_miss: self.period_deadline_miss,
            rejected_commands: (self.stats.commands_rejected % 256) as u8,
            deadline_misses: (self.stats.deadline_misses % 256) as u8,
            flag_error_passive: self.bus.period_flags().error_passive,
            flag_bus_off: self.bus.period_flags().bus_off,
            flag_stationary: self.stationary,
            error_frames: (self.bus.error_frames() % 256) as u8,
        }
    }

    /// The final PlantStatus (state STOPPED) to send on shutdown.
    pub fn stop_frame(&mut self) -> Option<CanFrame> {
        self.state = PlantState::Stopped;
        self.sim.set_actuator_enabled(false);
        let st = self.status(PlantState::Stopped);
        self.status_tx.encode(&st).ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn node() -> PlantNode {
        let sim = crate::sim::test_car_sim();
        PlantNode::new(sim, PlantNodeConfig::default())
    }

    fn cmd_frame(tx: &mut Sender<Command>, mode: EcuMode, echo: u8, v: f64) -> CanFrame {
        tx.encode(&Command {
            mode,
            sensor_counter_echo: echo,
            v,
        })
        .unwrap()
    }

    fn decode_status(o: &Outgoing) -> Option<PlantStatus> {
        o.iter()
            .find(|f| f.raw_id() == PlantStatus::SPEC.id)
            .and_then(|f| PlantStatus::decode_unchecked(f.data()))
    }

    #[test]
    fn publishes_at_dbc_rates() {
        let mut n = node();
        let (mut s, mut st, mut m) = (0, 0, 0);
        for k in 0..1000u64 {
            for f in n.cycle(k * 1000).iter() {
                match f.raw_id() {
                    id if id == SensorSample::SPEC.id => s += 1,
                    id if id == PlantStatus::SPEC.id => st += 1,
                    id if id == UnsprungMonitor::SPEC.id => m += 1,
                    _ => panic!("unexpected id"),
                }
            }
        }
        assert_eq!((s, st, m), (1000, 100, 10));
    }

    #[test]
    fn applies_force_only_when_active_and_fresh() {
        let mut n = node();
        let mut tx = Sender::<Command>::new();
        n.cycle(0);
        // INIT mode: accepted but no force
        let echo = n.last_sensor_counter().unwrap();
        let f = cmd_frame(&mut tx, EcuMode::Init, echo, 500.0);
        assert!(matches!(
            n.on_frame(&RxFrame {
                frame: f,
                t_us: 900
            }),
            FrameEvent::Accepted(_)
        ));
        n.cycle(1000);
        assert_eq!(n.last_output().unwrap().actuator_force_n, 0.0);
        // ACTIVE: force k v
        let echo = n.last_sensor_counter().unwrap();
        let f = cmd_frame(&mut tx, EcuMode::Active, echo, 500.0);
        n.on_frame(&RxFrame {
            frame: f,
            t_us: 1900,
        });
        assert!(n.answered());
        n.cycle(2000);
        assert!((n.last_output().unwrap().actuator_force_n - 500.0).abs() < 1e-9);
        assert_eq!(n.state(), PlantState::Running);
        // silence for > 10 ms: zero force, CMD_TIMEOUT in the status frame
        let mut last_status = None;
        for k in 3..=20u64 {
            let o = n.cycle(k * 1000);
            if let Some(s) = decode_status(&o) {
                last_status = Some(s);
            }
        }
        assert_eq!(n.last_output().unwrap().actuator_force_n, 0.0);
        assert_eq!(n.state(), PlantState::CmdTimeout);
        let s = last_status.unwrap();
        assert!(s.flag_cmd_timeout && s.state == PlantState::CmdTimeout);
    }

    #[test]
    fn corrupt_command_rejected_and_flagged() {
        let mut n = node();
        let mut tx = Sender::<Command>::new();
        n.cycle(0);
        let mut f = cmd_frame(&mut tx, EcuMode::Active, 0, 100.0);
        f.data_mut()[2] ^= 0x40;
        assert!(matches!(
            n.on_frame(&RxFrame {
                frame: f,
                t_us: 500
            }),
            FrameEvent::Rejected(Verdict::CrcError)
        ));
        let mut st = None;
        for k in 1..10u64 {
            if let Some(s) = decode_status(&n.cycle(k * 1000)) {
                st = Some(s);
            }
        }
        let st = st.unwrap();
        assert!(st.flag_cmd_invalid);
        assert_eq!(st.rejected_commands, 1);
        assert_eq!(n.last_output().unwrap().actuator_force_n, 0.0);
    }

    #[test]
    fn second_sender_flags_spoof() {
        let mut n = node();
        let mut a = Sender::<Command>::new();
        let mut b = Sender::<Command>::new();
        // b starts 7 counts away
        for _ in 0..7 {
            cmd_frame(&mut b, EcuMode::Active, 0, 0.0);
        }
        for k in 0..30u64 {
            n.cycle(k * 1000);
            let fa = cmd_frame(&mut a, EcuMode::Active, 0, 10.0);
            n.on_frame(&RxFrame {
                frame: fa,
                t_us: k * 1000 + 300,
            });
            assert!(!n.spoof_detected() || k > 0);
            let fb = cmd_frame(&mut b, EcuMode::Active, 0, 999.0);
            n.on_frame(&RxFrame {
                frame: fb,
                t_us: k * 1000 + 600,
            });
        }
        assert!(n.spoof_detected());
        n.cycle(30_000);
        assert_eq!(
            n.last_output().unwrap().actuator_force_n,
            0.0,
            "no force while two senders share the command id"
        );
        // a single legit sender never trips it, even with one lost frame
        let mut n = node();
        let mut a = Sender::<Command>::new();
        for k in 0..30u64 {
            n.cycle(k * 1000);
            let fa = cmd_frame(&mut a, EcuMode::Active, 0, 10.0);
            if k != 10 {
                n.on_frame(&RxFrame {
                    frame: fa,
                    t_us: k * 1000 + 300,
                });
            }
            assert!(!n.spoof_detected(), "cycle {k}");
        }
    }

    #[test]
    fn bus_off_zeroes_force_until_restart_and_a_fresh_command() {
        use can_protocol::bus_error::linux::{
            CAN_ERR_BUSOFF, CAN_ERR_CRTL, CAN_ERR_CRTL_TX_PASSIVE, CAN_ERR_RESTARTED,
        };
        let mut n = node();
        let mut tx = Sender::<Command>::new();
        let mut status = None;
        let mut run = |n: &mut PlantNode, k: u64, status: &mut Option<PlantStatus>| {
            let echo = n.last_sensor_counter().unwrap_or(0);
            let f = cmd_frame(&mut tx, EcuMode::Active, echo, 500.0);
            n.on_frame(&RxFrame {
                frame: f,
                t_us: k * 1000 + 500,
            });
            if let Some(s) = decode_status(&n.cycle((k + 1) * 1000)) {
                *status = Some(s);
            }
        };
        n.cycle(0);
        for k in 0..10 {
            run(&mut n, k, &mut status);
        }
        assert!((n.last_output().unwrap().actuator_force_n - 500.0).abs() < 1e-9);
        n.on_bus_error(
            &BusErrorReport::new(CAN_ERR_CRTL, CAN_ERR_CRTL_TX_PASSIVE),
            10_600,
        );
        for k in 10..20 {
            run(&mut n, k, &mut status);
        }
        let s = status.take().unwrap();
        assert!(s.flag_error_passive && !s.flag_bus_off, "{s:?}");
        assert_eq!(s.error_frames, 1);
        assert!(
            (n.last_output().unwrap().actuator_force_n - 500.0).abs() < 1e-9,
            "passive still drives"
        );
        let off = BusErrorReport::new(CAN_ERR_BUSOFF, 0);
        assert_eq!(n.on_bus_error(&off, 20_600), BusEvent::BusOff);
        for k in 20..30 {
            run(&mut n, k, &mut status); // commands keep coming (vcan): not applied
            assert_eq!(n.last_output().unwrap().actuator_force_n, 0.0, "cycle {k}");
            assert_eq!(n.state(), PlantState::CmdTimeout);
        }
        let s = status.take().unwrap();
        assert!(s.flag_bus_off && s.flag_cmd_timeout && s.state == PlantState::CmdTimeout);
        assert_eq!(s.error_frames, 2);
        let restarted = BusErrorReport::new(CAN_ERR_RESTARTED, 0);
        assert_eq!(n.on_bus_error(&restarted, 30_200), BusEvent::Restarted);
        n.cycle(31_000);
        assert_eq!(
            n.last_output().unwrap().actuator_force_n,
            0.0,
            "no command since restart"
        );
        for k in 31..51 {
            run(&mut n, k, &mut status); // the period of the restart still says bus-off
        }
        assert!((n.last_output().unwrap().actuator_force_n - 500.0).abs() < 1e-9);
        assert_eq!(n.state(), PlantState::Running);
        let s = status.take().unwrap();
        assert!(!s.flag_bus_off && !s.flag_error_passive, "{s:?}");
        assert_eq!(n.bus_health().restarts(), 1);
    }

    #[test]
    fn stop_frame_says_stopped() {
        let mut n = node();
        n.cycle(0);
        let f = n.stop_frame().unwrap();
        assert_eq!(
            PlantStatus::decode_unchecked(f.data()).unwrap().state,
            PlantState::Stopped
        );
    }
}
