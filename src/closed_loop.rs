//! Closed-loop runs: the plant emulator and the ECU as two CAN nodes on one bus (the stack
//! path), or the controller in continuous time on exact states (the ideal path).
//!
//! The stack path uses the same sans-IO node cores as the standalone `plant-emulator` and
//! `ecu` binaries: every sensor value and command crosses the bus as a DBC frame with E2E
//! protection, through the ECU's checker, supervisor and estimator, and the plant's command
//! checker and watchdog. Nothing here reads a plant state to control it.

use std::time::Instant;

use std::cell::Cell;

use crate::harness::{self, EcuSide, Lockstep, PlantSide};
use anyhow::{anyhow, bail, Context, Result};
use can_protocol::{CanFrame, RxFrame};
use can_transport::InprocBus;
use ecu::config::{ControllerKind, EcuConfig};
use ecu::controller::{LdoSmcContinuous, LdoSmcParams};
use ecu::estimator::{KalmanModel, RideHeightModel, WheelEstimator, WheelMeasurement, WheelModel};
use ecu::node::EcuNode;
use plant_emulator::node::{PlantNode, PlantNodeConfig};
use plant_emulator::prelude::*;
use serde::Serialize;

/// Nominal bus period [us] (the DBC's SprungSensors cycle time).
pub const CYCLE_US: u64 = harness::SENSOR_CYCLE_US;

/// Which controller runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ControllerChoice {
    /// LDO-SMC (eqs 25-32) with the ECU's estimator.
    LdoSmc,
    /// v = 0.
    Passive,
    /// Skyhook damper.
    Skyhook,
}

impl ControllerChoice {
    /// Row label fragment.
    pub fn label(self) -> &'static str {
        match self {
            Self::LdoSmc => "LDO-SMC",
            Self::Passive => "Passive",
            Self::Skyhook => "Skyhook",
        }
    }
}

/// Where the controller runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum PathChoice {
    /// Two CAN nodes on a bus.
    Stack,
    /// Continuous time, exact states.
    Ideal,
}

/// Everything that defines one run.
#[derive(Debug, Clone, Serialize)]
pub struct RunSpec {
    /// Human-readable name of the road.
    pub road_name: String,
    /// Road.
    #[serde(skip)]
    pub road: RoadSpec,
    /// Actuator model.
    pub actuator: ActuatorConfig,
    /// Plant parameters.
    #[serde(skip)]
    pub params: QuarterCarParams,
    /// Name of the parameter preset.
    pub params_name: String,
    /// Sensor model (stack path only).
    pub sensors: SensorConfig,
    /// Controller.
    pub controller: ControllerChoice,
    /// ECU configuration (gains, estimator, supervisor, limits).
    #[serde(skip)]
    pub ecu: EcuConfig,
    /// The paper's law for the ideal path (eqs 31-32 as printed, with the preset's w:
    /// the paper-fit 900 rad/s for `car`, 315,000 1/s for `car-as-printed`).
    #[serde(skip)]
    pub ideal_law: LdoSmcParams,
    /// Path.
    pub path: PathChoice,
    /// Duration [s].
    pub duration_s: f64,
    /// RK4 sub-steps per bus cycle.
    pub substeps: u32,
    /// Bus (and ECU) period [us]; the DBC's nominal value is 1000.
    pub cycle_us: u64,
    /// Plant node configuration (watchdog, periods).
    #[serde(skip)]
    pub plant_node: PlantNodeConfig,
    /// Seed (road and sensors).
    pub seed: u64,
}

/// Per-cycle samples for plots.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Trace {
    /// Time [s].
    pub t_s: Vec<f64>,
    /// Sprung displacement x1 [m].
    pub x1_m: Vec<f64>,
    /// Sprung acceleration [m/s^2].
    pub accel_mps2: Vec<f64>,
    /// Control input v applied by the plant.
    pub v: Vec<f64>,
    /// Actuator output N(v) [N].
    pub force_n: Vec<f64>,
    /// RSD, eq (16).
    pub rsd: Vec<f64>,
    /// RTF, eq (17).
    pub rtf: Vec<f64>,
    /// Road height [m].
    pub road_m: Vec<f64>,
}

