//! Simulated seconds per wall second for the car model at the converged step
//! (1 ms bus cycle, DEFAULT_SUBSTEPS RK4 sub-steps), road 1, dead-zone actuator, default sensors.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use plant_emulator::prelude::*;

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("car_road1");
    // one iteration = 1 simulated second (1000 bus cycles)
    g.throughput(Throughput::Elements(1));
    for (name, sub) in [
        ("substeps_default_2", DEFAULT_SUBSTEPS),
        ("substeps_4", 2 * DEFAULT_SUBSTEPS),
    ] {
        g.bench_function(name, |b| {
            let mut sim = QuarterCarSim::new(
                QuarterCarParams::car(),
                ActuatorConfig::paper_dead_zone().build().unwrap(),
                RoadSpec::from_name("bump-dip", 0)
                    .unwrap()
                    .build(None)
                    .unwrap(),
                SensorConfig::default(),
                1e-3 / sub as f64,
            )
            .unwrap();
            b.iter(|| {
                for k in 0..1000 {
                    let v = if k % 2 == 0 { 50.0 } else { -50.0 };
                    criterion::black_box(sim.step(v, 1e-3));
                }
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
