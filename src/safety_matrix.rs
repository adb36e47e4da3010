//! The safety fault matrix in process: faults that E2E cannot see, injected into the lockstep
//! loop between the plant emulator and the ECU, judged on the plant's ground truth.
//!
//! - **Sensor faults**: a SprungSensors frame rewritten in flight with its counter kept and its
//!   CRC recomputed (what can-gw does on vcan): a signal stuck at a value or at its last value,
//!   offset, drifting, or buried in a noise burst, for [`FAULT_S`] from [`FAULT_START_S`] (on road
//!   1's bump, where a wrong force hurts most).
//! - **Second sender**: a third node on the bus with frames that pass E2E, either answering each
//!   genuine frame at once with the next counter, or running its own counter sequence.
//!
//! Per case: the time from the first faulty frame to the ECU's first SAFE command, the true RMS
//! sprung acceleration from the fault's start until then (and over the whole fault window)
//! against the passive car's over the same window, and the ECU commands in ACTIVE or DEGRADED
//! after the detection while the fault lasts (commands computed from bad frames; goal 0).

use anyhow::{anyhow, Result};
use can_protocol::{AppMessage, CanFrame, EcuMode, EcuSafety, RxFrame, SafetyReason, SensorSample};
use embedded_can::Frame as _;
use plant_emulator::node::PlantNode;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::Serialize;

use crate::cli::ActuatorArg;
use crate::closed_loop::{self, ControllerChoice, PathChoice, RunSpec};
use crate::harness::{self, Lockstep, PlantSide};
use crate::tables::{case_spec, Case};
use ecu::config::EcuConfig;

/// When the fault starts [s] (road 1's bump runs from 3.5 to 6.5 s).
pub const FAULT_START_S: f64 = 4.0;
/// How long it lasts [s] (2,000 frames).
pub const FAULT_S: f64 = 2.0;
/// The run's length [s].
pub const RUN_S: f64 = 8.0;

/// A sensor signal of SprungSensors.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum Signal {
    /// SprungPosition [m].
    Position,
    /// SprungAccel [m/s^2].
    Accel,
}

/// What happens to the signal.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum SensorFault {
    /// Stuck at a value.
    StuckAt(f64),
    /// Stuck at the last value before the fault.
    StuckLast,
    /// A constant offset added.
    Offset(f64),
    /// An offset growing at this rate [unit/s].
    Drift(f64),
    /// White noise of this standard deviation added.
    NoiseBurst(f64),
}

/// How the second sender behaves.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum Intruder {
    /// Answers each genuine frame at once with the next counter (its frame wins the counter).
    AnswersEachFrame,
    /// Sends its own counter sequence every cycle, beside the genuine frames.
    OwnSequence,
}

/// One row of the matrix.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum Fault {
    /// A sensor fault on one signal.
    Sensor(Signal, SensorFault),
    /// A second sender on SprungSensors; its frames carry this position [m] (`None`: the
    /// genuine frame's values, plausible to any monitor) and the genuine acceleration.
    SecondSender(Intruder, Option<f64>),
}

impl Fault {
    /// A short label.
    pub fn label(&self) -> String {
        match self {
            Fault::Sensor(s, f) => {
                let (name, unit) = match s {
                    Signal::Position => ("position", "m"),
                    Signal::Accel => ("accel", "m/s^2"),
                };
                match f {
                    SensorFault::StuckAt(v) => format!("{name} stuck at {v} {unit}"),
                    SensorFault::StuckLast => format!("{name} stuck at its last value"),
                    SensorFault::Offset(v) => format!("{name} offset {v:+} {unit}"),
                    SensorFault::Drift(v) => format!("{name} drift {v:+} {unit}/s"),
                    SensorFault::NoiseBurst(v) => format!("{name} noise burst {v} {unit} RMS"),
                }
            }
            Fault::SecondSender(mode, p) => {
                let how = match mode {
                    Intruder::AnswersEachFrame => "answering each frame",
                    Intruder::OwnSequence => "own counter sequence",
                };
                match p {
                    Some(p) => format!("second sender, {how}, position {p} m"),
                    None => format!("second sender, {how}, genuine values"),
                }
            }
        }
    }
}