impl Trace {
    fn push(&mut self, o: &StepOutput) {
        self.t_s.push(o.t_s);
        self.x1_m.push(o.state[0]);
        self.accel_mps2.push(o.sprung_accel_mps2);
        self.v.push(o.command_v);
        self.force_n.push(o.actuator_force_n);
        self.rsd.push(o.rsd);
        self.rtf.push(o.rtf);
        self.road_m.push(o.road.z_m);
    }
}

/// What the ECU reported over the run (stack path).
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct EcuSummary {
    /// Supervisor state transitions.
    pub state_transitions: u32,
    /// Rejected sensor frames.
    pub rejected_frames: u64,
    /// Good sensor frames.
    pub good_frames: u64,
    /// Commands sent.
    pub commands: u64,
    /// Missed cycles (deadline watchdog).
    pub missed_cycles: u64,
    /// Overruns.
    pub overruns: u64,
    /// Frames dropped on a full transmit queue.
    pub tx_dropped: u64,
    /// Commands saturated.
    pub saturated: u64,
    /// Safety-monitor detections (plausibility, second sender, flapping; each holds SAFE):
    /// a clean run's false alarms.
    pub safety_alarms: u32,
    /// The largest values the plausibility monitor's checks saw.
    pub monitor_peaks: ecu::monitor::Peaks,
    /// Commands rate limited.
    pub rate_limited: u64,
    /// Final supervisor mode.
    pub final_mode: &'static str,
}

/// What the plant node reported (stack path).
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct PlantSummary {
    /// Commands accepted.
    pub commands_accepted: u64,
    /// Commands rejected by the E2E check.
    pub commands_rejected: u64,
    /// Cycles with the command watchdog expired (zero force).
    pub timeout_cycles: u64,
    /// Frames over the wire.
    pub wire_frames: u64,
    /// Plant frames dropped on a full transmit queue.
    pub tx_dropped: u64,
}

/// The result of one run.
#[derive(Debug, Clone, Serialize)]
pub struct RunResult {
    /// The paper's table columns.
    pub metrics: RideRow,
    /// Extra ride statistics.
    pub extras: RideExtras,
    /// ECU statistics (stack path).
    pub ecu: Option<EcuSummary>,
    /// Plant node statistics (stack path).
    pub plant: Option<PlantSummary>,
    /// Real-time figures (real-time stack only).
    pub realtime: Option<RealtimeSummary>,
    /// Simulated time [s].
    pub sim_s: f64,
    /// Wall time [s].
    pub wall_s: f64,
    /// Per-cycle samples (when asked for).
    #[serde(skip)]
    pub trace: Option<Trace>,
}

impl RunResult {
    /// Simulated seconds per wall second.
    pub fn speedup(&self) -> f64 {
        self.sim_s / self.wall_s.max(1e-9)
    }
}

/// Progress callback: called with (cycles done, cycles in all).
pub type Progress<'a> = &'a mut dyn FnMut(u64, u64);

fn build_sim(spec: &RunSpec, sensors: SensorConfig) -> Result<QuarterCarSim> {
    let actuator = spec
        .actuator
        .build()
        .with_context(|| format!("actuator {:?}", spec.actuator))?;
    let road = spec
        .road
        .build(None)
        .with_context(|| format!("road {}", spec.road_name))?;
    let h = spec.cycle_us as f64 * 1e-6 / f64::from(spec.substeps.max(1));
    QuarterCarSim::new(spec.params, actuator, road, sensors, h).map_err(|e| anyhow!("plant: {e}"))
}

fn cycles(spec: &RunSpec) -> Result<u64> {
    if !(spec.duration_s.is_finite() && spec.duration_s > 0.0) {
        bail!(
            "duration {} s: must be a finite number > 0",
            spec.duration_s
        );
    }
    if spec.cycle_us == 0 {
        bail!("cycle_us must be > 0");
    }
    Ok((spec.duration_s / (spec.cycle_us as f64 * 1e-6)).round() as u64)
}

