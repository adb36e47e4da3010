//! The lockstep shell on the in-process bus (real-time clock) with the simulated bench: it
//! waits for the command answering each sensor frame, applies it in the same cycle, never hangs
//! without an ECU, and stops with the motor off and a final PlantStatus STOPPED.

use can_protocol::{
    AppMessage, Command, EcuMode, PlantState, PlantStatus, Receiver, Sender, SensorSample,
};
use can_transport::{BusConfig, CanRx, CanTx, InprocBus};
use embedded_can::Frame as _;
use rig_bridge::bench::Bench as _;
use rig_bridge::calibration::Calibration;
use rig_bridge::node::{BridgeNode, RoadPlay};
use rig_bridge::shell::{run_lockstep, LockstepOptions, StopReason};
use rig_bridge::sim::SimBench;
use std::time::Duration;
use std::time::Instant;

/// The bridge under test: the simulated bench at rest, the road plate held, 1 ms cycles.
fn bridge() -> (BridgeNode, SimBench) {
    let cal = Calibration::sim_default();
    let bench = SimBench::new(plant_emulator::params::QuarterCarParams::rig(), &cal, 1e-3).unwrap();
    (BridgeNode::new(cal, 1000, RoadPlay::Hold), bench)
}

/// A stand-in ECU task: answers every sensor frame with v = k (the k-th answer), echoing its
/// counter; returns the number of answers and the last PlantStatus it saw.
fn echo_ecu(
    ep: can_transport::Endpoint,
    start_after: Duration,
) -> tokio::task::JoinHandle<(u32, Option<PlantStatus>)> {
    stand_in_ecu(ep, start_after, false)
}

/// As [`echo_ecu`]; with `ignore_odd`, every other sensor frame (the 1st, 3rd, ...) goes
/// unanswered, as a frame an ECU rejects as stale.
fn stand_in_ecu(
    mut ep: can_transport::Endpoint,
    start_after: Duration,
    ignore_odd: bool,
) -> tokio::task::JoinHandle<(u32, Option<PlantStatus>)> {
    tokio::spawn(async move {
        // A late ECU: whatever was sent before it started never reaches it.
        if !start_after.is_zero() {
            tokio::time::sleep(start_after).await;
            while ep.try_recv().is_some() {}
        }
        let mut tx = Sender::<Command>::new();
        let mut rx_sensor = Receiver::<SensorSample>::new();
        let mut answered = 0u32;
        let mut seen = 0u32;
        let mut last_status = None;
        loop {
            let deadline = Instant::now() + Duration::from_millis(500);
            match ep.recv_until(deadline).await.unwrap() {
                None => break,
                Some(rx) if rx.frame.raw_id() == SensorSample::SPEC.id => {
                    let r = rx_sensor.receive_frame(&rx.frame, rx.t_us);
                    assert!(r.value.is_some(), "{r:?}");
                    let counter = r.check.counter.unwrap();
                    seen += 1;
                    if ignore_odd && seen % 2 == 1 {
                        continue;
                    }
                    let f = tx
                        .encode(&Command {
                            mode: EcuMode::Active,
                            sensor_counter_echo: counter,
                            v: f64::from(answered % 4),
                        })
                        .unwrap();
                    ep.try_send(&f).unwrap();
                    answered += 1;
                }
                Some(rx) if rx.frame.raw_id() == PlantStatus::SPEC.id => {
                    last_status = PlantStatus::decode_unchecked(rx.frame.data());
                }
                Some(_) => {}
            }
        }
        (answered, last_status)
    })
}

#[tokio::test(flavor = "current_thread")]
async fn lockstep_applies_each_answer_in_its_own_cycle() {
    let bus = InprocBus::new(BusConfig::realtime());
    let mut ep = bus.endpoint("rig-bridge");
    let ecu = echo_ecu(bus.endpoint("ecu"), Duration::ZERO);
    let (mut node, mut b) = bridge();
    let mut applied = Vec::new();
    let summary = run_lockstep(
        &mut node,
        &mut b,
        &mut ep,
        std::future::pending::<()>(),
        || false,
        LockstepOptions {
            cycle_us: 1000,
            timeout: Duration::from_millis(200),
            max_cycles: Some(40),
            ..LockstepOptions::default()
        },
        &mut |_, act| applied.push(act.v_applied),
    )
    .await;
    drop(ep);
    assert_eq!(summary.reason, StopReason::Cycles);
    assert_eq!(summary.cycles, 40);
    assert_eq!(summary.lockstep_timeouts, 0, "{summary:?}");
    assert!(summary.final_status_sent);
    // Cycle k applies the answer to sensor frame k: v = k mod 4, from the first cycle on.
    let expect: Vec<f64> = (0..40).map(|k| f64::from(k % 4)).collect();
    assert_eq!(applied, expect);
    let (answered, last) = ecu.await.unwrap();
    assert_eq!(answered, 40);
    assert_eq!(last.unwrap().state, PlantState::Stopped);
    // The stop wrote both drives off: the bench's driver is disabled (no current).
    assert_eq!(b.sample().unwrap().motor_current_a, Some(0.0));
}

