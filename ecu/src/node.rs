//! Sans-IO ECU node (docs/DESIGN.md "Node cores"): frames and time in, frames out.
//!
//! - [`EcuNode::on_frame`]: a good SprungSensors frame yields one ActuatorCommand in the same
//!   call (event-driven). A rejected or stale frame yields nothing; the supervisor degrades.
//! - [`EcuNode::on_tick`]: deadline watchdog (a cycle without a good frame: hold at most K
//!   cycles, SAFE after T_safe), EcuStatus every 10 ms, EcuStats every 100 ms.
//!
//! - Safety monitors (docs/SAFETY.md): every frame's E2E verdict feeds the second-sender
//!   detector, every accepted frame the plausibility monitor; a detection holds the supervisor
//!   in SAFE and ramps the force to zero; `EcuSafety` (at its DBC cycle time) says why.
//!
//! A command is only ever computed from the frame that was just accepted; no heap per cycle.

use crate::config::EcuConfig;
use crate::controller::ControlOutput;
use crate::core::{AnyController, EcuCore, Limits};
use crate::estimator::{Estimator as _, Measurement};
use crate::monitor::{Check, PlausibilityMonitor};
use crate::self_test::{SelfTest, SelfTestParams, SelfTestReport, SelfTestStep};
use crate::supervisor::{MissAction, Supervisor};
use can_protocol::{
    AppMessage, BusErrorReport, BusEvent, BusHealth, CanFrame, Command, EcuLatency, EcuMode,
    EcuSafety, EcuStats, EcuStatus, Receiver, RxFrame, SafetyReason, SecondSenderDetector, Sender,
    SensorSample,
};
use embedded_can::Frame as _;

/// Up to 8 outgoing frames, no heap.
#[derive(Debug, Clone, Copy)]
pub struct Outgoing {
    frames: [CanFrame; 8],
    len: usize,
}

impl Outgoing {
    fn new() -> Self {
        Self {
            frames: [CanFrame::zeroed(Command::SPEC.can_id(), 0); 8],
            len: 0,
        }
    }
    fn push(&mut self, f: CanFrame) {
        if self.len < self.frames.len() {
            self.frames[self.len] = f;
            self.len += 1;
        }
    }
    /// The frames.
    pub fn as_slice(&self) -> &[CanFrame] {
        &self.frames[..self.len]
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

impl AsRef<[CanFrame]> for Outgoing {
    fn as_ref(&self) -> &[CanFrame] {
        self.as_slice()
    }
}

impl<'a> IntoIterator for &'a Outgoing {
    type Item = &'a CanFrame;
    type IntoIter = core::slice::Iter<'a, CanFrame>;
    fn into_iter(self) -> Self::IntoIter {
        self.as_slice().iter()
    }
}

/// Counters since start.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct NodeCounters {
    /// Good sensor frames.
    pub good_frames: u64,
    /// Rejected sensor frames (E2E).
    pub rejected_frames: u64,
    /// Stale sensor frames (older than `max_frame_age_us` when processed).
    pub stale_frames: u64,
    /// Missed cycles.
    pub missed_cycles: u64,
    /// Held commands sent.
    pub held_commands: u64,
    /// Held commands not sent because the node was ticked more than a period after that
    /// missed cycle's deadline (the cycle was over; the actuator keeps the same last command).
    pub late_holds_skipped: u64,
    /// Commands sent.
    pub commands: u64,
    /// Overruns reported by the shell.
    pub overruns: u64,
    /// Frames dropped on a full transmit queue (reported by the shell).
    pub tx_dropped: u64,
    /// Saturated commands.
    pub saturated: u64,
    /// Rate-limited commands.
    pub rate_limited: u64,
    /// Commands sent while ramping the force to zero in SAFE.
    pub ramp_commands: u64,
}

#[derive(Debug, Clone, Copy, Default)]
struct PeriodFlags {
    invalid: bool,
    overrun: bool,
    tx_overflow: bool,
    saturated: bool,
    rate_limited: bool,
    degraded: bool,
}

/// The ECU node.
#[derive(Debug, Clone)]
pub struct EcuNode {
    core: EcuCore,
    sup: Supervisor,
    rx: Receiver<SensorSample>,
    tx_cmd: Sender<Command>,
    tx_status: Sender<EcuStatus>,
    tx_stats: Sender<EcuStats>,
    tx_safety: Sender<EcuSafety>,
    tx_latency: Sender<EcuLatency>,
    /// The shell's latest reaction-time summary; `None` (no EcuLatency frame) until a shell
    /// that measures reports one.
    latency: Option<EcuLatency>,
    next_latency_us: Option<u64>,
    monitor: PlausibilityMonitor,
    sender: Option<SecondSenderDetector>,
    /// Command decrement per frame of the SAFE ramp (`None`: a step to zero).
    ramp_step: Option<f64>,
    /// The ramp's current command while it runs.
    ramp_v: Option<f64>,
    /// Estimator time updates (held cycles) since the last accepted frame.
    predicted_cycles: u32,
    next_safety_us: Option<u64>,
    period_us: u64,
    slack_us: u64,
    max_age_us: u64,
    next_deadline_us: Option<u64>,
    next_status_us: Option<u64>,
    next_stats_us: Option<u64>,
    last_echo: u8,
    last_out: ControlOutput,
    last_y: Measurement,
    last_estimate: crate::controller::ControllerInput,
    last_mode: EcuMode,
    flags: PeriodFlags,
    non_finite: bool,
    counters: NodeCounters,
    bus: BusHealth,
    self_test: Option<SelfTest>,
    self_test_report: SelfTestReport,
}

impl EcuNode {
    /// A node from a validated configuration.
    pub fn new(cfg: &EcuConfig) -> Self {
        Self::from_core(cfg.build_core(), cfg)
    }

