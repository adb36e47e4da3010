//! Closed loop through the real frames (E2E, supervisor, estimator) against plant-emulator,
//! with the one shipped configuration (`EcuConfig::car()`, = config/car.toml) in every case.
mod common;
use common::*;
use ecu::config::EcuConfig;
use plant_emulator::prelude::*;

fn check_safety(r: &RideRow) {
    assert!(
        r.peak_rsd.abs() < 1.0 && r.peak_rtf.abs() < 1.0,
        "RSD/RTF: {r:?}"
    );
}

#[test]
fn road1_default_sensors_cut_at_least_90_percent() {
    for act in [
        ActuatorConfig::paper_dead_zone(),
        ActuatorConfig::paper_hysteresis(),
    ] {
        let case = Case::road1(act);
        let p = run_passive(&case);
        let s = run_stack(&EcuConfig::car(), &case);
        let c = cut(&s.row, &p);
        println!(
            "road 1 {act:?}: passive {:.4} stack {:.5} cut {c:.2} %",
            p.rms_accel_mps2, s.row.rms_accel_mps2
        );
        assert!(c >= 90.0, "cut {c:.2} % < 90 %");
        assert_eq!(s.counters.rejected_frames, 0);
        assert_eq!(s.transitions, 1, "INIT -> ACTIVE only");
        check_safety(&s.row);
    }
}

#[test]
fn road1_noise_free_sensors_within_1_6x_of_ideal_path() {
    for act in [
        ActuatorConfig::paper_dead_zone(),
        ActuatorConfig::paper_hysteresis(),
    ] {
        let mut case = Case::road1(act);
        case.sensors.accel_noise_density = 0.0;
        let ideal = run_ideal(&case);
        let s = run_stack(&EcuConfig::car(), &case);
        let ratio = s.row.rms_accel_mps2 / ideal.rms_accel_mps2;
        println!(
            "noise-free {act:?}: ideal {:.5} stack {:.5} ratio {ratio:.3}",
            ideal.rms_accel_mps2, s.row.rms_accel_mps2
        );
        assert!(ratio <= 1.6, "ratio {ratio:.3} > 1.6");
        check_safety(&s.row);
    }
}
