//! Table 5 with the simulated bench: the ECU (LDO-SMC, Section 6's values) and the rig bridge
//! (simulated bench) as two nodes on one in-process bus in lockstep, road 3, 15 s.
//!
//! Per 1 ms cycle: the bridge samples the bench and sends `SprungSensors`; the bus transmits
//! (`advance_to`); the ECU answers with `ActuatorCommand`; the bus transmits (`flush`); the
//! bridge applies the command (through the emulated dead-zone or hysteresis, the safety rules
//! and the motor mapping) and the bench integrates the cycle. The metrics are the simulated
//! bench's ground truth (every sub-step), the v column is the input the bridge applied.

use crate::harness::{self, EcuSide, Lockstep, PlantSide};
use can_protocol::{CanFrame, RxFrame};
use ecu::config::{CompensationKind, EcuConfig};
use ecu::node::EcuNode;
use plant_emulator::metrics::RideRow;
use plant_emulator::paper;
use plant_emulator::params::QuarterCarParams;
use plant_emulator::road::RoadSpec;
use rig_bridge::bench::{Bench, BenchError};
use rig_bridge::calibration::{ActuatorModel, Calibration};
use rig_bridge::node::{BridgeNode, RoadPlay};
use rig_bridge::safety::RigState;
use rig_bridge::sim::SimBench;

/// A row of Table 5.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Case {
    /// Passive suspension: no ECU, motor off.
    Passive,
    /// LDO-SMC with the emulated dead-zone (the paper's law alone).
    DeadZone,
    /// LDO-SMC with the emulated dead-zone and the ECU's dead-zone inverse after the law
    /// (`[actuator_compensation] kind = "dead-zone-inverse"`: assumes the dead-zone is known;
    /// not in the paper, which claims no such knowledge is needed).
    DeadZoneInverse,
    /// LDO-SMC with the emulated hysteresis.
    Hysteresis,
}

impl Case {
    /// The paper's three rows and the compensated dead-zone row.
    pub const ALL: [Case; 4] = [
        Case::Passive,
        Case::DeadZone,
        Case::DeadZoneInverse,
        Case::Hysteresis,
    ];
    /// Row label as in the paper.
    pub fn label(self) -> &'static str {
        match self {
            Case::Passive => "Passive",
            Case::DeadZone => "Dead-zone LDO-SMC",
            Case::DeadZoneInverse => "Dead-zone + inverse",
            Case::Hysteresis => "Hysteresis LDO-SMC",
        }
    }
    /// The ECU's actuator compensation for this row: the dead-zone inverse for
    /// [`Case::DeadZoneInverse`] only.
    pub fn compensation(self) -> CompensationKind {
        match self {
            Case::DeadZoneInverse => CompensationKind::DeadZoneInverse,
            _ => CompensationKind::None,
        }
    }
    /// The paper's Table 5 row (WRMS is not in Table 5: NaN; v is NaN for passive). The
    /// compensated row is shown against the paper's dead-zone row.
    pub fn paper(self) -> RideRow {
        let label = match self {
            Case::DeadZoneInverse => Case::DeadZone.label(),
            c => c.label(),
        };
        paper::find(&paper::TABLE5, label)
            .expect("every case but the inverse is a row of the paper's Table 5")
            .ride_row()
    }
    fn actuator(self) -> ActuatorModel {
        match self {
            Case::Passive => ActuatorModel::Ideal,
            Case::DeadZone | Case::DeadZoneInverse => ActuatorModel::DeadZone,
            Case::Hysteresis => ActuatorModel::Hysteresis,
        }
    }
}

/// One computed row.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    /// Which row.
    pub case: Case,
    /// Our result (simulated bench, through the stack).
    pub ours: RideRow,
    /// The paper's Table 5 row.
    pub paper: RideRow,
    /// Rejected actuator commands at the bridge.
    pub rejected_commands: u32,
    /// Cycles with the motor off while the ECU was expected to drive it (after the first
    /// valid command).
    pub motor_off_cycles: u64,
    /// Peak |motor current| [A].
    pub peak_motor_current_a: f64,
    /// Peak |road servo tracking error| [m].
    pub peak_road_error_m: f64,
}

/// Options of a Table 5 run.
#[derive(Debug, Clone)]
pub struct Options {
    /// Bench calibration (`actuator_model` is set per row).
    pub calibration: Calibration,
    /// Road (default `rig-3`).
    pub road: RoadSpec,
    /// Record length [s] (paper: 15 s).
    pub duration_s: f64,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            calibration: Calibration::sim_default(),
            road: RoadSpec::from_name("rig-3", 0).expect("rig-3 is a known road"),
            duration_s: plant_emulator::passive::PAPER_RECORD_S,
        }
    }
}