    /// A node from a preset (`car`, `car-as-printed`, `rig`), validated: `car-as-printed`
    /// (w = 315,000 1/s at 1 ms) is refused with [`crate::config::ConfigError::Unstable`].
    pub fn from_preset(name: &str) -> Result<Self, crate::config::ConfigError> {
        Ok(Self::new(&EcuConfig::validated_preset(name)?))
    }

    /// Takes the on-line tunable fields ([`crate::calibration::TUNABLE`]) of `cfg`, a
    /// configuration the validator accepted, between two cycles: gains, limits, the SAFE ramp
    /// (it follows v_max), the supervisor's K, frame age and deadline slack, the innovation
    /// threshold. No allocation; the state is kept.
    pub fn retune(&mut self, cfg: &EcuConfig) {
        if let AnyController::LdoSmc(c) = &mut self.core.controller {
            c.set_gains(cfg.controller.s, cfg.controller.k1, cfg.controller.w);
        }
        self.core.limits = Limits {
            v_max: cfg.limits.v_max,
            rate_max: cfg.limits.rate_max_per_s,
        };
        self.ramp_step = cfg.safe_ramp_per_s().map(|r| r * cfg.dt());
        self.sup.set_max_hold_cycles(cfg.supervisor.max_hold_cycles);
        self.max_age_us = cfg.supervisor.max_frame_age_us;
        self.slack_us = cfg.supervisor.deadline_slack_us;
        self.monitor
            .set_innovation_threshold(cfg.monitor.innovation_threshold);
    }

    /// The last accepted measurement and the estimate the law used with it.
    pub fn last_sample(&self) -> (&Measurement, &crate::controller::ControllerInput) {
        (&self.last_y, &self.last_estimate)
    }

    /// A node around an explicit core (studies, tests).
    pub fn from_core(core: EcuCore, cfg: &EcuConfig) -> Self {
        Self {
            core,
            sup: Supervisor::new(cfg.supervisor_config()),
            rx: Receiver::new(),
            tx_cmd: Sender::new(),
            tx_status: Sender::new(),
            tx_stats: Sender::new(),
            tx_safety: Sender::new(),
            tx_latency: Sender::new(),
            latency: None,
            next_latency_us: None,
            monitor: PlausibilityMonitor::new(cfg.monitor_settings()),
            sender: cfg.sender_check().map(SecondSenderDetector::new),
            ramp_step: cfg.safe_ramp_per_s().map(|r| r * cfg.dt()),
            ramp_v: None,
            predicted_cycles: 0,
            next_safety_us: None,
            period_us: cfg.period_us,
            slack_us: cfg.supervisor.deadline_slack_us,
            max_age_us: cfg.supervisor.max_frame_age_us,
            next_deadline_us: None,
            next_status_us: None,
            next_stats_us: None,
            last_echo: 0,
            last_out: ControlOutput::default(),
            last_y: Measurement::default(),
            last_estimate: crate::controller::ControllerInput::default(),
            last_mode: EcuMode::Init,
            flags: PeriodFlags::default(),
            non_finite: false,
            counters: NodeCounters::default(),
            bus: BusHealth::new(),
            self_test: None,
            self_test_report: SelfTestReport::default(),
        }
    }

