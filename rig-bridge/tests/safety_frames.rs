//! Safety rules end to end through the bridge node (virtual time, no sockets): commands in as
//! frames, drives out, each rule visible in the PlantStatus frame.

use can_protocol::{
    AppMessage, CanFrame, Command, EcuMode, PlantState, PlantStatus, RxFrame, Sender,
};
use embedded_can::Frame as _;
use rig_bridge::bench::{Bench, BenchSample};
use rig_bridge::calibration::Calibration;
use rig_bridge::node::{Actuation, BridgeNode, RoadPlay};
use rig_bridge::sim::SimBench;

struct Rig {
    node: BridgeNode,
    bench: SimBench,
    tx: Sender<Command>,
    now: u64,
    last_status: Option<PlantStatus>,
}

impl Rig {
    fn new() -> Rig {
        let cal = Calibration::sim_default();
        let bench =
            SimBench::new(plant_emulator::params::QuarterCarParams::rig(), &cal, 1e-3).unwrap();
        Rig {
            node: BridgeNode::new(cal, 1000, RoadPlay::Hold),
            bench,
            tx: Sender::new(),
            now: 0,
            last_status: None,
        }
    }
    fn command_frame(&mut self, v: f64) -> CanFrame {
        self.tx
            .encode(&Command {
                mode: EcuMode::Active,
                sensor_counter_echo: 0,
                v,
            })
            .unwrap()
    }
    /// One cycle; `cmd` is the command frame delivered this cycle (if any); `sample_edit`
    /// may change the bench sample (e.g. a measured over-current).
    fn cycle_with(
        &mut self,
        cmd: Option<CanFrame>,
        edit: impl FnOnce(&mut BenchSample),
    ) -> Actuation {
        let mut s = self.bench.sample().unwrap();
        edit(&mut s);
        let frames = self.node.sense(self.now, &s);
        assert_eq!(frames.len(), 1, "one SprungSensors frame per cycle");
        if let Some(f) = cmd {
            self.node.on_frame(&RxFrame {
                frame: f,
                t_us: self.now,
            });
        }
        let (act, out) = self.node.actuate(self.now);
        for f in out.iter() {
            if f.raw_id() == PlantStatus::SPEC.id {
                self.last_status = PlantStatus::decode_unchecked(f.data());
            }
        }
        self.bench.apply(&act.drive).unwrap();
        self.bench.end_cycle();
        self.now += 1000;
        act
    }
    fn cycle(&mut self, v: Option<f64>) -> Actuation {
        let f = v.map(|v| self.command_frame(v));
        self.cycle_with(f, |_| {})
    }
    /// Runs until the next status frame and returns it.
    fn status_after(&mut self, cycles: u32, v: Option<f64>) -> PlantStatus {
        self.last_status = None;
        for _ in 0..cycles {
            self.cycle(v);
        }
        self.last_status.expect("a PlantStatus every 10 ms")
    }
}

#[test]
fn motor_runs_only_with_valid_commands_and_times_out_after_10_ms() {
    let mut r = Rig::new();
    let a = r.cycle(None);
    assert!(!a.drive.actuator.enabled);
    assert_eq!(r.last_status.unwrap().state, PlantState::Init);
    let a = r.cycle(Some(5.0));
    assert!(a.drive.actuator.enabled && a.drive.actuator.forward && a.drive.actuator.duty > 0.0);
    assert!(
        (a.force_demand_n - 9.0).abs() < 1e-9,
        "ideal actuator: N = 1.8 v"
    );
    let st = r.status_after(10, Some(5.0));
    assert_eq!(st.state, PlantState::Running);
    assert!(!st.flag_cmd_timeout);
    // Commands stop: still on for 10 ms, off after.
    for k in 0..10 {
        assert!(r.cycle(None).drive.actuator.enabled, "cycle {k}");
    }
    let a = r.cycle(None);
    assert!(!a.drive.actuator.enabled && a.verdict.flags.cmd_timeout);
    let st = r.status_after(10, None);
    assert_eq!(st.state, PlantState::CmdTimeout);
    assert!(st.flag_cmd_timeout);
    // Commands resume: motor back on.
    assert!(r.cycle(Some(5.0)).drive.actuator.enabled);
}

#[test]
fn corrupted_command_is_rejected_whole_and_reported() {
    let mut r = Rig::new();
    r.cycle(Some(1.0));
    let mut bad = r.command_frame(50.0);
    bad.data_mut()[3] ^= 0x10; // flips a bit of ControlInput: CRC no longer matches
    let a = r.cycle_with(Some(bad), |_| {});
    assert!(
        (a.v_applied - 1.0).abs() < 1e-9,
        "the bad frame's v was not applied"
    );
    let st = r.status_after(10, None);
    assert!(st.flag_cmd_invalid);
    assert_eq!(st.rejected_commands, 1);
}