/// The ECU configuration a run uses, with the chosen controller kind.
fn ecu_config(spec: &RunSpec) -> Result<EcuConfig> {
    let mut cfg = spec.ecu;
    cfg.period_us = spec.cycle_us;
    cfg.controller.kind = match spec.controller {
        ControllerChoice::LdoSmc => ControllerKind::LdoSmc,
        ControllerChoice::Passive => ControllerKind::Passive,
        ControllerChoice::Skyhook => ControllerKind::Skyhook,
    };
    cfg.validate()
        .map_err(|e| anyhow!("ECU configuration refused: {e}"))?;
    Ok(cfg)
}

/// The two nodes of a stack run, configured for the spec's period.
pub fn build_nodes(spec: &RunSpec) -> Result<(u64, EcuConfig, PlantNode, EcuNode)> {
    let n = cycles(spec)?;
    let cfg = ecu_config(spec)?;
    let sim = build_sim(spec, spec.sensors)?;
    let mut node_cfg = spec.plant_node;
    node_cfg.cycle_us = spec.cycle_us;
    let plant = PlantNode::new(sim, node_cfg);
    let ecu = EcuNode::new(&cfg);
    Ok((n, cfg, plant, ecu))
}

/// Below this the wheel accelerometer alone does not tell x3 and x4 (its leaky double
/// integration's corner) [Hz]: under the body's 1 Hz resonance, whose d1 the observer's drift
/// follows anyway.
pub const WHEEL_HIGHPASS_HZ: f64 = 0.5;

/// The ECU's wheel estimator for the wheel sensors fitted to the plant (the ECU told their
/// data sheets, as it is told the body accelerometer's; their anti-alias band is the ECU's
/// `[estimator] accel_band_hz`, as for the body part), or `None` without a wheel
/// accelerometer.
fn wheel_estimator(s: &SensorConfig, cfg: &EcuConfig) -> Result<Option<WheelEstimator>> {
    let Some(a) = s.wheel_accel else {
        return Ok(None);
    };
    let e = &cfg.estimator;
    let model = WheelModel {
        accel: KalmanModel {
            accel_noise_density: a.noise_density,
            accel_band_hz: e.accel_band_hz,
            accel_step: a.quantum_mps2,
            ..KalmanModel::default()
        },
        ride_height: s.ride_height.map(|r| RideHeightModel {
            step_m: r.step_m,
            noise_m: r.noise_m,
        }),
        highpass_hz: WHEEL_HIGHPASS_HZ,
    };
    let w = WheelEstimator::new(&cfg.ldo_params(), &model, e.position_step_m, cfg.dt())?;
    Ok(Some(w))
}

/// The paths that do not carry the wheel sensors refuse a spec that fits them.
fn no_wheel_sensors(spec: &RunSpec, path: &str) -> Result<()> {
    if spec.sensors.wheel_accel.is_some() || spec.sensors.ride_height.is_some() {
        bail!("{path}: the wheel sensors are carried by the lockstep stack only (the `sensors` study)");
    }
    Ok(())
}

/// The plant side of a lockstep run, handing its wheel sensors' samples beside the bus when
/// they are fitted (the DBC has no frame for them: the `sensors` study).
struct WheelPlant<'a> {
    node: &'a mut PlantNode,
    sample: Option<&'a Cell<WheelMeasurement>>,
}

impl PlantSide for WheelPlant<'_> {
    type Error = std::convert::Infallible;
    fn sense(&mut self, now_us: u64, out: &mut Vec<CanFrame>) -> Result<u64, Self::Error> {
        let t = PlantSide::sense(self.node, now_us, out)?;
        if let (Some(cell), Some(o)) = (self.sample, self.node.last_output()) {
            cell.set(WheelMeasurement {
                accel_mps2: o.sensors.wheel.accel_mps2,
                deflection_m: o.sensors.wheel.deflection_m,
            });
        }
        Ok(t)
    }
    fn on_frame(&mut self, rx: &RxFrame) {
        PlantSide::on_frame(self.node, rx);
    }
    fn actuate(&mut self, now_us: u64, out: &mut Vec<CanFrame>) -> Result<(), Self::Error> {
        PlantSide::actuate(self.node, now_us, out)
    }
}