    /// Supervisor state.
    pub fn mode(&self) -> EcuMode {
        self.sup.state()
    }
    /// The supervisor (transition counts).
    pub fn supervisor(&self) -> &Supervisor {
        &self.sup
    }
    /// Counters.
    pub fn counters(&self) -> &NodeCounters {
        &self.counters
    }
    /// Internals of the last control step.
    pub fn last_control(&self) -> &ControlOutput {
        &self.last_out
    }
    /// The command applied since the last command frame.
    pub fn v_applied(&self) -> f64 {
        self.core.v_applied()
    }
    /// The core (estimator, controller).
    pub fn core(&self) -> &EcuCore {
        &self.core
    }
    /// Fits wheel sensors ([`EcuCore::fit_wheel`]). For the `sensors` study: the DBC has no
    /// frame for them, so their samples arrive beside the bus ([`EcuNode::set_wheel_sample`]).
    pub fn fit_wheel_sensors(&mut self, w: crate::estimator::WheelEstimator) {
        self.core.fit_wheel(Some(w));
    }
    /// The wheel sensors' sample for the next sensor frame.
    pub fn set_wheel_sample(&mut self, w: crate::estimator::WheelMeasurement) {
        self.core.set_wheel_sample(w);
    }
    /// The plausibility monitor.
    pub fn monitor(&self) -> &PlausibilityMonitor {
        &self.monitor
    }
    /// The second-sender detector (`None`: configured off).
    pub fn sender_detector(&self) -> Option<&SecondSenderDetector> {
        self.sender.as_ref()
    }

    /// Starts the actuator self-test ([`crate::self_test`]): only in SAFE with the force at
    /// zero (the SAFE ramp over) and no test running. Returns whether it started.
    pub fn start_self_test(&mut self, p: SelfTestParams) -> bool {
        if self.sup.state() != EcuMode::Safe || self.ramp_v.is_some() || self.self_test.is_some() {
            return false;
        }
        let t = SelfTest::new(p, self.self_test_report.run.wrapping_add(1));
        self.self_test_report = t.running();
        self.self_test = Some(t);
        true
    }

    /// Stops a running self-test (aborted; the force ramps to zero). Returns whether one ran.
    pub fn stop_self_test(&mut self) -> bool {
        let running = self.self_test.is_some();
        self.abort_self_test();
        running
    }

    /// The last self-test's report (running, or how the last one ended).
    pub fn self_test_report(&self) -> SelfTestReport {
        self.self_test_report
    }

    fn abort_self_test(&mut self) {
        if let Some(t) = self.self_test.take() {
            self.self_test_report = t.aborted();
            if self.sup.state() == EcuMode::Safe {
                self.ramp_v = self.ramp_step.map(|_| t.command()).filter(|v| *v != 0.0);
            }
        }
    }

    /// A monitor detected `r`: SAFE is held; entering it now starts the ramp from `v_from`.
    fn hold(&mut self, r: SafetyReason, v_from: f64) {
        if self.sup.hold(r) {
            self.ramp_v = self.ramp_step.map(|_| v_from).filter(|v| *v != 0.0);
        }
    }

    /// The next command of the SAFE ramp (0 once it has run out or without one).
    fn ramp_next(&mut self) -> f64 {
        let (Some(v), Some(step)) = (self.ramp_v, self.ramp_step) else {
            self.ramp_v = None;
            return 0.0;
        };
        let next = if v.abs() <= step {
            0.0
        } else {
            v - step.copysign(v)
        };
        self.ramp_v = (next != 0.0).then_some(next);
        self.counters.ramp_commands += 1;
        next
    }