/// Errors of a run.
#[derive(Debug, thiserror::Error)]
pub enum Table5Error {
    /// The bench could not be built.
    #[error("simulated bench: {0}")]
    Bench(#[from] BenchError),
    /// The road could not be built.
    #[error("road: {0}")]
    Road(String),
    /// The ECU could not be built.
    #[error("ECU: {0}")]
    Ecu(String),
}

/// The simulated bench behind the rig bridge's node: the plant side of the loop.
///
/// Per cycle the bridge samples the bench at the cycle's start and sends the sensor frame
/// stamped then; after the ECU's answer it applies the command (through the emulated dead-zone
/// or hysteresis, the safety rules and the motor mapping) and the bench integrates the cycle.
struct SimRig {
    bench: SimBench,
    node: BridgeNode,
    seen_cmd: bool,
    motor_off_cycles: u64,
    peak_motor_current_a: f64,
    peak_road_error_m: f64,
}

impl SimRig {
    /// The bench of calibration `cal` with the emulated `actuator`, its road servo playing
    /// `road`, at the DBC's sensor period.
    fn new(
        cal: &Calibration,
        actuator: ActuatorModel,
        road: &RoadSpec,
    ) -> Result<Self, Table5Error> {
        let mut cal = cal.clone();
        cal.actuator_model = actuator;
        let road = road
            .build(None)
            .map_err(|e| Table5Error::Road(e.to_string()))?;
        let cycle_us = harness::SENSOR_CYCLE_US;
        Ok(SimRig {
            bench: SimBench::new(QuarterCarParams::rig(), &cal, cycle_us as f64 * 1e-6)?,
            node: BridgeNode::new(cal, cycle_us, RoadPlay::Profile(road)),
            seen_cmd: false,
            motor_off_cycles: 0,
            peak_motor_current_a: 0.0,
            peak_road_error_m: 0.0,
        })
    }
}

impl PlantSide for SimRig {
    type Error = BenchError;
    fn sense(&mut self, now_us: u64, out: &mut Vec<CanFrame>) -> Result<u64, BenchError> {
        let sample = self.bench.sample()?;
        out.extend(self.node.sense(now_us, &sample).iter());
        Ok(now_us)
    }
    fn on_frame(&mut self, rx: &RxFrame) {
        self.node.on_frame(rx);
    }
    fn actuate(&mut self, now_us: u64, out: &mut Vec<CanFrame>) -> Result<(), BenchError> {
        let (act, frames) = self.node.actuate(now_us);
        out.extend(frames.iter());
        self.seen_cmd |= act.verdict.state == RigState::Running;
        if self.seen_cmd && !act.verdict.motor_enabled {
            self.motor_off_cycles += 1;
        }
        self.bench.apply(&act.drive)?;
        self.bench.note_command(act.v_applied);
        self.bench.advance();
        self.peak_motor_current_a = self
            .peak_motor_current_a
            .max(self.bench.truth().motor_current_a.abs());
        self.peak_road_error_m = self.peak_road_error_m.max(act.servo.error_m.abs());
        Ok(())
    }
}

/// Runs one row with the given ECU (None = passive).
pub fn run_case(case: Case, opts: &Options, ecu: Option<&mut EcuNode>) -> Result<Row, Table5Error> {
    run_with_actuator(case, case.actuator(), opts, ecu)
}

/// As [`run_case`] with an explicit emulated actuator (e.g. ideal, for studies); the row is
/// labelled `case`.
pub fn run_with_actuator(
    case: Case,
    actuator: ActuatorModel,
    opts: &Options,
    ecu: Option<&mut EcuNode>,
) -> Result<Row, Table5Error> {
    let cycle_us = harness::SENSOR_CYCLE_US;
    let mut rig = SimRig::new(&opts.calibration, actuator, &opts.road)?;
    let run = Lockstep::for_duration(opts.duration_s, cycle_us);
    harness::run_lockstep(&mut rig, ecu, run, |_, _| {})?;
    let mut ours = rig.bench.metrics().row();
    if case == Case::Passive {
        ours.peak_v = f64::NAN;
        ours.rms_v = f64::NAN;
    }
    Ok(Row {
        case,
        ours,
        paper: case.paper(),
        rejected_commands: rig.node.rejected_commands(),
        motor_off_cycles: rig.motor_off_cycles,
        peak_motor_current_a: rig.peak_motor_current_a,
        peak_road_error_m: rig.peak_road_error_m,
    })
}

/// What the actuator self-test read on the simulated bench ([`self_test_on_the_bench`]).
#[derive(Debug, Clone, Copy)]
pub struct BenchSelfTest {
    /// The ECU's mode when the test was asked for.
    pub mode_at_start: can_protocol::EcuMode,
    /// The node accepted the start (SAFE, the force at zero).
    pub started: bool,
    /// The bridge reported the bench stationary (`PlantStatus.FlagStationary`) at the start.
    pub stationary_at_start: bool,
    /// The report at the end of the run.
    pub report: ecu::self_test::SelfTestReport,
}

/// The ECU side of [`self_test_on_the_bench`]: sensor frames stamped inside `gap_us` never
/// reach the node (so it times out to SAFE); at `start_us` the self-test is asked for.
struct SelfTestDriver<'a> {
    node: &'a mut EcuNode,
    gap_us: std::ops::Range<u64>,
    start_us: u64,
    params: ecu::self_test::SelfTestParams,
    stationary: &'a std::cell::Cell<bool>,
    asked: Option<BenchSelfTest>,
}

