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

/// A node of `cfg` fed the replay in order, one frame per millisecond.
struct Replay {
    node: EcuNode,
    frames: Vec<CanFrame>,
    t: u64,
    k: usize,
}

impl Replay {
    /// A replay has no plant: the command drifts to its limit over a long run, and the
    /// sustained-saturation check (still computed) would latch SAFE; its threshold is lifted
    /// so the ACTIVE path is what is timed. 100 frames to reach ACTIVE.
    fn new(mut cfg: EcuConfig) -> Self {
        cfg.monitor.saturation_max_ms = 3_600_000;
        let mut r = Self {
            node: EcuNode::new(&cfg),
            frames: frames(),
            t: 0,
            k: 0,
        };
        for _ in 0..100 {
            r.next();
        }
        r
    }

    fn next(&mut self) -> ecu::node::Outgoing {
        self.t += 1000;
        let frame = self.frames[self.k % self.frames.len()];
        self.k += 1;
        self.node.on_frame(&RxFrame {
            frame,
            t_us: self.t,
        })
    }

    fn assert_active(&self) {
        let n = &self.node;
        assert_eq!(
            n.mode(),
            can_protocol::EcuMode::Active,
            "{:?}",
            n.supervisor().reason()
        );
    }
}

fn bench(c: &mut Criterion) {
    let mut car = Replay::new(EcuConfig::car());
    c.bench_function("ecu_cycle_on_frame", |b| b.iter(|| black_box(car.next())));
    c.bench_function("ecu_cycle_on_frame_plus_tick", |b| {
        b.iter(|| {
            let out = car.next();
            let tick = car.node.on_tick(car.t + 5);
            black_box((out, tick))
        })
    });
    car.assert_active();
    // The production observer (severity schedule) on the same frames.
    let mut prod = Replay::new(EcuConfig::car_production());
    c.bench_function("ecu_cycle_on_frame_car_production", |b| {
        b.iter(|| black_box(prod.next()))
    });
    prod.assert_active();
}

criterion_group!(benches, bench);
criterion_main!(benches);
