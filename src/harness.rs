//! The one lockstep closed-loop driver: a plant side and an ECU side as two endpoints of the
//! in-process bus, in virtual time, one thread, deterministic.
//!
//! Every run of the stack in lockstep goes through [`run_lockstep`]: `run` and `sweep` (plant
//! emulator), `tables --rig` (the rig bridge's simulated bench) and the cross-crate
//! closed-loop tests. One cycle `k` at `t = k * cycle_us`:
//! 1. [`PlantSide::sense`]: the plant samples its sensors and returns the sampling instant;
//!    its frames are queued.
//! 2. The bus transmits them stamped with that instant (the one stamping rule: a frame is
//!    received at the instant its values were sampled; the bus adds no latency in lockstep).
//! 3. The ECU handles each frame (event-driven: the command leaves in the same call), then
//!    its watchdog tick runs at the same instant; the bus transmits its frames.
//! 4. The plant takes the frames addressed to it, then [`PlantSide::actuate`] applies the
//!    command in force and integrates; the frames it returns leave at the next transmission.
//!
//! Every frame that cannot be queued is counted on the side that sent it ([`SendStats`]), and
//! the ECU side is told ([`EcuSide::on_tx_dropped`]), as its real-time shell does.

use can_protocol::{AppMessage, CanFrame, RxFrame, SensorSample};
use can_transport::{BusConfig, CanTx, InprocBus};

/// The nominal loop period \[us\]: the DBC's cycle time of the sensor frame.
pub const SENSOR_CYCLE_US: u64 = SensorSample::SPEC.cycle_time_us();

/// The plant half of the loop (the quarter-car emulator, or a simulated bench behind the rig
/// bridge). Frames out are pushed into `out`, which the harness clears before each call.
pub trait PlantSide {
    /// Why the plant cannot go on (a bench fault, say).
    type Error;
    /// Samples the sensors for the cycle starting at `now_us`; returns the sampling instant
    /// \[us\] (the receive stamp of the frames pushed into `out`).
    fn sense(&mut self, now_us: u64, out: &mut Vec<CanFrame>) -> Result<u64, Self::Error>;
    /// A frame from the bus (the ECU's command and status).
    fn on_frame(&mut self, rx: &RxFrame);
    /// Applies the command in force and advances the cycle starting at `now_us`.
    fn actuate(&mut self, now_us: u64, out: &mut Vec<CanFrame>) -> Result<(), Self::Error>;
}

/// The ECU half of the loop.
pub trait EcuSide {
    /// A frame from the bus; the frames to send in answer go into `out`.
    fn on_frame(&mut self, rx: &RxFrame, out: &mut Vec<CanFrame>);
    /// The watchdog tick at `now_us`.
    fn on_tick(&mut self, now_us: u64, out: &mut Vec<CanFrame>);
    /// One of its frames could not be queued.
    fn on_tx_dropped(&mut self) {}
}

/// Frames one side queued and could not queue.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SideStats {
    /// Frames queued.
    pub sent: u64,
    /// Frames the bus refused (full queue, or any other send error).
    pub dropped: u64,
}

/// What both sides sent.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SendStats {
    /// The plant side.
    pub plant: SideStats,
    /// The ECU side.
    pub ecu: SideStats,
    /// Frames the bus transmitted.
    pub wire_frames: u64,
}

/// A lockstep run's cycle count and period.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Lockstep {
    /// Cycles to run.
    pub cycles: u64,
    /// Period \[us\].
    pub cycle_us: u64,
}

impl Lockstep {
    /// `duration_s` at `cycle_us`, rounded to whole cycles.
    pub fn for_duration(duration_s: f64, cycle_us: u64) -> Self {
        Lockstep {
            cycles: (duration_s * 1e6 / cycle_us as f64).round() as u64,
            cycle_us,
        }
    }
}

/// Queues `frames` on `ep`, counting each; `on_drop` runs once per frame refused.
fn send_all(
    ep: &mut impl CanTx,
    stats: &mut SideStats,
    frames: &[CanFrame],
    mut on_drop: impl FnMut(),
) {
    for f in frames {
        match ep.try_send(f) {
            Ok(()) => stats.sent += 1,
            Err(_) => {
                stats.dropped += 1;
                on_drop();
            }
        }
    }
}

/// Runs the loop for `run.cycles` cycles; without an ECU the plant runs open loop (its frames
/// are drained, nothing answers). `each_cycle(k, plant)` is called after each cycle.
pub fn run_lockstep<P: PlantSide, E: EcuSide>(
    plant: &mut P,
    mut ecu: Option<&mut E>,
    run: Lockstep,
    mut each_cycle: impl FnMut(u64, &P),
) -> Result<SendStats, P::Error> {
    let bus = InprocBus::new(BusConfig::lockstep());
    let mut plant_ep = bus.endpoint("plant");
    let mut ecu_ep = bus.endpoint("ecu");
    let mut stats = SendStats::default();
    let mut out = Vec::with_capacity(8);
    for k in 0..run.cycles {
        let now = k * run.cycle_us;
        out.clear();
        let sampled_at = plant.sense(now, &mut out)?;
        send_all(&mut plant_ep, &mut stats.plant, &out, || {});
        bus.advance_to(sampled_at);
        match ecu.as_deref_mut() {
            Some(ecu) => {
                while let Some(rx) = ecu_ep.try_recv() {
                    out.clear();
                    ecu.on_frame(&rx, &mut out);
                    send_all(&mut ecu_ep, &mut stats.ecu, &out, || ecu.on_tx_dropped());
                }
                out.clear();
                ecu.on_tick(sampled_at, &mut out);
                send_all(&mut ecu_ep, &mut stats.ecu, &out, || ecu.on_tx_dropped());
                bus.flush();
            }
            None => while ecu_ep.try_recv().is_some() {},
        }
        while let Some(rx) = plant_ep.try_recv() {
            plant.on_frame(&rx);
        }
        out.clear();
        plant.actuate(now, &mut out)?;
        send_all(&mut plant_ep, &mut stats.plant, &out, || {});
        each_cycle(k, plant);
    }
    stats.wire_frames = bus.wire_frames();
    Ok(stats)
}

/// The plant emulator's node: one call integrates the cycle with the command in force and
/// samples at its end, so the frames are stamped one period after the cycle's start.
impl PlantSide for plant_emulator::node::PlantNode {
    type Error = std::convert::Infallible;
    fn sense(&mut self, now_us: u64, out: &mut Vec<CanFrame>) -> Result<u64, Self::Error> {
        out.extend(self.cycle(now_us).iter());
        Ok(now_us + self.config().cycle_us)
    }
    fn on_frame(&mut self, rx: &RxFrame) {
        plant_emulator::node::PlantNode::on_frame(self, rx);
    }
    fn actuate(&mut self, _now_us: u64, _out: &mut Vec<CanFrame>) -> Result<(), Self::Error> {
        Ok(())
    }
}

impl EcuSide for ecu::node::EcuNode {
    fn on_frame(&mut self, rx: &RxFrame, out: &mut Vec<CanFrame>) {
        out.extend_from_slice(ecu::node::EcuNode::on_frame(self, rx).as_slice());
    }
    fn on_tick(&mut self, now_us: u64, out: &mut Vec<CanFrame>) {
        out.extend_from_slice(ecu::node::EcuNode::on_tick(self, now_us).as_slice());
    }
    fn on_tx_dropped(&mut self) {
        self.record_tx_dropped();
    }
}