#[tokio::test(flavor = "current_thread")]
async fn lockstep_never_hangs_without_an_ecu() {
    let bus = InprocBus::new(BusConfig::realtime());
    let mut ep = bus.endpoint("rig-bridge");
    let _silent = bus.endpoint("silent");
    let (mut node, mut b) = bridge();
    let t0 = std::time::Instant::now();
    let summary = run_lockstep(
        &mut node,
        &mut b,
        &mut ep,
        std::future::pending::<()>(),
        || false,
        LockstepOptions {
            cycle_us: 1000,
            timeout: Duration::from_millis(2),
            max_cycles: Some(20),
            ..LockstepOptions::default()
        },
        &mut |_, _| {},
    )
    .await;
    assert_eq!(summary.cycles, 20);
    assert_eq!(summary.lockstep_timeouts, 20);
    assert!(t0.elapsed() < Duration::from_secs(5));
    // 20 virtual ms without a command: the 10 ms command timeout has the motor off.
    let v = node.last_verdict().unwrap();
    assert!(!v.motor_enabled);
}

#[tokio::test(flavor = "current_thread")]
async fn lockstep_stops_on_the_shutdown_future() {
    let bus = InprocBus::new(BusConfig::realtime());
    let mut ep = bus.endpoint("rig-bridge");
    let mut tester = bus.endpoint("tester");
    let (mut node, mut b) = bridge();
    let summary = run_lockstep(
        &mut node,
        &mut b,
        &mut ep,
        tokio::time::sleep(Duration::from_millis(30)),
        || false,
        LockstepOptions {
            cycle_us: 1000,
            timeout: Duration::from_millis(1),
            max_cycles: None,
            ..LockstepOptions::default()
        },
        &mut |_, _| {},
    )
    .await;
    assert_eq!(summary.reason, StopReason::Signal);
    assert!(summary.cycles >= 1 && summary.cycles < 1000, "{summary:?}");
    assert!(summary.final_status_sent);
    let mut last = None;
    while let Some(rx) = tester.try_recv() {
        if rx.frame.raw_id() == PlantStatus::SPEC.id {
            last = PlantStatus::decode_unchecked(rx.frame.data());
        }
    }
    assert_eq!(last.unwrap().state, PlantState::Stopped);
}

#[tokio::test(flavor = "current_thread")]
async fn lockstep_start_wait_holds_the_bench_until_the_ecu_answers() {
    let bus = InprocBus::new(BusConfig::realtime());
    let mut ep = bus.endpoint("rig-bridge");
    let ecu = echo_ecu(bus.endpoint("ecu"), Duration::from_millis(50));
    let (mut node, mut b) = bridge();
    let mut applied = Vec::new();
    let summary = run_lockstep(
        &mut node,
        &mut b,
        &mut ep,
        std::future::pending::<()>(),
        || false,
        LockstepOptions {
            cycle_us: 1000,
            timeout: Duration::from_millis(2),
            max_cycles: Some(30),
            start_wait: Duration::from_secs(5),
            max_resends: 0,
        },
        &mut |b: &mut SimBench, act| applied.push((b.truth().t_s, act.v_applied)),
    )
    .await;
    drop(ep);
    assert_eq!(summary.cycles, 30);
    assert!(summary.resends >= 5, "{summary:?}");
    assert_eq!(summary.lockstep_timeouts, 0, "{summary:?}");
    // The bench had not moved while cycle 0 waited; every cycle applied an answer
    // (consecutive answers carry consecutive v mod 4).
    assert_eq!(applied[0].0, 0.0);
    let v0 = applied[0].1;
    for (k, (_, v)) in applied.iter().enumerate() {
        assert_eq!(*v, (v0 + k as f64) % 4.0, "cycle {k}: {applied:?}");
    }
    let (answered, _) = ecu.await.unwrap();
    assert!(answered >= 30);
}

#[tokio::test(flavor = "current_thread")]
async fn lockstep_resends_an_unanswered_sensor_frame_before_advancing() {
    let bus = InprocBus::new(BusConfig::realtime());
    let mut ep = bus.endpoint("rig-bridge");
    let ecu = stand_in_ecu(bus.endpoint("ecu"), Duration::ZERO, true);
    let (mut node, mut b) = bridge();
    let mut applied = Vec::new();
    let summary = run_lockstep(
        &mut node,
        &mut b,
        &mut ep,
        std::future::pending::<()>(),
        || false,
        LockstepOptions {
            cycle_us: 1000,
            timeout: Duration::from_millis(5),
            max_cycles: Some(20),
            start_wait: Duration::ZERO,
            max_resends: 2,
        },
        &mut |b: &mut SimBench, act| applied.push((b.truth().t_s, act.v_applied)),
    )
    .await;
    drop(ep);
    // Each cycle's first frame goes unanswered, its re-send is answered: no cycle advanced
    // without an answer, and cycle k ran at virtual time k ms.
    assert_eq!(summary.cycles, 20);
    assert_eq!(summary.lockstep_timeouts, 0, "{summary:?}");
    assert_eq!(summary.resends, 20, "{summary:?}");
    let expect: Vec<(f64, f64)> = (0..20)
        .map(|k| (k as f64 * 1e-3, f64::from(k % 4)))
        .collect();
    for ((t, v), (te, ve)) in applied.iter().zip(&expect) {
        assert!((t - te).abs() < 1e-9 && v == ve, "{applied:?}");
    }
    let (answered, _) = ecu.await.unwrap();
    assert_eq!(answered, 20);
}
