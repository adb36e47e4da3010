//! The real-time shell on the in-process bus (real-time clock) with the simulated bench: the
//! node runs, and when the shutdown future completes (what SIGTERM does in the binary) the
//! motor goes off and a final PlantStatus with state STOPPED is on the bus.

use can_protocol::{AppMessage, PlantState, PlantStatus};
use can_transport::{BusConfig, InprocBus};
use embedded_can::Frame as _;
use rig_bridge::calibration::Calibration;
use rig_bridge::node::{BridgeNode, RoadPlay};
use rig_bridge::shell::{run_realtime, ShellOptions, StopReason};
use rig_bridge::sim::SimBench;
use std::time::Duration;

#[tokio::test(flavor = "current_thread")]
async fn shutdown_turns_the_motor_off_and_reports_stopped() {
    let bus = InprocBus::new(BusConfig::realtime());
    let mut ep = bus.endpoint("rig-bridge");
    let mut tester = bus.endpoint("tester");
    let cal = Calibration::sim_default();
    let mut bench =
        SimBench::new(plant_emulator::params::QuarterCarParams::rig(), &cal, 1e-3).unwrap();
    let mut node = BridgeNode::new(cal, 1000, RoadPlay::Hold);
    let shutdown = tokio::time::sleep(Duration::from_millis(40));
    let summary = run_realtime(
        &mut node,
        &mut bench,
        &mut ep,
        shutdown,
        || false,
        ShellOptions::default(),
        &mut |_, _| {},
    )
    .await;
    assert_eq!(summary.reason, StopReason::Signal);
    assert!(summary.cycles >= 5, "{summary:?}");
    assert!(summary.final_status_sent);
    let mut last = None;
    let mut sensors = 0;
    while let Some(rx) = tester.try_recv() {
        if rx.frame.raw_id() == PlantStatus::SPEC.id {
            last = PlantStatus::decode_unchecked(rx.frame.data());
        } else if rx.frame.raw_id() == can_protocol::SensorSample::SPEC.id {
            sensors += 1;
        }
    }
    let last = last.expect("status frames on the bus");
    assert_eq!(last.state, PlantState::Stopped);
    assert!(sensors >= 5);
    // No command ever came: the bench's motor was never driven.
    assert_eq!(bench.truth().motor_current_a, 0.0);
}
