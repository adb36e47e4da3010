//! Per-frame cost of the protocol hot path: encode + protect (sender) and check + decode
//! (receiver), for SprungSensors and ActuatorCommand.
use can_protocol::{Command, EcuMode, Receiver, Sender, SensorSample};
use criterion::{black_box, criterion_group, criterion_main, Criterion};
use embedded_can::Frame as _;

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("frames");
    let mut tx = Sender::<SensorSample>::new();
    let s = SensorSample {
        position_m: 0.012345,
        accel_mps2: -1.2345,
    };
    g.bench_function("SprungSensors encode+protect", |b| {
        b.iter(|| tx.encode(black_box(&s)).unwrap())
    });
    let mut txc = Sender::<Command>::new();
    let cmd = Command {
        mode: EcuMode::Active,
        sensor_counter_echo: 7,
        v: -123.456,
    };
    g.bench_function("ActuatorCommand encode+protect", |b| {
        b.iter(|| txc.encode(black_box(&cmd)).unwrap())
    });

    // Receiver: a ring of 16 consecutive frames so every check is in sequence (verdict Ok).
    let mut tx = Sender::<SensorSample>::new();
    let frames: Vec<_> = (0..16).map(|_| tx.encode(&s).unwrap()).collect();
    let mut rx = Receiver::<SensorSample>::new();
    let (mut i, mut t) = (0usize, 0u64);
    g.bench_function("SprungSensors check+decode", |b| {
        b.iter(|| {
            t += 1000;
            let r = rx.receive(black_box(frames[i & 15].data()), t);
            i += 1;
            r.value.unwrap()
        })
    });
    let mut txc = Sender::<Command>::new();
    let frames: Vec<_> = (0..16).map(|_| txc.encode(&cmd).unwrap()).collect();
    let mut rxc = Receiver::<Command>::new();
    let (mut i, mut t) = (0usize, 0u64);
    g.bench_function("ActuatorCommand check+decode", |b| {
        b.iter(|| {
            t += 1000;
            let r = rxc.receive(black_box(frames[i & 15].data()), t);
            i += 1;
            r.value.unwrap()
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