    fn command(&mut self, mode: EcuMode, v: f64) -> Option<CanFrame> {
        let cmd = Command {
            mode,
            sensor_counter_echo: self.last_echo,
            v,
        };
        self.last_mode = mode;
        match self.tx_cmd.encode(&cmd) {
            Ok(f) => {
                self.counters.commands += 1;
                Some(f)
            }
            Err(_) => None, // non-finite: cannot happen (checked), never sent
        }
    }

    /// A received frame, processed at its receive time.
    pub fn on_frame(&mut self, rx: &RxFrame) -> Outgoing {
        self.on_frame_at(rx, rx.t_us)
    }

    /// A received frame processed at `now_us` (a frame older than `max_frame_age_us` is stale).
    pub fn on_frame_at(&mut self, rx: &RxFrame, now_us: u64) -> Outgoing {
        let mut out = Outgoing::new();
        if rx.frame.raw_id() != SensorSample::SPEC.id || rx.frame.is_extended() {
            return out; // not ours: status frames of other nodes are ignored
        }
        // The E2E checker sees every frame, stale or not, so that its counter sequence stays
        // in step: a stale frame skipped before the check would make the next, fresh frame
        // look like a counter jump and be rejected too.
        let r = self.rx.receive(rx.frame.data(), rx.t_us);
        let mut second_sender = false;
        if let Some(d) = &mut self.sender {
            second_sender = d.on_frame(r.check.verdict, rx.t_us);
            if second_sender {
                let v = self.core.v_applied();
                self.hold(SafetyReason::SecondSender, v);
            } else {
                self.sup.release(SafetyReason::SecondSender);
            }
        }
        if now_us.saturating_sub(rx.t_us) > self.max_age_us {
            self.counters.stale_frames += 1;
            self.counters.rejected_frames += 1;
            self.flags.invalid = true;
            self.sup.on_bad_frame(now_us);
            return out;
        }
        let Some(sample) = r.value else {
            self.counters.rejected_frames += 1;
            self.flags.invalid = true;
            self.sup.on_bad_frame(now_us);
            return out;
        };
        self.counters.good_frames += 1;
        let prev_counter = self.last_echo;
        self.last_echo = r.check.counter.unwrap_or(0);
        // Sensor cycles since the previous accepted frame, by the alive counter.
        let cycles = u32::from(
            self.last_echo.wrapping_sub(prev_counter) & SensorSample::SPEC.counter_mask(),
        );
        // The estimator advances on the sample's timeline: the cycles lost in between that the
        // watchdog did not predict are predicted now (at most the counter's allowed step).
        let missing = cycles.saturating_sub(self.predicted_cycles + 1);
        for _ in 0..missing.min(u32::from(SensorSample::SPEC.max_delta_counter)) {
            self.core.hold();
        }
        // Its innovation is judged only on a steady stream: a frame the watchdog predicted past
        // (a delay), lost, reordered, bunched or late frames (the receive interval more than
        // half a period off: a second sender, a stall) put the estimator out of step with the
        // samples, and its innovation then measures the timing, not the sensors, until it has
        // settled again.
        let since_last_us = self.sup.last_good_us().map(|t| rx.t_us.saturating_sub(t));
        // While a second sender is detected the accepted frames are a mixture of two streams
        // (their timing can look steady): the innovation then measures the mixture, and a
        // plausibility latch from it would outlive the intruder.
        let steady = cycles == 1
            && self.predicted_cycles == 0
            && !second_sender
            && since_last_us.is_some_and(|d| d.abs_diff(self.period_us) * 2 < self.period_us);
        if !steady {
            self.monitor.on_estimator_reinit();
        }
        self.predicted_cycles = 0;
        self.next_deadline_us = Some(rx.t_us + self.period_us + self.slack_us);
        // After a sensor timeout the estimator's state is stale (a restarted plant starts from
        // rest): it restarts from this frame, and the monitor lets it settle again.
        let after_gap = since_last_us.is_some_and(|d| d > self.sup.config().t_safe_us);
        let action = self.sup.on_good_frame(rx.t_us);
        let y = Measurement {
            position_m: sample.position_m,
            accel_mps2: sample.accel_mps2,
        };
        if action.mode == EcuMode::Fault {
            out.extend(self.command(EcuMode::Fault, 0.0));
            return out;
        }
        if action.reinit || after_gap {
            self.core.reinit(&y);
            self.monitor.on_estimator_reinit();
        }
        let v_prev = self.core.v_applied();
        match self.core.step(&y, action.apply) {
            Some(o) => {
                self.last_out = o.control;
                self.last_y = y;
                self.last_estimate = o.estimate;
                if o.applied.saturated {
                    self.flags.saturated = true;
                    self.counters.saturated += 1;
                }
                if o.applied.rate_limited {
                    self.flags.rate_limited = true;
                    self.counters.rate_limited += 1;
                }
                let verdict = self.monitor.on_frame(
                    &y,
                    self.core.estimator.innovation(),
                    o.applied.saturated,
                    rx.t_us,
                    cycles,
                );
                if verdict.tripped.is_some() {
                    self.hold(SafetyReason::ImplausibleSensor, v_prev);
                } else if verdict.released {
                    self.sup.release(SafetyReason::ImplausibleSensor);
                }
                if self.sup.state() == EcuMode::Safe {
                    // Never the command computed from this frame: the self-test's, else the
                    // ramp (or 0), which eq (32) and the estimator then see as applied.
                    let v = match self.self_test.as_mut().map(|t| t.on_frame(y.accel_mps2)) {
                        Some(SelfTestStep::Command(v)) => {
                            let v_max = self.core.limits.v_max;
                            v.clamp(-v_max, v_max)
                        }
                        Some(SelfTestStep::Done(report)) => {
                            let from = self.self_test.take().map_or(0.0, |t| t.command());
                            self.self_test_report = report;
                            self.ramp_v = self.ramp_step.map(|_| from).filter(|v| *v != 0.0);
                            self.ramp_next()
                        }
                        None => self.ramp_next(),
                    };
                    self.core.set_applied(v);
                    out.extend(self.command(EcuMode::Safe, v));
                } else {
                    self.abort_self_test(); // SAFE left: the law takes over
                    let v = if action.apply { o.applied.v } else { 0.0 };
                    out.extend(self.command(action.mode, v));
                }
            }
            None => {
                self.non_finite = true;
                self.sup.on_fault();
                self.core.set_applied(0.0);
                out.extend(self.command(EcuMode::Fault, 0.0));
            }
        }
        out
    }

