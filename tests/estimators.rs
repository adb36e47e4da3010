//! Estimators on recorded plant traces (plant-emulator, road 1, dead-zone, the DBC's sensor
//! resolutions and the default accelerometer): RMS velocity error of the kinematic Kalman
//! filter beside the paper's position-only filtered differentiator.
mod common;
use common::*;
use ecu::config::EcuConfig;
use ecu::estimator::{Differentiator, Estimator, KalmanModel, KinematicKalman, Measurement};
use plant_emulator::prelude::*;

/// (true velocity, sensor reading, command applied during the cycle) per 1 ms cycle.
fn record(case: &Case, active: bool) -> Vec<(f64, SensorReading, f64)> {
    let mut sim = QuarterCarSim::new(
        case.params,
        case.actuator.build().unwrap(),
        case.road.build(None).unwrap(),
        case.sensors,
        2.5e-4,
    )
    .unwrap();
    let mut core = EcuConfig::car().build_core();
    let mut v = 0.0;
    let mut out = Vec::new();
    for _ in 0..15_000 {
        let o = sim.step(v, 1e-3);
        out.push((o.state[1], o.sensors, v));
        let y = Measurement {
            position_m: o.sensors.position_m,
            accel_mps2: o.sensors.accel_mps2,
        };
        if active {
            v = core.step(&y, true).unwrap().applied.v;
        }
    }
    out
}

fn rms_error(est: &mut dyn Estimator, trace: &[(f64, SensorReading, f64)]) -> f64 {
    let mut s = 0.0;
    for (k, (x2, y, v)) in trace.iter().enumerate() {
        let m = Measurement {
            position_m: y.position_m,
            accel_mps2: y.accel_mps2,
        };
        let e = est.update(&m, *v);
        if k >= 500 {
            s += (e.x2 - x2).powi(2);
        }
    }
    (s / (trace.len() - 500) as f64).sqrt()
}

#[test]
fn kinematic_kalman_beats_the_differentiator_on_recorded_traces() {
    let case = Case::road1(ActuatorConfig::paper_dead_zone());
    for (name, active) in [("passive", false), ("ldo-smc", true)] {
        let trace = record(&case, active);
        let rms_v = (trace.iter().map(|t| t.0 * t.0).sum::<f64>() / trace.len() as f64).sqrt();
        let mut kf = KinematicKalman::new(&KalmanModel::default(), 1e-3);
        let mut diff = Differentiator::new(2.0 * std::f64::consts::PI * 100.0, 1e-3);
        let e_kf = rms_error(&mut kf, &trace);
        let e_diff = rms_error(&mut diff, &trace);
        println!(
            "{name} trace (RMS x2 {rms_v:.4} m/s): RMS velocity error kinematic KF {e_kf:.2e} m/s, \
             differentiator (100 Hz) {e_diff:.2e} m/s, ratio {:.1}",
            e_diff / e_kf
        );
        let factor = if active { 2.0 } else { 5.0 };
        assert!(e_kf * factor < e_diff, "{e_kf} vs {e_diff}");
        assert!(e_kf < 2e-4, "{e_kf}");
    }
}
