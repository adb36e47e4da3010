//! Pure (no tokio) closed loop through real frames: PlantNode <-> a skyhook "ECU" that decodes
//! SprungSensors through the E2E receiver and answers with ActuatorCommand.

use can_protocol::{
    AppMessage, CanFrame, Command, EcuMode, Receiver, RxFrame, Sender, SensorSample,
};
use embedded_can::Frame as _;
use plant_emulator::node::{PlantNode, PlantNodeConfig};
use plant_emulator::prelude::*;

fn node(sensors: SensorConfig) -> PlantNode {
    let sim = QuarterCarSim::new(
        QuarterCarParams::car(),
        ActuatorConfig::ideal(1.8).build().unwrap(),
        RoadSpec::from_name("bump-dip", 0)
            .unwrap()
            .build(None)
            .unwrap(),
        sensors,
        1e-3 / DEFAULT_SUBSTEPS as f64,
    )
    .unwrap();
    PlantNode::new(sim, PlantNodeConfig::default())
}

#[test]
fn sensor_frames_carry_the_dbc_signals() {
    let mut n = node(SensorConfig::default());
    let mut rx = Receiver::<SensorSample>::new();
    for k in 0..5000u64 {
        let out = n.cycle(k * 1000);
        let f: &CanFrame = out
            .iter()
            .find(|f| f.raw_id() == SensorSample::SPEC.id)
            .unwrap();
        let r = rx.receive(f.data(), k * 1000);
        let s = r.value.expect("plant's own frames pass the E2E check");
        let truth = n.last_output().unwrap();
        // encoder: 2 um quantisation of the absolute x1 (DBC factor 2e-6)
        assert!((s.position_m - truth.state[0]).abs() <= 1e-6 + 1e-12);
        // accelerometer: 0.0236 m/s^2 RMS noise (1e-3 /sqrt(Hz), 500 Hz band): 6 sigma bound
        // plus the anti-alias lag on a signal below 1 m/s^2
        assert!(
            (s.accel_mps2 - truth.sprung_accel_mps2).abs() < 0.2,
            "k {k}"
        );
    }
}

fn closed_loop(gain_n_per_mps: f64) -> f64 {
    let mut n = node(SensorConfig::ideal());
    let mut rx = Receiver::<SensorSample>::new();
    let mut tx = Sender::<Command>::new();
    let mut prev_pos = 0.0;
    for k in 0..15_000u64 {
        let now = k * 1000;
        let out = n.cycle(now);
        for f in out.iter() {
            if f.raw_id() != SensorSample::SPEC.id {
                continue;
            }
            let r = rx.receive(f.data(), now);
            let (counter, s) = (r.check.counter.unwrap(), r.value.unwrap());
            // crude skyhook on the differentiated encoder
            let vel = (s.position_m - prev_pos) / 1e-3;
            prev_pos = s.position_m;
            let cmd = Command {
                mode: EcuMode::Active,
                sensor_counter_echo: counter,
                v: -gain_n_per_mps * vel / 1.8,
            };
            let frame = tx.encode(&cmd).unwrap();
            n.on_frame(&RxFrame {
                frame,
                t_us: now + 500,
            });
            assert!(n.answered());
        }
    }
    assert_eq!(n.stats().timeout_cycles, 0);
    n.sim().metrics().row().rms_accel_mps2
}

#[test]
fn frames_close_the_loop_and_skyhook_beats_passive() {
    let passive = closed_loop(0.0);
    assert!(
        (passive / 0.2233 - 1.0).abs() < 0.01,
        "passive through frames {passive}"
    );
    let active = closed_loop(1500.0);
    assert!(
        active < 0.9 * passive,
        "skyhook {active} vs passive {passive}"
    );
}