    /// Time passes: deadline watchdog and status frames. Call at least once per period.
    pub fn on_tick(&mut self, now_us: u64) -> Outgoing {
        let mut out = Outgoing::new();
        if self.next_status_us.is_none() {
            self.next_status_us = Some(now_us);
            self.next_stats_us = Some(now_us);
            self.next_safety_us = Some(now_us);
        }
        // Missed cycles (at most a few per tick: never loop without bound on a time jump).
        let mut n = 0;
        while let Some(d) = self.next_deadline_us {
            if now_us < d || n >= 2 {
                break;
            }
            n += 1;
            self.next_deadline_us = Some(d + self.period_us);
            self.counters.missed_cycles += 1;
            match self.sup.on_missed_cycle(now_us) {
                // Ticked more than a period after this deadline (the shell was not scheduled):
                // that cycle is over, and a re-send of the same command would only reach the
                // actuator late. It still counts as held (K) for the supervisor.
                MissAction::Hold if now_us >= d + self.period_us => {
                    self.flags.degraded = true;
                    self.counters.late_holds_skipped += 1;
                }
                MissAction::Hold => {
                    self.flags.degraded = true;
                    self.counters.held_commands += 1;
                    self.predicted_cycles += 1;
                    let v = self.core.hold();
                    out.extend(self.command(EcuMode::Degraded, v));
                }
                MissAction::Zero(mode) => {
                    self.flags.degraded |= mode == EcuMode::Degraded;
                    self.core.set_applied(0.0);
                    out.extend(self.command(mode, 0.0));
                }
                MissAction::None => {}
            }
        }
        if n > 0 || self.sup.state() != EcuMode::Safe {
            self.abort_self_test(); // a lost frame, or SAFE left
        }
        if let Some(MissAction::Zero(mode)) = self.sup.check_timeout(now_us) {
            self.core.set_applied(0.0);
            self.ramp_v = None;
            out.extend(self.command(mode, 0.0));
        }
        if let Some(next) = due(&mut self.next_status_us, now_us, STATUS_PERIOD_US) {
            self.next_status_us = Some(next);
            if let Some(f) = self.status_frame() {
                out.push(f);
            }
        }
        if let Some(next) = due(&mut self.next_stats_us, now_us, STATS_PERIOD_US) {
            self.next_stats_us = Some(next);
            if let Some(f) = self.stats_frame() {
                out.push(f);
            }
        }
        if let Some(next) = due(&mut self.next_safety_us, now_us, SAFETY_PERIOD_US) {
            self.next_safety_us = Some(next);
            if let Some(f) = self.safety_frame() {
                out.push(f);
            }
        }
        if let Some(l) = self.latency {
            let next = *self.next_latency_us.get_or_insert(now_us);
            if let Some(next) = due(&mut Some(next), now_us, LATENCY_PERIOD_US) {
                self.next_latency_us = Some(next);
                if let Ok(f) = self.tx_latency.encode(&l) {
                    out.push(f);
                }
            }
        }
        out
    }