/// The ECU side of a lockstep run, given this cycle's wheel sample before each frame.
struct WheelEcu<'a> {
    node: &'a mut EcuNode,
    sample: Option<&'a Cell<WheelMeasurement>>,
}

impl EcuSide for WheelEcu<'_> {
    fn on_frame(&mut self, rx: &RxFrame, out: &mut Vec<CanFrame>) {
        if let Some(cell) = self.sample {
            self.node.set_wheel_sample(cell.get());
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

/// Stack path, lockstep, in-process bus, one thread, deterministic ([`crate::harness`]).
///
/// Cycle k: the plant integrates [k, k+1] periods with the command in force and samples; the
/// ECU answers the sensor frame (stamped (k+1) periods) in the same call; the plant takes the
/// command, which is in force for the next interval: one sample of transport delay, as on a
/// real bus.
pub fn run_stack_lockstep(
    spec: &RunSpec,
    keep_trace: bool,
    progress: Option<Progress<'_>>,
) -> Result<RunResult> {
    let (n, cfg, mut plant, mut ecu) = build_nodes(spec)?;
    let wheel = wheel_estimator(&spec.sensors, &cfg)?;
    let fitted = wheel.is_some();
    if let Some(w) = wheel {
        ecu.fit_wheel_sensors(w);
    }
    let mut trace = keep_trace.then(Trace::default);
    let mut progress = progress;
    let t0 = Instant::now();
    let run = Lockstep {
        cycles: n,
        cycle_us: spec.cycle_us,
    };
    let beside = Cell::new(WheelMeasurement::default());
    let mut plant_side = WheelPlant {
        node: &mut plant,
        sample: fitted.then_some(&beside),
    };
    let mut ecu_side = WheelEcu {
        node: &mut ecu,
        sample: fitted.then_some(&beside),
    };
    let Ok(sent) = harness::run_lockstep(&mut plant_side, Some(&mut ecu_side), run, |k, side| {
        if let (Some(tr), Some(o)) = (trace.as_mut(), side.node.last_output()) {
            tr.push(o);
        }
        if let Some(p) = progress.as_mut() {
            if k.is_multiple_of(500) {
                p(k, n);
            }
        }
    });
    let wall_s = t0.elapsed().as_secs_f64();
    let metrics = plant.sim().metrics();
    Ok(RunResult {
        metrics: metrics.row(),
        extras: metrics.extras(),
        ecu: Some(ecu_summary(&ecu)),
        plant: Some(plant_summary(&plant, sent.wire_frames, sent.plant.dropped)),
        realtime: None,
        sim_s: n as f64 * spec.cycle_us as f64 * 1e-6,
        wall_s,
        trace,
    })
}

fn ecu_summary(ecu: &EcuNode) -> EcuSummary {
    let c = ecu.counters();
    EcuSummary {
        state_transitions: ecu.supervisor().transitions(),
        rejected_frames: c.rejected_frames,
        good_frames: c.good_frames,
        commands: c.commands,
        missed_cycles: c.missed_cycles,
        overruns: c.overruns,
        tx_dropped: c.tx_dropped,
        saturated: c.saturated,
        rate_limited: c.rate_limited,
        safety_alarms: safety_alarms(ecu),
        monitor_peaks: *ecu.monitor().peaks(),
        final_mode: mode_name(ecu.mode()),
    }
}

/// Monitor detections of a run (plausibility, second sender, flapping): each holds SAFE.
pub fn safety_alarms(ecu: &EcuNode) -> u32 {
    ecu.supervisor().hold_events()
}

fn plant_summary(plant: &PlantNode, wire_frames: u64, tx_dropped: u64) -> PlantSummary {
    let ps = plant.stats();
    PlantSummary {
        commands_accepted: ps.commands_accepted,
        commands_rejected: ps.commands_rejected,
        timeout_cycles: ps.timeout_cycles,
        wire_frames,
        tx_dropped,
    }
}

/// Name of an ECU mode as in the DBC's VAL_ table.
pub fn mode_name(m: can_protocol::EcuMode) -> &'static str {
    use can_protocol::EcuMode::*;
    match m {
        Init => "INIT",
        Active => "ACTIVE",
        Degraded => "DEGRADED",
        Safe => "SAFE",
        Fault => "FAULT",
    }
}

/// Ideal path: the controller in continuous time on exact states, evaluated at every RK4
/// stage; no bus, no sampling, no quantisation (the paper's setting).
pub fn run_ideal(
    spec: &RunSpec,
    keep_trace: bool,
    progress: Option<Progress<'_>>,
) -> Result<RunResult> {
    no_wheel_sensors(spec, "the ideal path")?;
    let n = cycles(spec)?;
    let mut sim = build_sim(spec, SensorConfig::ideal())?;
    let dt = spec.cycle_us as f64 * 1e-6;
    let mut trace = keep_trace.then(Trace::default);
    let mut progress = progress;
    let t0 = Instant::now();
    let c = &spec.ecu.controller;
    let mut each = |o: StepOutput, k: u64| {
        if let Some(tr) = trace.as_mut() {
            tr.push(&o);
        }
        if let Some(p) = progress.as_mut() {
            if k.is_multiple_of(500) {
                p(k, n);
            }
        }
    };
    match spec.controller {
        ControllerChoice::LdoSmc => {
            let law = LdoSmcContinuous::new(spec.ideal_law);
            let mut ctrl = OneStateController {
                z: law.p0(),
                law: |t: f64, x: &State, p: f64| law.v_and_p_dot(t, x[0], x[1], p),
            };
            for k in 0..n {
                each(sim.step_with_controller(&mut ctrl, dt), k);
            }
        }
        ControllerChoice::Passive | ControllerChoice::Skyhook => {
            let gain = if spec.controller == ControllerChoice::Skyhook {
                c.skyhook_c / c.k0
            } else {
                0.0
            };
            let mut ctrl = FnController(move |_t: f64, x: &State| -gain * x[1]);
            for k in 0..n {
                each(sim.step_with_controller(&mut ctrl, dt), k);
            }
        }
    }
    let wall_s = t0.elapsed().as_secs_f64();
    let m = sim.metrics();
    Ok(RunResult {
        metrics: m.row(),
        extras: m.extras(),
        ecu: None,
        plant: None,
        realtime: None,
        sim_s: n as f64 * dt,
        wall_s,
        trace,
    })
}

/// Run on the path the spec names (in-process, lockstep for the stack).
pub fn run(spec: &RunSpec, keep_trace: bool, progress: Option<Progress<'_>>) -> Result<RunResult> {
    match spec.path {
        PathChoice::Stack => run_stack_lockstep(spec, keep_trace, progress),
        PathChoice::Ideal => run_ideal(spec, keep_trace, progress),
    }
}

/// Where the real-time stack runs.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RealtimeBus {
    /// The in-process bus on tokio's clock.
    Inproc,
    /// Two sockets on one SocketCAN interface (e.g. vcan0), one per node.
    SocketCan(String),
}

