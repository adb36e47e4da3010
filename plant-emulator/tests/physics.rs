//! Physics tests from issue 3's "Show" list.

use nalgebra::SVector;
use plant_emulator::passive::{passive_row, TABLE2_PASSIVE};
use plant_emulator::prelude::*;
use plant_emulator::sim::{forces, ContinuousController};

/// A flat road (z_r = 0).
struct Flat;
impl Road for Flat {
    fn sample(&mut self, _t: f64) -> RoadSample {
        RoadSample::default()
    }
}

fn sim(p: QuarterCarParams, act: ActuatorConfig, road: Box<dyn Road>, sub: u32) -> QuarterCarSim {
    QuarterCarSim::new(
        p,
        act.build().unwrap(),
        road,
        SensorConfig::ideal(),
        1e-3 / sub as f64,
    )
    .unwrap()
}

#[test]
fn static_equilibrium_stays_at_rest() {
    for p in [
        QuarterCarParams::car(),
        QuarterCarParams::car_as_printed(),
        QuarterCarParams::rig(),
    ] {
        let mut s = sim(p, ActuatorConfig::paper_hysteresis(), Box::new(Flat), 4);
        for _ in 0..5000 {
            let o = s.step(0.0, 1e-3);
            assert_eq!(o.state, [0.0; 4]);
            assert_eq!(o.sprung_accel_mps2, 0.0);
        }
    }
}

fn linear_undamped() -> QuarterCarParams {
    QuarterCarParams {
        k_snl_n_per_m3: 0.0,
        b_sl_n_s_per_m: 0.0,
        b_snl_n_s2_per_m2: 0.0,
        b_t_n_s_per_m: 0.0,
        ..QuarterCarParams::car()
    }
}

/// Analytic natural frequencies [rad/s] and mode shapes (x3/x1) of the undamped 2-DOF car.
fn modes(p: &QuarterCarParams) -> [(f64, f64); 2] {
    let (ms, mu, ks, kt) = (p.m_s_kg, p.m_us_kg, p.k_sl_n_per_m, p.k_t_n_per_m);
    // det(K - w^2 M) = 0: ms mu w^4 - (ks mu + (ks + kt) ms) w^2 + ks kt = 0
    let a = ms * mu;
    let b = -(ks * mu + (ks + kt) * ms);
    let c = ks * kt;
    let disc = (b * b - 4.0 * a * c).sqrt();
    let w2 = [(-b - disc) / (2.0 * a), (-b + disc) / (2.0 * a)];
    w2.map(|w2| (w2.sqrt(), (ks - ms * w2) / ks)) // row 1: (ks - ms w2) x1 - ks x3 = 0
}

#[test]
fn linear_free_response_matches_analytic_frequencies() {
    let p = linear_undamped();
    for (w, shape) in modes(&p) {
        let mut s = sim(p, ActuatorConfig::ideal(1.0), Box::new(Flat), 4);
        // amplitude 1 mm on the larger coordinate (no lift-off), measure that coordinate
        let (x1_0, x3_0) = if shape.abs() > 1.0 {
            (1e-3 / shape.abs(), 1e-3 * shape.signum())
        } else {
            (1e-3, 1e-3 * shape)
        };
        let idx = if shape.abs() > 1.0 { 2 } else { 0 };
        let x0 = if idx == 0 { x1_0 } else { x3_0 };
        s.set_state(State::new(x1_0, 0.0, x3_0, 0.0)).unwrap();
        // count upward zero crossings of x1 over ~30 periods
        let t_end = 30.0 * 2.0 * std::f64::consts::PI / w;
        let mut prev = x0;
        let mut crossings = Vec::new();
        let mut t = 0.0;
        // step at the sub-step level for the fast mode
        let dt = 1e-3 / 4.0;
        while t < t_end {
            let o = s.step(0.0, dt);
            t = o.t_s;
            let x1 = o.state[idx];
            if prev < 0.0 && x1 >= 0.0 {
                crossings.push(t - dt * x1 / (x1 - prev)); // linear interpolation
            }
            prev = x1;
        }
        let periods = (crossings.len() - 1) as f64;
        let w_meas =
            2.0 * std::f64::consts::PI * periods / (crossings.last().unwrap() - crossings[0]);
        let err = (w_meas / w - 1.0).abs();
        assert!(err < 0.01, "mode {w} rad/s measured {w_meas} ({err})");
    }
    // the two modes are the familiar ~1 Hz body and ~9.4 Hz wheel hop
    let m = modes(&p);
    assert!((m[0].0 / (2.0 * std::f64::consts::PI) - 0.9).abs() < 0.2);
    assert!((m[1].0 / (2.0 * std::f64::consts::PI) - 9.4).abs() < 0.5);
}