impl EcuSide for SelfTestDriver<'_> {
    fn on_frame(&mut self, rx: &RxFrame, out: &mut Vec<CanFrame>) {
        if self.gap_us.contains(&rx.t_us) {
            return;
        }
        if rx.t_us >= self.start_us && self.asked.is_none() {
            let mode_at_start = self.node.supervisor().state();
            let started = self.node.start_self_test(self.params);
            self.asked = Some(BenchSelfTest {
                mode_at_start,
                started,
                stationary_at_start: self.stationary.get(),
                report: self.node.self_test_report(),
            });
        }
        EcuSide::on_frame(self.node, rx, out);
    }
    fn on_tick(&mut self, now_us: u64, out: &mut Vec<CanFrame>) {
        EcuSide::on_tick(self.node, now_us, out);
    }
    fn on_tx_dropped(&mut self) {
        EcuSide::on_tx_dropped(self.node);
    }
}

/// The actuator self-test (UDS routine 0x0201, [`ecu::self_test`], with the shipped
/// description's parameters) against the simulated bench, as a workshop would run it: the
/// road servo held still, the ECU made SAFE by 10 T_safe without sensor frames (kept SAFE:
/// `recover_good_frames` beyond the run), the test asked for once the SAFE ramp is over and
/// the bench stationary, run to its end. `actuator` is the emulated actuator, on the bench of
/// `opts.calibration` (`opts.road` is replaced by the flat road).
pub fn self_test_on_the_bench(
    actuator: ActuatorModel,
    opts: &Options,
    ecu_cfg: &EcuConfig,
) -> Result<BenchSelfTest, Table5Error> {
    let desc = diag::Description::shipped().map_err(|e| Table5Error::Ecu(e.to_string()))?;
    let routine = desc
        .routines
        .iter()
        .find(|r| r.name == "actuator_self_test")
        .ok_or_else(|| Table5Error::Ecu("no actuator_self_test routine".into()))?;
    let mut cfg = *ecu_cfg;
    cfg.supervisor.recover_good_frames = 100_000;
    cfg.validate()
        .map_err(|e| Table5Error::Ecu(e.to_string()))?;
    let params =
        ecu::self_test::SelfTestParams::new(&routine.parameters, &cfg).map_err(Table5Error::Ecu)?;
    let cycle_us = harness::SENSOR_CYCLE_US;
    let flat = RoadSpec::BumpDip { scale: 0.0 };
    let mut rig = SimRig::new(&opts.calibration, actuator, &flat)?;
    // No frame for 10 T_safe (the DBC's E2ETimeoutMs): SAFE on the timeout. The test is asked
    // for once the SAFE ramp has ended and the bench reports itself stationary (the flat road
    // from the start), with 100 ms to spare.
    const GAP_FROM_US: u64 = 1_000_000;
    let gap_end_us = GAP_FROM_US + 10 * cfg.supervisor.t_safe_us;
    let ramp_us = (cfg.monitor.safe_ramp_ms * 1e3) as u64;
    let start_us = (gap_end_us + ramp_us).max(plant_emulator::road::STILL_FOR_US) + 100_000;
    let mut node = EcuNode::new(&cfg);
    let stationary = std::cell::Cell::new(false);
    let mut driver = SelfTestDriver {
        node: &mut node,
        gap_us: GAP_FROM_US..gap_end_us,
        start_us,
        params,
        stationary: &stationary,
        asked: None,
    };
    let run = Lockstep::for_duration(3.0, cycle_us);
    harness::run_lockstep(&mut rig, Some(&mut driver), run, |_, rig| {
        stationary.set(rig.node.stationary());
    })?;
    let mut asked = driver
        .asked
        .ok_or_else(|| Table5Error::Ecu("the self-test was never asked for".into()))?;
    asked.report = node.self_test_report();
    Ok(asked)
}