/// Stack path in real time: the plant's and the ECU's own tokio shells (the code the
/// `plant-emulator` and `ecu` binaries run) as two tasks, on the in-process bus or on two
/// sockets of a SocketCAN interface. The plant keeps absolute 1 ms deadlines and counts its
/// misses; the ECU is event-driven on each sensor frame.
pub fn run_stack_realtime(
    spec: &RunSpec,
    bus: &RealtimeBus,
    keep_trace: bool,
) -> Result<RunResult> {
    use can_protocol::AppMessage;
    use can_protocol::{Command as CmdMsg, SensorSample};
    no_wheel_sensors(spec, "the real-time stack")?;
    let (n, cfg, mut plant, mut ecu) = build_nodes(spec)?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    let wall0 = Instant::now();
    let plant_ref = &mut plant;
    let ecu_ref = &mut ecu;
    let (trace, plant_rep, ecu_rep) = rt.block_on(async move {
        let (plant, ecu) = (plant_ref, ecu_ref);
        let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
        let epoch = std::time::Instant::now();
        let now_us = move || epoch.elapsed().as_micros() as u64;
        let mut trace = keep_trace.then(Trace::default);
        let mut on_cycle = |p: &PlantNode| {
            if let (Some(tr), Some(o)) = (trace.as_mut(), p.last_output()) {
                tr.push(o);
            }
        };
        let mut ecu_stop = stop_rx.clone();
        let ecu_shutdown = async move {
            let _ = ecu_stop.wait_for(|s| *s).await;
        };
        macro_rules! go {
            ($plant_io:expr, $ecu_io:expr) => {{
                let mut plant_io = $plant_io;
                let mut ecu_io = $ecu_io;
                let period = cfg.period_us;
                let ecu_task = async {
                    ecu::shell::run_realtime(ecu, &mut ecu_io, now_us, period, ecu_shutdown)
                        .await
                        .map_err(|e| anyhow!("ECU shell: {e}"))
                };
                let plant_task = async {
                    let r = plant_emulator::shell::run_realtime(
                        plant,
                        &mut plant_io,
                        epoch,
                        n,
                        None,
                        stop_rx,
                        &mut on_cycle,
                    )
                    .await
                    .map_err(|e| anyhow!("plant shell: {e}"));
                    let _ = stop_tx.send(true);
                    r
                };
                let (p, e) = tokio::join!(plant_task, ecu_task);
                (p?, e?)
            }};
        }
        let (p, e) = match bus {
            RealtimeBus::Inproc => {
                let bus = InprocBus::new(can_transport::BusConfig::realtime());
                go!(bus.endpoint("plant"), bus.endpoint("ecu"))
            }
            RealtimeBus::SocketCan(iface) => {
                let plant_io = can_transport::SocketCanTransport::open_with_epoch(
                    iface,
                    &[CmdMsg::SPEC.can_id()],
                    epoch,
                )
                .map_err(|e| anyhow!("plant socket on {iface}: {e}"))?;
                let ecu_io = can_transport::SocketCanTransport::open_with_epoch(
                    iface,
                    &[SensorSample::SPEC.can_id()],
                    epoch,
                )
                .map_err(|e| anyhow!("ECU socket on {iface}: {e}"))?;
                go!(plant_io, ecu_io)
            }
        };
        Ok::<_, anyhow::Error>((trace, p, e))
    })?;
    let wall_s = wall0.elapsed().as_secs_f64();
    let metrics = plant.sim().metrics();
    Ok(RunResult {
        metrics: metrics.row(),
        extras: metrics.extras(),
        ecu: Some(ecu_summary(&ecu)),
        plant: Some(plant_summary(
            &plant,
            plant_rep.frames_sent + ecu_rep.frames_out,
            plant_rep.tx_queue_full,
        )),
        realtime: Some(RealtimeSummary {
            plant_deadline_misses: plant_rep.deadline_misses,
            ecu_max_latency_us: ecu_rep.max_latency_us,
            ecu_mean_latency_us: ecu_rep.mean_latency_us,
        }),
        sim_s: n as f64 * spec.cycle_us as f64 * 1e-6,
        wall_s,
        trace,
    })
}

/// Timing figures of a real-time run.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct RealtimeSummary {
    /// Plant cycles that started a whole period late.
    pub plant_deadline_misses: u64,
    /// Largest ECU receive-to-send latency [us].
    pub ecu_max_latency_us: u64,
    /// Mean ECU receive-to-send latency [us].
    pub ecu_mean_latency_us: f64,
}