#[test]
fn undamped_unforced_energy_bounded() {
    // nonlinear (cubic) spring kept, all damping off, no lift-off at this amplitude
    let p = QuarterCarParams {
        b_sl_n_s_per_m: 0.0,
        b_snl_n_s2_per_m2: 0.0,
        b_t_n_s_per_m: 0.0,
        ..QuarterCarParams::car()
    };
    let energy = |x: &State| {
        let d = x[0] - x[2];
        0.5 * p.m_s_kg * x[1] * x[1]
            + 0.5 * p.m_us_kg * x[3] * x[3]
            + 0.5 * p.k_sl_n_per_m * d * d
            + 0.25 * p.k_snl_n_per_m3 * d.powi(4)
            + 0.5 * p.k_t_n_per_m * x[2] * x[2]
    };
    let mut s = sim(p, ActuatorConfig::ideal(1.0), Box::new(Flat), 4);
    s.set_state(State::new(0.05, 0.0, 0.005, 0.3)).unwrap();
    let e0 = energy(&s.state());
    let mut worst: f64 = 0.0;
    for _ in 0..20_000 {
        let o = s.step(0.0, 1e-3);
        assert!(!o.tyre_lifted);
        worst = worst.max((energy(&s.state()) / e0 - 1.0).abs());
    }
    // stated bound: RK4 at h = 250 us drifts less than 1e-6 of the energy in 20 s
    assert!(worst < 1e-6, "relative energy drift {worst}");
}

#[test]
fn lift_off_exactly_per_eq10() {
    let p = QuarterCarParams::car();
    let load = p.static_tyre_load_n();
    let road = RoadSample {
        z_m: 0.0,
        dz_mps: 0.0,
    };
    // just below / at the threshold k_t x3 + b_t x4 = (m_s + m_us) g
    let x3_at = load / p.k_t_n_per_m;
    let below = forces(&p, &State::new(0.0, 0.0, x3_at * (1.0 - 1e-9), 0.0), road);
    assert!(!below.tyre_lifted && (below.tyre_n - load).abs() < 1e-3);
    let at = forces(&p, &State::new(0.0, 0.0, x3_at, 0.0), road);
    assert!(at.tyre_lifted && at.tyre_n == load);
    // damping counts in (10): at rest position but moving up fast enough
    let v_up = load / p.b_t_n_s_per_m;
    assert!(forces(&p, &State::new(0.0, 0.0, 0.0, v_up * 1.0001), road).tyre_lifted);
    assert!(!forces(&p, &State::new(0.0, 0.0, 0.0, v_up * 0.9999), road).tyre_lifted);
    // as printed: the force is zeroed instead (documented, non-physical)
    let printed = QuarterCarParams {
        lift_off: LiftOff::AsPrinted,
        ..p
    };
    assert_eq!(
        forces(&printed, &State::new(0.0, 0.0, x3_at * 1.01, 0.0), road).tyre_n,
        0.0
    );

    // dynamic: on a rough ISO class E road the wheel lifts off; psi never exceeds 1
    let mut s = sim(
        p,
        ActuatorConfig::ideal(1.0),
        RoadSpec::from_name("iso-e", 4)
            .unwrap()
            .build(None)
            .unwrap(),
        4,
    );
    for _ in 0..15000 {
        let o = s.step(0.0, 1e-3);
        assert!(o.rtf <= 1.0 + 1e-12);
        let raw = p.k_t_n_per_m * (o.state[2] - o.road.z_m)
            + p.b_t_n_s_per_m * (o.state[3] - o.road.dz_mps);
        assert_eq!(o.tyre_lifted, raw >= load);
    }
    assert!(s.metrics().extras().lift_off_events > 0);
}

#[test]
fn passive_road1_matches_table2_within_1_percent() {
    let (row, _) = passive_row(
        QuarterCarParams::car(),
        &RoadSpec::from_name("bump-dip", 0).unwrap(),
        15.0,
        DEFAULT_SUBSTEPS,
    )
    .unwrap();
    let ours = row.as_array();
    let paper = TABLE2_PASSIVE.as_array();
    for i in [0, 1, 2, 5, 6, 7] {
        let err = (ours[i] / paper[i] - 1.0).abs();
        assert!(
            err < 0.01,
            "{}: ours {} paper {} ({:.3} %)",
            RideRow::COLUMNS[i],
            ours[i],
            paper[i],
            100.0 * err
        );
    }
    assert_eq!(row.peak_v, 0.0);
    assert_eq!(row.rms_v, 0.0);
}