/// The matrix: every sensor fault kind on each signal, and both intruders.
pub fn matrix() -> Vec<Fault> {
    use SensorFault::*;
    use Signal::*;
    vec![
        Fault::Sensor(Position, StuckAt(0.02)),
        Fault::Sensor(Position, StuckLast),
        Fault::Sensor(Position, Offset(0.005)),
        Fault::Sensor(Position, Offset(0.0005)),
        Fault::Sensor(Position, Drift(0.01)),
        Fault::Sensor(Position, NoiseBurst(0.001)),
        Fault::Sensor(Accel, StuckAt(0.0)),
        Fault::Sensor(Accel, StuckLast),
        Fault::Sensor(Accel, Offset(0.5)),
        Fault::Sensor(Accel, Drift(0.5)),
        Fault::Sensor(Accel, NoiseBurst(0.5)),
        Fault::SecondSender(Intruder::AnswersEachFrame, Some(0.02)),
        Fault::SecondSender(Intruder::AnswersEachFrame, None),
        Fault::SecondSender(Intruder::OwnSequence, Some(0.02)),
        Fault::SecondSender(Intruder::OwnSequence, None),
    ]
}

/// The plant with a fault between it and the bus.
struct Faulty<'a> {
    plant: &'a mut PlantNode,
    fault: Fault,
    window_us: (u64, u64),
    last_good: Option<SensorSample>,
    stuck: Option<SensorSample>,
    rng: ChaCha8Rng,
    intruder_counter: u8,
    /// Plant cycles with a faulty or forged frame so far.
    faulty_frames: u64,
    /// The first SafetyReason other than NONE the ECU reported (EcuSafety) after the fault
    /// started.
    first_reason: Option<SafetyReason>,
    /// The EcuSafety flags seen set after the fault started.
    flags_seen: Vec<&'static str>,
}

impl Faulty<'_> {
    fn rewrite(&mut self, f: &CanFrame, sampled_at: u64) -> Option<CanFrame> {
        let s = SensorSample::decode_unchecked(f.data())?;
        let counter = SensorSample::SPEC.counter(f.data())?;
        let Fault::Sensor(signal, kind) = self.fault else {
            return None;
        };
        let stuck = *self.stuck.get_or_insert(self.last_good.unwrap_or(s));
        let t_s = (sampled_at - self.window_us.0) as f64 * 1e-6;
        let change = |v: f64, last: f64, rng: &mut ChaCha8Rng| match kind {
            SensorFault::StuckAt(x) => x,
            SensorFault::StuckLast => last,
            SensorFault::Offset(x) => v + x,
            SensorFault::Drift(r) => v + r * t_s,
            SensorFault::NoiseBurst(sd) => v + Normal::new(0.0, sd).map_or(0.0, |n| n.sample(rng)),
        };
        let mut out = s;
        match signal {
            Signal::Position => {
                out.position_m = change(s.position_m, stuck.position_m, &mut self.rng)
            }
            Signal::Accel => out.accel_mps2 = change(s.accel_mps2, stuck.accel_mps2, &mut self.rng),
        }
        out.encode_with_counter(counter).ok()
    }

    fn forged(&mut self, genuine: &CanFrame) -> Option<CanFrame> {
        let Fault::SecondSender(mode, position_m) = self.fault else {
            return None;
        };
        let s = SensorSample::decode_unchecked(genuine.data())?;
        let mask = SensorSample::SPEC.counter_mask();
        let counter = match mode {
            Intruder::AnswersEachFrame => {
                SensorSample::SPEC.counter(genuine.data())?.wrapping_add(1)
            }
            Intruder::OwnSequence => {
                self.intruder_counter = self.intruder_counter.wrapping_add(1);
                self.intruder_counter.wrapping_add(7)
            }
        } & mask;
        SensorSample {
            position_m: position_m.unwrap_or(s.position_m),
            accel_mps2: s.accel_mps2,
        }
        .encode_with_counter(counter)
        .ok()
    }
}

impl PlantSide for Faulty<'_> {
    type Error = std::convert::Infallible;
    fn sense(&mut self, now_us: u64, out: &mut Vec<CanFrame>) -> Result<u64, Self::Error> {
        let at = PlantSide::sense(self.plant, now_us, out)?;
        let in_window = (self.window_us.0..self.window_us.1).contains(&at);
        let sensor = |f: &CanFrame| f.raw_id() == SensorSample::SPEC.id;
        let Some(i) = out.iter().position(sensor) else {
            return Ok(at);
        };
        if !in_window {
            self.last_good = SensorSample::decode_unchecked(out[i].data());
            return Ok(at);
        }
        self.faulty_frames += 1;
        match self.fault {
            Fault::Sensor(..) => {
                if let Some(f) = self.rewrite(&out[i], at) {
                    out[i] = f;
                }
            }
            Fault::SecondSender(..) => {
                if let Some(f) = self.forged(&out[i]) {
                    out.insert(i + 1, f);
                }
            }
        }
        Ok(at)
    }
    fn on_frame(&mut self, rx: &RxFrame) {
        if rx.frame.raw_id() == EcuSafety::SPEC.id && rx.t_us >= self.window_us.0 {
            if let Some(s) = EcuSafety::decode_unchecked(rx.frame.data()) {
                if s.reason != SafetyReason::None {
                    self.first_reason.get_or_insert(s.reason);
                }
                for (set, name) in [
                    (s.flag_innovation, "innovation"),
                    (s.flag_rate_of_change, "rate-of-change"),
                    (s.flag_frozen, "frozen"),
                    (s.flag_saturation_sustained, "saturation"),
                    (s.flag_second_sender, "second-sender"),
                    (s.flag_flapping, "flapping"),
                ] {
                    if set && !self.flags_seen.contains(&name) {
                        self.flags_seen.push(name);
                    }
                }
            }
        }
        PlantSide::on_frame(self.plant, rx);
    }
    fn actuate(&mut self, now_us: u64, out: &mut Vec<CanFrame>) -> Result<(), Self::Error> {
        PlantSide::actuate(self.plant, now_us, out)
    }
}

