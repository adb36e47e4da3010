//! Thin tokio shells that run a [`PlantNode`] on any transport (SocketCAN, in-process bus).
//!
//! * [`run_realtime`]: absolute deadlines `epoch + k T` on tokio's monotonic clock; frames are
//!   fed to the node as they arrive; a cycle that starts a whole period (or more) late counts as
//!   a deadline miss (reported in PlantStatus); the lateness of every cycle is also tracked
//!   (max and mean in the report). tokio's timer has 1 ms granularity, so wake-ups are
//!   typically 0-1 ms late: that is jitter, not a miss. A late cycle still runs (physics time
//!   never skips); it is not retried or dropped.
//! * [`run_lockstep`]: deterministic virtual time `k T`. After sending sensor frame k it waits
//!   for the command whose SensorCounterEcho answers it, at most `lockstep_timeout` of wall
//!   time, then advances anyway (counted), so it never hangs.
//!
//! Both stop early when `stop` becomes true (SIGINT/SIGTERM in the binary) and then send a
//! final PlantStatus with state STOPPED.
//!
//! Bus error reports ([`CanRx::take_bus_error`]) go to [`PlantNode::on_bus_error`] as soon as
//! `recv_until` returns; that early return is not a deadline (the cycle still waits for its
//! tick, lockstep for its answer).

use crate::node::PlantNode;
use can_transport::{CanRx, CanTx, RxError, TxError, TxStats};
use std::time::Duration;
use std::time::Instant;
use thiserror::Error;
use tokio::sync::watch;

/// What a shell run did.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct ShellReport {
    /// Bus cycles run.
    pub cycles: u64,
    /// Realtime: cycles started a whole period (or more) late.
    pub deadline_misses: u64,
    /// Realtime: largest cycle start lateness \[us\].
    pub max_lateness_us: u64,
    /// Realtime: mean cycle start lateness \[us\].
    pub mean_lateness_us: f64,
    /// Lockstep: cycles advanced without an answering command.
    pub lockstep_timeouts: u64,
    /// Frames sent.
    pub frames_sent: u64,
    /// Frames dropped on a full transmit queue.
    pub tx_queue_full: u64,
    /// Stopped by the `stop` signal before the end.
    pub stopped_early: bool,
    /// Realtime with a hold: cycles the car stood still before the road started.
    pub hold_cycles: u64,
}