/// A skyhook-plus-observer-like controller with one state (a leaky integrator of x1), to
/// exercise the jointly integrated controller state on the ideal path.
struct Skyhook {
    z: SVector<f64, 1>,
}
impl ContinuousController<1> for Skyhook {
    fn output(&mut self, _t: f64, x: &State, z: &SVector<f64, 1>) -> f64 {
        -(2500.0 * x[1] + 4000.0 * x[0] + 500.0 * z[0]) / 1.8
    }
    fn derivative(&mut self, _t: f64, x: &State, z: &SVector<f64, 1>, _v: f64) -> SVector<f64, 1> {
        SVector::<f64, 1>::new(x[0] - 0.5 * z[0])
    }
    fn state(&self) -> SVector<f64, 1> {
        self.z
    }
    fn set_state(&mut self, z: SVector<f64, 1>) {
        self.z = z;
    }
}

fn metrics_for(act: ActuatorConfig, sub: u32, ideal: bool) -> [f64; 8] {
    let mut s = sim(
        QuarterCarParams::car(),
        act,
        RoadSpec::from_name("bump-dip", 0)
            .unwrap()
            .build(None)
            .unwrap(),
        sub,
    );
    let mut ctrl = Skyhook {
        z: SVector::zeros(),
    };
    let mut v = 0.0;
    for _ in 0..15_000 {
        if ideal {
            s.step_with_controller(&mut ctrl, 1e-3);
        } else {
            // sampled: command computed from the exact state at the cycle start, held
            let o = s.step(v, 1e-3);
            let x = State::from(o.state);
            v = ctrl.output(o.t_s, &x, &ctrl.z.clone());
            let dz = ctrl.derivative(o.t_s, &x, &ctrl.z.clone(), v);
            ctrl.z += dz * 1e-3;
        }
    }
    s.metrics().row().as_array()
}

#[test]
fn halving_the_step_changes_every_metric_less_than_half_percent() {
    for act in [
        ActuatorConfig::ideal(1.0),
        ActuatorConfig::paper_dead_zone(),
        ActuatorConfig::paper_hysteresis(),
    ] {
        for ideal in [false, true] {
            let a = metrics_for(act, DEFAULT_SUBSTEPS, ideal);
            let b = metrics_for(act, 2 * DEFAULT_SUBSTEPS, ideal);
            for i in 0..8 {
                let rel = ((a[i] - b[i]) / b[i]).abs();
                eprintln!(
                    "{act:?} ideal={ideal} {}: rel change {rel:.2e}",
                    RideRow::COLUMNS[i]
                );
                assert!(
                    rel < 0.005,
                    "{act:?} ideal={ideal} {}: {} vs {} ({rel})",
                    RideRow::COLUMNS[i],
                    a[i],
                    b[i]
                );
            }
        }
    }
    // and the passive case
    let spec = RoadSpec::from_name("bump-dip", 0).unwrap();
    let (a, _) = passive_row(QuarterCarParams::car(), &spec, 15.0, DEFAULT_SUBSTEPS).unwrap();
    let (b, _) = passive_row(QuarterCarParams::car(), &spec, 15.0, 2 * DEFAULT_SUBSTEPS).unwrap();
    for (i, (x, y)) in a.as_array().iter().zip(b.as_array()).enumerate() {
        if y != 0.0 {
            assert!(((x - y) / y).abs() < 0.005, "{}", RideRow::COLUMNS[i]);
        }
    }
}

#[test]
fn ideal_path_controller_reduces_acceleration() {
    let (p, _) = passive_row(
        QuarterCarParams::car(),
        &RoadSpec::from_name("bump-dip", 0).unwrap(),
        15.0,
        4,
    )
    .unwrap();
    let active = metrics_for(ActuatorConfig::ideal(1.8), DEFAULT_SUBSTEPS, true);
    assert!(
        active[1] < p.rms_accel_mps2,
        "active {} passive {}",
        active[1],
        p.rms_accel_mps2
    );
}

#[test]
fn first_order_lag_and_saturation() {
    // tau = 10 ms: after one time constant the force is 1 - 1/e of the step
    let act = ActuatorConfig::Ideal {
        k: 1.0,
        lag_s: Some(0.01),
        saturation_n: Some(80.0),
    };
    let mut s = sim(
        QuarterCarParams::car(),
        act,
        Box::new(Flat),
        DEFAULT_SUBSTEPS,
    );
    let mut out = None;
    for _ in 0..10 {
        out = Some(s.step(100.0, 1e-3));
    }
    let o = out.unwrap();
    let expect = 100.0 * (1.0 - (-1.0f64).exp());
    assert!(
        (o.actuator_force_n - expect).abs() < 0.01,
        "{}",
        o.actuator_force_n
    );
    assert!(!o.actuator_saturated);
    for _ in 0..40 {
        out = Some(s.step(100.0, 1e-3));
    }
    let o = out.unwrap();
    assert_eq!(o.actuator_force_n, 80.0);
    assert!(o.actuator_saturated);
    // disabled actuator: zero force whatever the command (watchdog path)
    s.set_actuator_enabled(false);
    assert_eq!(s.step(100.0, 1e-3).actuator_force_n, 0.0);
}