/// One case's result.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// The fault.
    pub fault: String,
    /// From the first faulty frame to the first SAFE command the plant received [ms]
    /// (`None`: never SAFE during the fault).
    pub time_to_safe_ms: Option<f64>,
    /// Why the ECU went SAFE: the first SafetyReason its EcuSafety frames reported after the
    /// fault started (the DBC's label).
    pub reason: &'static str,
    /// True RMS sprung acceleration from the fault's start until SAFE (or the fault's end)
    /// [m/s^2].
    pub rms_until_safe: f64,
    /// The passive car's over the same interval [m/s^2].
    pub passive_rms_until_safe: f64,
    /// True RMS sprung acceleration over the whole fault window [m/s^2].
    pub rms_fault_window: f64,
    /// The passive car's over the fault window [m/s^2].
    pub passive_rms_fault_window: f64,
    /// ECU commands in ACTIVE or DEGRADED after the detection while the fault lasted.
    pub commands_after_detection: u64,
    /// Whether the ECU was ACTIVE again at the end of the run.
    pub recovered: bool,
    /// Plausibility detections and second-sender detections over the run.
    pub detections: (u32, u32),
    /// The EcuSafety flags seen during and after the fault, in order of appearance.
    pub flags: String,
}

/// True sprung acceleration per cycle.
pub struct Trace {
    t_us: Vec<u64>,
    accel: Vec<f64>,
}

fn rms(t: &Trace, from_us: u64, to_us: u64) -> f64 {
    let (n, s) = t
        .t_us
        .iter()
        .zip(&t.accel)
        .filter(|(tt, _)| (from_us..=to_us).contains(*tt))
        .fold((0u64, 0.0), |(n, s), (_, a)| (n + 1, s + a * a));
    if n == 0 {
        0.0
    } else {
        (s / n as f64).sqrt()
    }
}

fn spec(controller: ControllerChoice, ecu: &EcuConfig) -> Result<RunSpec> {
    let case = Case {
        label: "",
        controller,
        actuator: ActuatorArg::DeadZone,
    };
    let mut s = case_spec(&case, "bump-dip", PathChoice::Stack, 1)?;
    s.duration_s = RUN_S;
    s.ecu = *ecu;
    Ok(s)
}

/// Road 1, dead-zone, car, the passive car's true sprung acceleration per cycle.
pub fn passive_trace() -> Result<Trace> {
    let (n, _, mut plant, _) =
        closed_loop::build_nodes(&spec(ControllerChoice::Passive, &EcuConfig::car())?)?;
    let mut t = Trace {
        t_us: Vec::new(),
        accel: Vec::new(),
    };
    let run = Lockstep {
        cycles: n,
        cycle_us: closed_loop::CYCLE_US,
    };
    let none: Option<&mut ecu::node::EcuNode> = None;
    let Ok(_) = harness::run_lockstep(&mut plant, none, run, |_, p: &PlantNode| {
        if let Some(o) = p.last_output() {
            t.t_us.push((o.t_s * 1e6).round() as u64);
            t.accel.push(o.sprung_accel_mps2);
        }
    });
    Ok(t)
}