/// A transport failure that ends the run.
#[derive(Debug, Error)]
pub enum ShellError {
    /// Receive failed.
    #[error("receive: {0}")]
    Rx(#[from] RxError),
    /// Transmit failed (other than a full queue, which is counted).
    #[error("transmit: {0}")]
    Tx(#[from] TxError),
    /// The ECU's commands did not say ACTIVE within the hold.
    #[error("no ACTIVE command from the ECU within the {cycles}-cycle hold")]
    HoldTimeout {
        /// Hold cycles run.
        cycles: u64,
    },
}

fn send_all<T: CanTx>(
    io: &mut T,
    frames: impl Iterator<Item = can_protocol::CanFrame>,
    tx: &mut TxStats,
) -> Result<(), ShellError> {
    for f in frames {
        tx.send(io, &f)?;
    }
    Ok(())
}

/// Feeds every waiting bus error report to the node (at `now_us`, or at the report's receive
/// time when `None`); returns whether there was one.
fn take_bus_errors<T: CanRx>(node: &mut PlantNode, io: &mut T, now_us: Option<u64>) -> bool {
    let mut any = false;
    while let Some((report, t_us)) = io.take_bus_error() {
        any = true;
        node.on_bus_error(&report, now_us.unwrap_or(t_us));
    }
    any
}

fn finish<T: CanTx>(
    node: &mut PlantNode,
    io: &mut T,
    mut report: ShellReport,
    mut tx: TxStats,
) -> Result<ShellReport, ShellError> {
    if let Some(f) = node.stop_frame() {
        tx.send(io, &f)?;
    }
    report.frames_sent = tx.sent;
    report.tx_queue_full = tx.queue_full;
    Ok(report)
}

/// A precise cycle clock: a std thread sleeping to each absolute deadline (the kernel's
/// hrtimers, tens of us) and announcing cycle k on a channel. tokio's own timer wheel has 1 ms
/// granularity, which at a 1 ms period bunches cycles; std::thread::sleep does not.
fn spawn_ticker(
    epoch: Instant,
    period: Duration,
    cycles: u64,
) -> tokio::sync::mpsc::UnboundedReceiver<u64> {
    let (tx, rx) = tokio::sync::mpsc::unbounded_channel();
    let epoch: std::time::Instant = epoch;
    std::thread::Builder::new()
        .name("plant-ticker".into())
        .spawn(move || {
            for k in 0..cycles {
                let due = epoch + period * (k as u32);
                let now = std::time::Instant::now();
                if due > now {
                    std::thread::sleep(due - now);
                }
                if tx.send(k).is_err() {
                    return; // the shell has finished
                }
            }
        })
        .expect("spawning the ticker thread");
    rx
}

/// Real-time shell. `epoch` must be the transport's time base (received `t_us` count from it).
/// `on_cycle` is called after every road cycle (trace writing). Cycle k starts at the absolute
/// deadline `epoch + k period` (so lateness never accumulates), told by a precise ticker thread;
/// frames are received in between.
///
/// With `hold_max_cycles`, the car first stands still ([`PlantNode::hold_cycle`], one frame a
/// period) until the ECU's commands say ACTIVE, at most that many cycles
/// ([`ShellError::HoldTimeout`] after), and the road's `cycles` start then: a car parked while
/// its ECU boots, so a run is not judged on how long the other process took to start.
pub async fn run_realtime<T: CanTx + CanRx>(
    node: &mut PlantNode,
    io: &mut T,
    epoch: Instant,
    cycles: u64,
    hold_max_cycles: Option<u64>,
    mut stop: watch::Receiver<bool>,
    on_cycle: &mut dyn FnMut(&PlantNode),
) -> Result<ShellReport, ShellError> {
    let cycle_us = node.config().cycle_us;
    let period = Duration::from_micros(cycle_us);
    let mut report = ShellReport::default();
    let mut tx = TxStats::default();
    let hold_max = hold_max_cycles.unwrap_or(0);
    let mut ticks = spawn_ticker(epoch, period, hold_max + cycles);
    let mut holding = hold_max_cycles.is_some();
    let mut k = 0u64;
    while holding || report.cycles < cycles {
        let deadline = epoch + Duration::from_micros(k * cycle_us);
        // Safety net if the ticker thread were starved: never wait more than 2 periods late.
        let backstop = deadline + 2 * period;
        loop {
            tokio::select! {
                biased;
                t = ticks.recv() => match t {
                    Some(t) if t >= k => break,
                    Some(_) => {}
                    None => break,
                },
                r = io.recv_until(backstop) => match r? {
                    Some(rx) => { node.on_frame(&rx); }
                    None if take_bus_errors(node, io, None) => {}
                    None => break,
                },
                _ = stop.changed() => {}
            }
            if *stop.borrow() {
                report.stopped_early = true;
                return finish(node, io, report, tx);
            }
        }
        if holding {
            if node.ecu_active() {
                holding = false;
                report.hold_cycles = k;
            } else if k >= hold_max {
                return Err(ShellError::HoldTimeout { cycles: k });
            } else {
                send_all(io, node.hold_cycle().iter().copied(), &mut tx)?;
                k += 1;
                continue;
            }
        }
        let late = Instant::now().saturating_duration_since(deadline);
        let late_us = late.as_micros() as u64;
        let n = report.cycles + 1;
        report.max_lateness_us = report.max_lateness_us.max(late_us);
        report.mean_lateness_us += (late_us as f64 - report.mean_lateness_us) / n as f64;
        if late >= period {
            report.deadline_misses += 1;
            node.note_deadline_misses(1);
        }
        let out = node.cycle(k * cycle_us);
        send_all(io, out.iter().copied(), &mut tx)?;
        report.cycles += 1;
        on_cycle(node);
        k += 1;
    }
    finish(node, io, report, tx)
}

/// Lockstep shell (deterministic virtual time; see the module docs).
pub async fn run_lockstep<T: CanTx + CanRx>(
    node: &mut PlantNode,
    io: &mut T,
    cycles: u64,
    lockstep_timeout: Duration,
    mut stop: watch::Receiver<bool>,
    on_cycle: &mut dyn FnMut(&PlantNode),
) -> Result<ShellReport, ShellError> {
    let cycle_us = node.config().cycle_us;
    let mut report = ShellReport::default();
    let mut tx = TxStats::default();
    for k in 0..cycles {
        let now_us = k * cycle_us;
        let out = node.cycle(now_us);
        send_all(io, out.iter().copied(), &mut tx)?;
        report.cycles += 1;
        on_cycle(node);
        let wall_deadline = Instant::now() + lockstep_timeout;
        loop {
            tokio::select! {
                r = io.recv_until(wall_deadline) => match r? {
                    Some(mut rx) => {
                        // virtual receive time: inside the cycle the command will be applied in
                        rx.t_us = now_us + cycle_us / 2;
                        node.on_frame(&rx);
                        if node.answered() { break; }
                    }
                    None if take_bus_errors(node, io, Some(now_us + cycle_us / 2)) => {}
                    None => { report.lockstep_timeouts += 1; break; }
                },
                _ = stop.changed() => {}
            }
            if *stop.borrow() {
                report.stopped_early = true;
                return finish(node, io, report, tx);
            }
        }
    }
    finish(node, io, report, tx)
}

#[cfg(test)]
mod tests {
    use super::*;
    use can_protocol::{
        AppMessage, Command, EcuMode, PlantState, PlantStatus, Receiver, Sender, SensorSample,
    };
    use can_transport::{BusConfig, InprocBus};
    use embedded_can::Frame as _;

    fn node(cycles_timeout_ms: u64) -> PlantNode {
        let sim = crate::sim::test_car_sim();
        PlantNode::new(
            sim,
            crate::node::PlantNodeConfig {
                cmd_timeout_us: cycles_timeout_ms * 1000,
                ..Default::default()
            },
        )
    }

    /// Lockstep over the real-time in-process bus against a tiny echoing "ECU" task.
    #[tokio::test(flavor = "current_thread")]
    async fn lockstep_pairs_commands_and_stops_cleanly() {
        let bus = InprocBus::new(BusConfig::realtime());
        let mut plant_ep = bus.endpoint("plant");
        let mut ecu_ep = bus.endpoint("ecu");
        let (_stop_tx, stop_rx) = watch::channel(false);
        let ecu = tokio::spawn(async move {
            let mut tx = Sender::<Command>::new();
            let mut rx_sensor = Receiver::<SensorSample>::new();
            let mut answered = 0u32;
            let mut last_status = None;
            loop {
                let deadline = Instant::now() + Duration::from_millis(500);
                match ecu_ep.recv_until(deadline).await.unwrap() {
                    None => break,
                    Some(rx) if rx.frame.raw_id() == SensorSample::SPEC.id => {
                        let counter = rx_sensor.receive_frame(&rx.frame, rx.t_us).check.counter;
                        let f = tx
                            .encode(&Command {
                                mode: EcuMode::Active,
                                sensor_counter_echo: counter.unwrap(),
                                v: 100.0,
                            })
                            .unwrap();
                        ecu_ep.try_send(&f).unwrap();
                        answered += 1;
                    }
                    Some(rx) if rx.frame.raw_id() == PlantStatus::SPEC.id => {
                        last_status = PlantStatus::decode_unchecked(rx.frame.data());
                    }
                    Some(_) => {}
                }
            }
            (answered, last_status)
        });
        let mut n = node(10);
        let mut forces = Vec::new();
        let rep = run_lockstep(
            &mut n,
            &mut plant_ep,
            50,
            Duration::from_millis(200),
            stop_rx,
            &mut |node| forces.push(node.last_output().unwrap().actuator_force_n),
        )
        .await
        .unwrap();
        drop(plant_ep);
        assert_eq!(rep.cycles, 50);
        assert_eq!(rep.lockstep_timeouts, 0);
        // from cycle 1 on every cycle applies the answering command
        assert!(
            forces[1..].iter().all(|f| (*f - 100.0).abs() < 1e-9),
            "{forces:?}"
        );
        let (answered, last) = ecu.await.unwrap();
        assert_eq!(answered, 50);
        assert_eq!(last.unwrap().state, PlantState::Stopped);
    }

    #[tokio::test(flavor = "current_thread")]
    async fn lockstep_never_hangs_without_ecu() {
        let bus = InprocBus::new(BusConfig::realtime());
        let mut plant_ep = bus.endpoint("plant");
        let _other = bus.endpoint("silent");
        let (_s, stop_rx) = watch::channel(false);
        let mut n = node(10);
        let rep = run_lockstep(
            &mut n,
            &mut plant_ep,
            20,
            Duration::from_millis(2),
            stop_rx,
            &mut |_| {},
        )
        .await
        .unwrap();
        assert_eq!(rep.lockstep_timeouts, 20);
        // 20 virtual ms without a command: the watchdog disabled the actuator after 10 ms
        assert!(n.stats().timeout_cycles >= 9, "{:?}", n.stats());
        assert_eq!(n.state(), PlantState::Stopped);
    }

    /// A fake ECU on `ep`: answers every SprungSensors frame, in INIT for the first
    /// `init_frames`, ACTIVE after; returns (sensor frames seen, position of the first one).
    fn fake_ecu(
        mut ep: can_transport::Endpoint,
        init_frames: u32,
    ) -> tokio::task::JoinHandle<(u32, Option<f64>)> {
        tokio::spawn(async move {
            let mut tx = Sender::<Command>::new();
            let mut rx_sensor = Receiver::<SensorSample>::new();
            let (mut seen, mut first) = (0u32, None);
            loop {
                let deadline = Instant::now() + Duration::from_millis(300);
                match ep.recv_until(deadline).await.unwrap() {
                    None => break,
                    Some(rx) if rx.frame.raw_id() == SensorSample::SPEC.id => {
                        let r = rx_sensor.receive_frame(&rx.frame, rx.t_us);
                        if seen == 0 {
                            first = r.value.map(|s| s.position_m);
                        }
                        seen += 1;
                        let mode = if seen > init_frames {
                            EcuMode::Active
                        } else {
                            EcuMode::Init
                        };
                        let cmd = Command {
                            mode,
                            sensor_counter_echo: r.check.counter.unwrap(),
                            v: 0.0,
                        };
                        let _ = ep.try_send(&tx.encode(&cmd).unwrap());
                    }
                    Some(_) => {}
                }
            }
            (seen, first)
        })
    }

    #[tokio::test(flavor = "current_thread")]
    async fn realtime_hold_starts_the_road_once_the_ecu_is_active() {
        let bus = InprocBus::new(BusConfig::realtime());
        let mut plant_ep = bus.endpoint("plant");
        let ecu = fake_ecu(bus.endpoint("ecu"), 8);
        let (_stop_tx, stop_rx) = watch::channel(false);
        let mut n = node(10);
        let mut road_cycles = 0;
        let rep = run_realtime(
            &mut n,
            &mut plant_ep,
            Instant::now(),
            30,
            Some(1000),
            stop_rx,
            &mut |_| road_cycles += 1,
        )
        .await
        .unwrap();
        let (seen, first) = ecu.await.unwrap();
        // 8 INIT answers, the 9th (ACTIVE) answer is in before the next tick: 9 frames held
        assert!((9..=12).contains(&rep.hold_cycles), "{rep:?}");
        assert_eq!((rep.cycles, road_cycles), (30, 30));
        assert_eq!(seen as u64, rep.hold_cycles + 30);
        assert_eq!(first, Some(0.0), "a held car reports the resting state");
        assert!(
            (n.sim().t_s() - 0.030).abs() < 1e-9,
            "only the road's cycles step the physics"
        );
        assert_eq!(n.stats().timeout_cycles, 0);
    }

    #[tokio::test(flavor = "current_thread")]
    async fn realtime_hold_without_an_active_ecu_is_an_error_and_no_road_runs() {
        let bus = InprocBus::new(BusConfig::realtime());
        let mut plant_ep = bus.endpoint("plant");
        let _ecu = fake_ecu(bus.endpoint("ecu"), u32::MAX);
        let (_stop_tx, stop_rx) = watch::channel(false);
        let mut n = node(10);
        let r = run_realtime(
            &mut n,
            &mut plant_ep,
            Instant::now(),
            30,
            Some(20),
            stop_rx,
            &mut |_| {},
        )
        .await;
        assert!(
            matches!(r, Err(ShellError::HoldTimeout { cycles: 20 })),
            "{r:?}"
        );
        assert_eq!(n.sim().t_s(), 0.0);
    }

    #[tokio::test(flavor = "current_thread")]
    async fn realtime_runs_and_stops_on_signal() {
        let bus = InprocBus::new(BusConfig::realtime());
        let mut plant_ep = bus.endpoint("plant");
        let _other = bus.endpoint("listener");
        let (stop_tx, stop_rx) = watch::channel(false);
        let mut n = node(10);
        let mut seen = 0;
        let epoch = Instant::now();
        let handle = tokio::spawn(async move {
            tokio::time::sleep(Duration::from_millis(30)).await;
            stop_tx.send(true).unwrap();
        });
        let rep = run_realtime(
            &mut n,
            &mut plant_ep,
            epoch,
            10_000,
            None,
            stop_rx,
            &mut |_| seen += 1,
        )
        .await
        .unwrap();
        handle.await.unwrap();
        assert!(rep.stopped_early);
        assert!(rep.cycles > 5 && rep.cycles < 1000, "{rep:?}");
        assert_eq!(n.state(), PlantState::Stopped);
        assert_eq!(seen, rep.cycles);
    }
}