    /// The shell's reaction-time percentiles \[us\], reported in EcuLatency from now on.
    pub fn set_latency(&mut self, latency: EcuLatency) {
        self.latency = Some(latency);
    }

    /// The earliest instant [us] at which [`EcuNode::on_tick`] has something to do: a missed
    /// cycle's deadline, the supervisor's SAFE deadline, or a status frame. `None` before the
    /// first tick. The shell sleeps until then (or a frame), so no deadline waits for a tick.
    pub fn next_due_us(&self) -> Option<u64> {
        [
            self.next_deadline_us,
            self.sup.safe_deadline_us(),
            self.next_status_us,
            self.next_stats_us,
            self.next_safety_us,
            self.latency.and(self.next_latency_us),
        ]
        .into_iter()
        .flatten()
        .min()
    }

    /// A CAN error report from the controller at `now_us`: bus-off -> SAFE with a zero command
    /// (sent for when the controller is back; the supervisor holds SAFE until the restart).
    pub fn on_bus_error(&mut self, report: &BusErrorReport, now_us: u64) -> Outgoing {
        let mut out = Outgoing::new();
        match self.bus.on_report(report, now_us) {
            BusEvent::BusOff => {
                if let MissAction::Zero(mode) = self.sup.on_bus_off(now_us) {
                    self.core.set_applied(0.0);
                    self.ramp_v = None;
                    out.extend(self.command(mode, 0.0));
                }
            }
            BusEvent::Restarted => self.sup.on_bus_restart(now_us),
            BusEvent::Unchanged | BusEvent::StateChanged(_) => {}
        }
        out
    }

    /// The CAN controller's health (state, error frames, bus-off events, restarts).
    pub fn bus_health(&self) -> &BusHealth {
        &self.bus
    }

    /// The shell reports a cycle that missed its deadline.
    pub fn record_overrun(&mut self) {
        self.counters.overruns += 1;
        self.flags.overrun = true;
    }
    /// The shell reports a frame dropped on a full transmit queue.
    pub fn record_tx_dropped(&mut self) {
        self.counters.tx_dropped += 1;
        self.flags.tx_overflow = true;
    }

    /// Orderly stop: SAFE command (v = 0) and a final status frame.
    pub fn shutdown(&mut self) -> Outgoing {
        let mut out = Outgoing::new();
        self.sup.on_shutdown();
        self.core.set_applied(0.0);
        let mode = self.sup.state();
        out.extend(self.command(mode, 0.0));
        if let Some(f) = self.status_frame() {
            out.push(f);
        }
        if let Some(f) = self.stats_frame() {
            out.push(f);
        }
        if let Some(f) = self.safety_frame() {
            out.push(f);
        }
        out
    }