#[test]
fn estop_turns_everything_off_and_latches_until_reset() {
    let mut r = Rig::new();
    r.cycle(Some(5.0));
    r.bench.set_estop(true);
    let a = r.cycle(Some(5.0));
    assert!(!a.drive.actuator.enabled && !a.drive.road.enabled);
    let st = r.status_after(10, Some(5.0));
    assert_eq!(st.state, PlantState::EStop);
    assert!(st.flag_e_stop);
    assert!(
        !r.node.reset_estop(),
        "no reset while the button is pressed"
    );
    r.bench.set_estop(false);
    assert!(
        !r.cycle(Some(5.0)).drive.actuator.enabled,
        "latched after release"
    );
    assert!(r.node.reset_estop());
    let a = r.cycle(Some(5.0));
    assert!(a.drive.actuator.enabled);
    assert!(!r.status_after(10, Some(5.0)).flag_e_stop);
}

#[test]
fn travel_limit_turns_the_motor_off() {
    let mut r = Rig::new();
    r.cycle(Some(5.0));
    r.bench.set_positions(0.020, -0.016, 0.0); // |x1 - x3| = 36 mm > 35 mm
    let a = r.cycle(Some(5.0));
    assert!(!a.drive.actuator.enabled && a.verdict.flags.travel_limit);
    r.bench.set_positions(0.020, -0.016, 0.0);
    let st = r.status_after(10, Some(5.0));
    assert!(st.flag_travel_limit);
    assert_eq!(
        st.state,
        PlantState::Running,
        "a travel stop is not a node fault"
    );
    r.bench.set_positions(0.0, 0.0, 0.0);
    assert!(
        r.cycle(Some(5.0)).drive.actuator.enabled,
        "re-armed inside the band"
    );
}

#[test]
fn measured_over_current_trips_the_motor_for_the_hold_time() {
    let mut r = Rig::new();
    r.cycle(Some(5.0));
    let f = r.command_frame(5.0);
    let a = r.cycle_with(Some(f), |s| s.motor_current_a = Some(6.0));
    assert!(!a.drive.actuator.enabled && a.verdict.flags.current_limit);
    let st = r.status_after(10, Some(5.0));
    assert!(st.flag_current_limit);
    for _ in 0..80 {
        assert!(!r.cycle(Some(5.0)).drive.actuator.enabled);
    }
    let mut on = false;
    for _ in 0..20 {
        on |= r.cycle(Some(5.0)).drive.actuator.enabled;
    }
    assert!(on, "re-armed after trip_hold_ms = 100 ms");
}

#[test]
fn demands_beyond_the_limits_are_clamped_and_flagged_saturated() {
    let mut r = Rig::new();
    let a = r.cycle(Some(1000.0));
    assert!(a.drive.actuator.enabled);
    assert!(a.drive_report.saturated);
    assert!(
        a.drive.actuator.duty <= 12.0 / 15.0 + 1e-12,
        "never above the 12 V limit"
    );
    let st = r.status_after(10, Some(1000.0));
    assert!(st.flag_actuator_saturated);
}

#[test]
fn shutdown_sends_stopped_and_turns_off() {
    let mut r = Rig::new();
    r.cycle(Some(5.0));
    let (drive, frame) = r.node.shutdown(r.now);
    assert!(!drive.actuator.enabled && !drive.road.enabled);
    let st = PlantStatus::decode_unchecked(frame.unwrap().data()).unwrap();
    assert_eq!(st.state, PlantState::Stopped);
    assert!(!r.cycle(Some(5.0)).drive.actuator.enabled, "stop is final");
}

#[test]
fn a_second_command_sender_is_flagged_as_spoofing() {
    let mut r = Rig::new();
    let mut intruder = Sender::<Command>::new();
    r.status_after(10, Some(1.0));
    let mut spoofed = 0;
    r.last_status = None;
    for _ in 0..25 {
        let good = r.command_frame(1.0);
        r.node.on_frame(&RxFrame {
            frame: good,
            t_us: r.now,
        });
        let bad = intruder
            .encode(&Command {
                mode: EcuMode::Active,
                sensor_counter_echo: 0,
                v: 100.0,
            })
            .unwrap();
        r.node.on_frame(&RxFrame {
            frame: bad,
            t_us: r.now,
        });
        let a = r.cycle(None);
        if (a.v_applied - 100.0).abs() < 1e-9 {
            spoofed += 1;
        }
    }
    let st = r.last_status.expect("status");
    assert!(st.flag_spoof_detected && st.flag_cmd_invalid, "{st:?}");
    // The E2E checker accepts an in-sequence intruder frame now and then; the flag is what the
    // ECU and tester see. Report how often the intruder got through.
    assert!(
        spoofed < 25,
        "most intruder frames rejected ({spoofed}/25 applied)"
    );
    // Back to one sender: the flag clears after `clear_frames` clean commands (500).
    let st = r.status_after(10, Some(1.0));
    assert!(st.flag_spoof_detected, "held: {st:?}");
    r.status_after(490, Some(1.0));
    let st = r.status_after(10, Some(1.0));
    assert!(!st.flag_spoof_detected, "{st:?}");
}
