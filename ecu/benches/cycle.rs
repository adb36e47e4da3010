//! One full ECU cycle: E2E check + decode + estimate + control + protect + encode
//! (`EcuNode::on_frame` on a SprungSensors frame, answered by an ActuatorCommand), plus the
//! watchdog tick. `cargo bench -p ecu --bench cycle`.
use can_protocol::{CanFrame, RxFrame, Sender, SensorSample};
use criterion::{black_box, criterion_group, criterion_main, Criterion};
use ecu::config::EcuConfig;
use ecu::node::EcuNode;

/// About one second of a plausible 1 Hz body motion (10 mm, the accelerometer consistent with it),
/// one frame per millisecond, repeated: the plausibility monitor must not trip (it latches
/// SAFE, and the bench would time the SAFE path).
fn frames() -> Vec<CanFrame> {
    let mut tx = Sender::<SensorSample>::new();
    let w = std::f64::consts::TAU;
    // 1008 frames: a whole number of alive-counter cycles (16), so the wrap is seamless too.
    (0..1008)
        .map(|k| {
            let x = 0.01 * (w * k as f64 / 1008.0).sin();
            tx.encode(&SensorSample {
                position_m: x,
                accel_mps2: -w * w * x,
            })
            .unwrap()
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let fr = frames();
    // A replay has no plant: the command drifts to its limit over a long run, and the
    // sustained-saturation check (still computed) would latch SAFE; its threshold is lifted
    // so the ACTIVE path is what is timed.
    let mut cfg = EcuConfig::car();
    cfg.monitor.saturation_max_ms = 3_600_000;
    let mut node = EcuNode::new(&cfg);
    let mut t = 0u64;
    let mut k = 0usize;
    for _ in 0..100 {
        t += 1000;
        node.on_frame(&RxFrame {
            frame: fr[k % fr.len()],
            t_us: t,
        });
        k += 1;
    }
    c.bench_function("ecu_cycle_on_frame", |b| {
        b.iter(|| {
            t += 1000;
            let out = node.on_frame(&RxFrame {
                frame: fr[k % fr.len()],
                t_us: t,
            });
            k += 1;
            black_box(out)
        })
    });
    c.bench_function("ecu_cycle_on_frame_plus_tick", |b| {
        b.iter(|| {
            t += 1000;
            let out = node.on_frame(&RxFrame {
                frame: fr[k % fr.len()],
                t_us: t,
            });
            k += 1;
            let tick = node.on_tick(t + 5);
            black_box((out, tick))
        })
    });
    assert_eq!(
        node.mode(),
        can_protocol::EcuMode::Active,
        "{:?}",
        node.supervisor().reason()
    );

    // The production observer (severity schedule) on the same frames, the same way.
    let mut cfg = EcuConfig::car_production();
    cfg.monitor.saturation_max_ms = 3_600_000;
    let mut node = EcuNode::new(&cfg);
    for _ in 0..100 {
        t += 1000;
        node.on_frame(&RxFrame {
            frame: fr[k % fr.len()],
            t_us: t,
        });
        k += 1;
    }
    c.bench_function("ecu_cycle_on_frame_car_production", |b| {
        b.iter(|| {
            t += 1000;
            let out = node.on_frame(&RxFrame {
                frame: fr[k % fr.len()],
                t_us: t,
            });
            k += 1;
            black_box(out)
        })
    });
    assert_eq!(
        node.mode(),
        can_protocol::EcuMode::Active,
        "{:?}",
        node.supervisor().reason()
    );
}

criterion_group!(benches, bench);
criterion_main!(benches);