    /// The current EcuSafety view (flags of the running status period; the monitors' latched
    /// detections).
    pub fn safety(&self) -> EcuSafety {
        let failed = self.monitor.period_failed();
        let (nis_pos, nis_acc) = self.monitor.statistics();
        let holds = self.sup.holds();
        let sender = self.sender.as_ref();
        EcuSafety {
            reason: self.sup.reason(),
            flag_innovation: failed.contains(Check::Innovation),
            flag_rate_of_change: failed.contains(Check::RateOfChange),
            flag_frozen: failed.contains(Check::Frozen),
            flag_saturation_sustained: failed.contains(Check::SaturationSustained),
            // The hold is set and released with the detector's decision on every frame.
            flag_second_sender: holds.contains(SafetyReason::SecondSender),
            flag_flapping: holds.contains(SafetyReason::StateFlapping),
            flag_error_passive: self.bus.period_flags().error_passive,
            flag_bus_off: self.bus.period_flags().bus_off || self.sup.bus_off(),
            innovation_position: finite_or_zero(nis_pos),
            innovation_accel: finite_or_zero(nis_acc),
            sender_conflicts: sender.map_or(0, |d| d.conflicts_in_window().min(255) as u8),
            error_frames: (self.bus.error_frames() % 256) as u8,
            bus_restarts: (self.bus.restarts() % 256) as u8,
            plausibility_trips: (self.monitor.trips() % 256) as u8,
        }
    }

    fn safety_frame(&mut self) -> Option<CanFrame> {
        let s = self.safety();
        self.monitor.take_period_failed();
        self.bus.end_period();
        self.tx_safety.encode(&s).ok()
    }

    /// The current EcuStatus view (flags of the running status period).
    pub fn status(&self) -> EcuStatus {
        EcuStatus {
            state: self.sup.state(),
            fault_sensor_timeout: self.sup.timed_out(),
            fault_sensor_invalid: self.flags.invalid,
            fault_non_finite: self.non_finite,
            fault_overrun: self.flags.overrun,
            fault_tx_overflow: self.flags.tx_overflow,
            fault_saturated: self.flags.saturated,
            fault_rate_limited: self.flags.rate_limited,
            fault_degraded: self.flags.degraded,
            d1_hat: finite_or_zero(self.last_out.d1_hat),
            sigma: finite_or_zero(self.last_out.sigma),
            rejected_frames: (self.counters.rejected_frames % 256) as u8,
            overruns: (self.counters.overruns % 256) as u8,
        }
    }

    /// The current EcuStats view.
    pub fn stats(&self) -> EcuStats {
        let sat = |v: u64| v.min(u64::from(u16::MAX)) as u16;
        EcuStats {
            state_transitions: sat(u64::from(self.sup.transitions())),
            rejected_total: sat(self.counters.rejected_frames),
            overruns_total: sat(self.counters.overruns),
            tx_dropped: sat(self.counters.tx_dropped),
        }
    }

    fn status_frame(&mut self) -> Option<CanFrame> {
        let s = self.status();
        self.flags = PeriodFlags::default();
        self.tx_status.encode(&s).ok()
    }

    fn stats_frame(&mut self) -> Option<CanFrame> {
        let s = self.stats();
        self.tx_stats.encode(&s).ok()
    }
}

/// EcuStatus period [us] (DBC `GenMsgCycleTime`).
pub const STATUS_PERIOD_US: u64 = EcuStatus::SPEC.cycle_time_us();
/// EcuStats period [us] (DBC `GenMsgCycleTime`).
pub const STATS_PERIOD_US: u64 = EcuStats::SPEC.cycle_time_us();
/// EcuLatency period [us] (DBC `GenMsgCycleTime`).
pub const LATENCY_PERIOD_US: u64 = EcuLatency::SPEC.cycle_time_us();
/// EcuSafety period [us] (DBC `GenMsgCycleTime`).
pub const SAFETY_PERIOD_US: u64 = EcuSafety::SPEC.cycle_time_us();

/// If `next` is due at `now`, the following due time (phase kept; after a long gap, restarted).
fn due(next: &mut Option<u64>, now: u64, period: u64) -> Option<u64> {
    let t = (*next)?;
    if now < t {
        return None;
    }
    let n = t + period;
    Some(if n <= now { now + period } else { n })
}

fn finite_or_zero(v: f64) -> f64 {
    if v.is_finite() {
        v
    } else {
        0.0
    }
}

trait ExtendOpt {
    fn extend(&mut self, f: Option<CanFrame>);
}

impl ExtendOpt for Outgoing {
    fn extend(&mut self, f: Option<CanFrame>) {
        if let Some(f) = f {
            self.push(f);
        }
    }
}