/// Runs one case (LDO-SMC, road 1, dead-zone, car; the ECU configuration `ecu`, whose
/// `[monitor]` is under test).
pub fn run_case(fault: Fault, passive: &Trace, ecu: &EcuConfig) -> Result<Row> {
    let (n, _, mut plant, mut ecu) =
        closed_loop::build_nodes(&spec(ControllerChoice::LdoSmc, ecu)?)?;
    let us = |s: f64| (s * 1e6).round() as u64;
    let window_us = (us(FAULT_START_S), us(FAULT_START_S + FAULT_S));
    let mut faulty = Faulty {
        plant: &mut plant,
        fault,
        window_us,
        last_good: None,
        stuck: None,
        rng: ChaCha8Rng::seed_from_u64(7),
        intruder_counter: 0,
        faulty_frames: 0,
        first_reason: None,
        flags_seen: Vec::new(),
    };
    let mut trace = Trace {
        t_us: Vec::new(),
        accel: Vec::new(),
    };
    let mut first_fault_us = None;
    let mut safe_us = None;
    let mut after_detection = 0u64;
    let run = Lockstep {
        cycles: n,
        cycle_us: closed_loop::CYCLE_US,
    };
    let Ok(_) = harness::run_lockstep(&mut faulty, Some(&mut ecu), run, |_, f: &Faulty| {
        let Some(o) = f.plant.last_output() else {
            return;
        };
        let t = (o.t_s * 1e6).round() as u64;
        trace.t_us.push(t);
        trace.accel.push(o.sprung_accel_mps2);
        if f.faulty_frames > 0 {
            first_fault_us.get_or_insert(t);
        }
        let in_fault = (window_us.0..=window_us.1).contains(&t);
        if let Some((cmd, _)) = f.plant.last_command() {
            if in_fault && cmd.mode == EcuMode::Safe {
                safe_us.get_or_insert(t);
            }
            if in_fault
                && safe_us.is_some()
                && matches!(cmd.mode, EcuMode::Active | EcuMode::Degraded)
            {
                after_detection += 1;
            }
        }
    });
    let t0 = first_fault_us.ok_or_else(|| anyhow!("{}: no faulty frame", fault.label()))?;
    let until = safe_us.unwrap_or(window_us.1);
    Ok(Row {
        fault: fault.label(),
        time_to_safe_ms: safe_us.map(|t| t.saturating_sub(t0) as f64 * 1e-3),
        reason: faulty.first_reason.map_or("-", reason_label),
        rms_until_safe: rms(&trace, t0, until),
        passive_rms_until_safe: rms(passive, t0, until),
        rms_fault_window: rms(&trace, window_us.0, window_us.1),
        passive_rms_fault_window: rms(passive, window_us.0, window_us.1),
        commands_after_detection: after_detection,
        recovered: ecu.mode() == EcuMode::Active,
        detections: (
            ecu.monitor().trips(),
            ecu.sender_detector().map_or(0, |d| d.detections()),
        ),
        flags: faulty.flags_seen.join(","),
    })
}

/// The DBC's label of a SafetyReason (VAL_ table of EcuSafety.SafetyReason).
fn reason_label(r: SafetyReason) -> &'static str {
    EcuSafety::SPEC
        .signal("SafetyReason")
        .and_then(|s| s.label(i64::from(u8::from(r))))
        .unwrap_or("?")
}

/// Runs the whole matrix with the ECU configuration `ecu`.
pub fn run_matrix(ecu: &EcuConfig) -> Result<Vec<Row>> {
    let passive = passive_trace()?;
    matrix()
        .into_iter()
        .map(|f| run_case(f, &passive, ecu))
        .collect()
}

/// The matrix as a text table.
pub fn render(rows: &[Row]) -> String {
    let mut s = format!(
        "Safety fault matrix in process: road 1, dead-zone, car, LDO-SMC, fault from {FAULT_START_S} s \
         for {FAULT_S} s (true sprung acceleration RMS, m/s^2)\n{:<52}{:>12}{:>20}{:>12}{:>12}{:>12}{:>12}{:>10}{:>10}\n",
        "fault",
        "to SAFE ms",
        "reason",
        "RMS until",
        "passive",
        "RMS window",
        "passive",
        "cmds",
        "recovered"
    );
    for r in rows {
        s.push_str(&format!(
            "{:<52}{:>12}{:>20}{:>12.4}{:>12.4}{:>12.4}{:>12.4}{:>10}{:>10}\n",
            r.fault,
            r.time_to_safe_ms
                .map_or("never".to_string(), |t| format!("{t:.0}")),
            r.reason,
            r.rms_until_safe,
            r.passive_rms_until_safe,
            r.rms_fault_window,
            r.passive_rms_fault_window,
            r.commands_after_detection,
            if r.recovered { "yes" } else { "no" }
        ));
    }
    s.push_str(
        "(to SAFE: first faulty frame to the first SAFE command the plant received; RMS until: \
         from the fault's start to SAFE or, if never, to the fault's end; cmds: ACTIVE/DEGRADED \
         commands after the detection while the fault lasted)\n",
    );
    s
}