/// RMS acceleration reduction of `row` against `passive` [-] (0.9 = 90 %).
pub fn rms_reduction(passive: &Row, row: &Row) -> f64 {
    1.0 - row.ours.rms_accel_mps2 / passive.ours.rms_accel_mps2
}

/// The ECU configuration of the table: the `ecu` crate's rig preset (Section 6: m_s0 = 2,
/// k_s0 = 800, b_s0 = 6, S = 2, w from `EcuConfig::rig()`), with its estimator told the
/// bench's encoder step `1 / sprung_counts_per_metre` (39 um for the 10-bit encoders).
pub fn rig_ecu_config(cal: &Calibration) -> EcuConfig {
    let mut cfg = EcuConfig::rig();
    cfg.estimator.position_step_m = 1.0 / cal.encoders.sprung_counts_per_metre;
    cfg
}

/// Table 5: passive, dead-zone (law alone and with the dead-zone inverse) and hysteresis rows
/// with the `ecu` crate's node configured by `ecu_cfg` (normally [`rig_ecu_config`]), one
/// fresh ECU per row. Each row's `[actuator_compensation] kind` is the case's
/// ([`Case::compensation`]); its parameters are `ecu_cfg`'s (Section 6's dead-zone when it
/// has no table).
pub fn run(opts: &Options, ecu_cfg: &EcuConfig) -> Result<Vec<Row>, Table5Error> {
    let mut rows = Vec::with_capacity(Case::ALL.len());
    for case in Case::ALL {
        let cfg = ecu_cfg.with_compensation_kind(case.compensation());
        cfg.validate()
            .map_err(|e| Table5Error::Ecu(e.to_string()))?;
        let row = if case == Case::Passive {
            run_case(case, opts, None)?
        } else {
            let mut node = EcuNode::new(&cfg);
            run_case(case, opts, Some(&mut node))?
        };
        rows.push(row);
    }
    Ok(rows)
}

/// Table 5 with the defaults: `config/sim-bench.toml`, road 3, 15 s, the ECU's rig preset.
pub fn run_default() -> Result<Vec<Row>, Table5Error> {
    let opts = Options::default();
    let cfg = rig_ecu_config(&opts.calibration);
    run(&opts, &cfg)
}

/// The rows as a text table, ours beside the paper's (what `tables --rig` prints).
pub fn format_rows(rows: &[Row]) -> String {
    use std::fmt::Write as _;
    let f = |v: f64| {
        if v.is_nan() {
            "     -".to_string()
        } else {
            format!("{v:8.4}")
        }
    };
    let mut s = String::new();
    let _ = writeln!(
        s,
        "Table 5 (rig, road 3, simulated bench over the in-process bus; paper in brackets)"
    );
    let _ = writeln!(
        s,
        "{:<20} {:>19} {:>19} {:>19} {:>19} {:>19} {:>19} {:>19}",
        "",
        "peak accel [m/s2]",
        "RMS accel [m/s2]",
        "peak v",
        "RMS v",
        "peak xi",
        "peak psi",
        "RMS psi"
    );
    let passive = rows.iter().find(|r| r.case == Case::Passive);
    for r in rows {
        let o = r.ours;
        let p = r.paper;
        let pair = |a: f64, b: f64| format!("{} ({})", f(a), f(b).trim());
        let _ = write!(
            s,
            "{:<20} {:>19} {:>19} {:>19} {:>19} {:>19} {:>19} {:>19}",
            r.case.label(),
            pair(o.peak_accel_mps2, p.peak_accel_mps2),
            pair(o.rms_accel_mps2, p.rms_accel_mps2),
            pair(o.peak_v, p.peak_v),
            pair(o.rms_v, p.rms_v),
            pair(o.peak_rsd, p.peak_rsd),
            pair(o.peak_rtf, p.peak_rtf),
            pair(o.rms_rtf, p.rms_rtf),
        );
        if let (Some(pa), true) = (passive, r.case != Case::Passive) {
            let _ = write!(s, "  RMS cut {:.1} %", 100.0 * rms_reduction(pa, r));
        }
        let _ = writeln!(s);
    }
    s
}
