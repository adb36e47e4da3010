//! The discretised controller against finer discretisations (plant-emulator physics, road 1,
//! dead-zone, exact states sampled at the ECU period so only the discretisation differs).
mod common;
use common::*;
use ecu::controller::{Controller, ControllerInput, LdoSmc, LdoSmcParams, ObserverForm};
use plant_emulator::prelude::*;

fn run(mut c: LdoSmc, dt: f64) -> f64 {
    let case = Case::road1(ActuatorConfig::paper_dead_zone());
    let mut sim = QuarterCarSim::new(
        case.params,
        case.actuator.build().unwrap(),
        case.road.build(None).unwrap(),
        SensorConfig::ideal(),
        dt / 4.0,
    )
    .unwrap();
    let mut v = 0.0;
    for _ in 0..(15.0 / dt).round() as usize {
        let o = sim.step(v, dt);
        let input = ControllerInput {
            x1: o.state[0],
            x2: o.state[1],
            accel: Some(o.sprung_accel_mps2),
            road: None,
        };
        v = c.compute(&input).v;
        c.commit(v);
    }
    sim.metrics().row().rms_accel_mps2
}

/// Eq (33) is discretised exactly (held input); Euler sub-steps converge to it: 10 per
/// period are within 5 %, 100 within 1 % of the exact closed loop.
#[test]
fn observer_sub_steps_do_not_change_the_result() {
    let p = LdoSmcParams::car();
    let exact = run(LdoSmc::new(p, ObserverForm::MeasuredAccel, 1e-3), 1e-3);
    for (n, tol) in [(10, 0.05), (100, 0.01)] {
        let fine = run(
            LdoSmc::new(p, ObserverForm::MeasuredAccel, 1e-3).with_observer_substeps(n),
            1e-3,
        );
        println!("exact {exact:.6}  {n} sub-steps {fine:.6}");
        assert!((fine / exact - 1.0).abs() < tol, "{fine} vs {exact}");
    }
}

/// The paper's form (eqs 31-32, forward Euler) converges to the continuous-time law as the
/// period shrinks (monotonically; measured 1.31x at 1 ms), within 5 % at 0.1 ms.
#[test]
fn paper_form_converges_to_continuous_time() {
    let p = LdoSmcParams::car();
    let ideal = run_ideal(&Case::road1(ActuatorConfig::paper_dead_zone())).rms_accel_mps2;
    let mut last = f64::INFINITY;
    for (dt, tol) in [(1e-3, 0.4), (5e-4, 0.25), (1e-4, 0.05)] {
        let r = run(LdoSmc::new(p, ObserverForm::Paper, dt), dt);
        let ratio = r / ideal;
        println!(
            "period {:.1} ms: rms {r:.5} = {ratio:.3} x continuous ({ideal:.5})",
            dt * 1e3
        );
        assert!((ratio - 1.0).abs() < tol, "{ratio}");
        assert!((ratio - 1.0).abs() <= (last - 1.0).abs() + 1e-3);
        last = ratio;
    }
}
