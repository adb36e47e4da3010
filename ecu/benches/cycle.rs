//! One full ECU cycle: E2E check + decode + estimate + control + protect + encode
//! (`EcuNode::on_frame` on a SprungSensors frame, answered by an ActuatorCommand), plus the
//! watchdog tick. `cargo bench -p ecu --bench cycle`.
use can_protocol::{CanFrame, RxFrame, Sender, SensorSample};
use criterion::{black_box, criterion_group, criterion_main, Criterion};
use ecu::config::EcuConfig;
use ecu::node::EcuNode;

fn frames() -> Vec<CanFrame> {
    let mut tx = Sender::<SensorSample>::new();
    (0..16)
        .map(|k| {
            let x = 0.01 * (k as f64 * 0.4).sin();
            tx.encode(&SensorSample {
                position_m: x,
                accel_mps2: -0.5 * x,
            })
            .unwrap()
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let fr = frames();
    let mut node = EcuNode::new(&EcuConfig::car());
    let mut t = 0u64;
    let mut k = 0usize;
    for _ in 0..100 {
        t += 1000;
        node.on_frame(&RxFrame {
            frame: fr[k % 16],
            t_us: t,
        });
        k += 1;
    }
    c.bench_function("ecu_cycle_on_frame", |b| {
        b.iter(|| {
            t += 1000;
            let out = node.on_frame(&RxFrame {
                frame: fr[k % 16],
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
                frame: fr[k % 16],
                t_us: t,
            });
            k += 1;
            let tick = node.on_tick(t + 5);
            black_box((out, tick))
        })
    });
    assert_eq!(node.mode(), can_protocol::EcuMode::Active);

    // The production observer (severity schedule) on the same frames.
    let mut node = EcuNode::new(&EcuConfig::car_production());
    for _ in 0..100 {
        t += 1000;
        node.on_frame(&RxFrame {
            frame: fr[k % 16],
            t_us: t,
        });
        k += 1;
    }
    c.bench_function("ecu_cycle_on_frame_car_production", |b| {
        b.iter(|| {
            t += 1000;
            let out = node.on_frame(&RxFrame {
                frame: fr[k % 16],
                t_us: t,
            });
            k += 1;
            black_box(out)
        })
    });
    assert_eq!(node.mode(), can_protocol::EcuMode::Active);
}

criterion_group!(benches, bench);
criterion_main!(benches);
