//! The real-time shell (rt-shell's control loop, on a virtual-time bus) with the simulated
//! bench: the node runs, and when the stop flag is set (what SIGTERM does in the binary) the
//! motor goes off and a final PlantStatus with state STOPPED is on the bus.

use can_protocol::{AppMessage, PlantState, PlantStatus};
use embedded_can::Frame as _;
use rig_bridge::calibration::Calibration;
use rig_bridge::node::{Actuation, BridgeNode, RoadPlay};
use rig_bridge::rt::RigRt;
use rig_bridge::shell::{ShellOptions, StopReason};
use rig_bridge::sim::SimBench;
use rt_shell::virtual_bus::VirtualBus;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

#[test]
fn stop_turns_the_motor_off_and_reports_stopped() {
    let cal = Calibration::sim_default();
    let mut bench =
        SimBench::new(plant_emulator::params::QuarterCarParams::rig(), &cal, 1e-3).unwrap();
    let node = BridgeNode::new(cal, 1000, RoadPlay::Hold);
    let epoch = std::time::Instant::now();
    let stop = Arc::new(AtomicBool::new(false));
    let mut bus = VirtualBus::new(epoch);
    bus.stop_at(40_000_000, stop.clone()); // SIGTERM at 40 ms
    let reset = AtomicBool::new(false);
    let mut on_cycle = |_: &mut SimBench, _: &Actuation| {};
    let fin = rt_shell::run_threaded(
        RigRt::new(
            node,
            &mut bench,
            &mut on_cycle,
            &reset,
            ShellOptions::default(),
        ),
        bus,
        epoch,
        rt_shell::LoopConfig { period_us: 1000 },
        rt_shell::thread::RtThreadConfig::default(),
        None,
        |_| {},
        stop,
    )
    .unwrap();
    fin.result.as_ref().unwrap();
    let summary = fin.node.summary();
    assert_eq!(summary.reason, StopReason::Signal);
    // 40 ms of 1 ms cycles without a command: each ends at its 700 us command wait
    assert!((39..=41).contains(&summary.cycles), "{summary:?}");
    assert!(summary.final_status_sent);
    let mut last = None;
    let mut sensors = 0;
    for (_, f) in fin.bus.sent() {
        if f.raw_id() == PlantStatus::SPEC.id {
            last = PlantStatus::decode_unchecked(f.data());
        } else if f.raw_id() == can_protocol::SensorSample::SPEC.id {
            sensors += 1;
        }
    }
    let last = last.expect("status frames on the bus");
    assert_eq!(last.state, PlantState::Stopped);
    assert!(sensors >= 39, "{sensors}");
    // No command ever came: the bench's motor was never driven.
    drop(fin);
    assert_eq!(bench.truth().motor_current_a, 0.0);
}
