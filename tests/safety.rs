//! The safety monitors on the in-process fault matrix (`suspension faults`): sensor faults that
//! E2E cannot see and a second sender, judged on the plant's ground truth; and no false alarm
//! on clean roads. Figures measured at the commit that added this file are beside each bound.
use ecu::config::EcuConfig;
use suspension::safety_matrix::{self, Row};

fn rows() -> Vec<Row> {
    safety_matrix::run_matrix(&EcuConfig::car()).expect("matrix runs")
}

fn row<'a>(rows: &'a [Row], starts: &str) -> &'a Row {
    rows.iter()
        .find(|r| r.fault.starts_with(starts))
        .unwrap_or_else(|| panic!("no row {starts}"))
}

#[test]
fn every_fault_is_detected_and_no_command_follows_a_detection() {
    for r in rows() {
        assert!(r.time_to_safe_ms.is_some(), "{}: never SAFE", r.fault);
        assert_eq!(
            r.commands_after_detection, 0,
            "{}: ACTIVE/DEGRADED commands after the detection",
            r.fault
        );
    }
}

#[test]
fn the_ride_until_safe_is_never_worse_than_passive() {
    // Measured: 0.0006-0.45 m/s^2 against the passive car's 0.27-0.58 over the same intervals.
    for r in rows() {
        assert!(
            r.rms_until_safe <= r.passive_rms_until_safe,
            "{}: {:.4} m/s^2 until SAFE, passive {:.4}",
            r.fault,
            r.rms_until_safe,
            r.passive_rms_until_safe
        );
    }
}

#[test]
fn time_to_safe_per_fault_is_within_its_measured_bound() {
    let rows = rows();
    // (row, bound ms, measured ms)
    for (name, bound, measured) in [
        ("position stuck at 0.02", 2.0, 0.0),
        ("position offset +0.005", 2.0, 0.0),
        ("position offset +0.0005", 2.0, 0.0),
        ("position drift", 5.0, 2.0),
        ("position noise burst", 2.0, 0.0),
        ("accel stuck at 0", 12.0, 9.0),
        ("accel stuck at its last", 12.0, 8.0),
        ("accel offset", 12.0, 8.0),
        ("accel noise burst", 200.0, 166.0),
        ("accel drift", 450.0, 419.0),
        ("second sender, answering each frame, position", 2.0, 0.0),
        ("second sender, answering each frame, genuine", 8.0, 5.0),
        ("second sender, own counter sequence, position", 8.0, 6.0),
        ("second sender, own counter sequence, genuine", 8.0, 5.0),
    ] {
        let t = row(&rows, name).time_to_safe_ms.expect("SAFE");
        assert!(
            t <= bound,
            "{name}: SAFE after {t} ms (measured {measured}, bound {bound})"
        );
    }
    // A position stuck at its last value on a body the law holds still is consistent with the
    // accelerometer: seen only when the fault ends (2,000 ms), the ride meanwhile 0.0136 m/s^2.
    let r = row(&rows, "position stuck at its last");
    assert!(r.rms_until_safe < 0.02, "{r:?}");
}

#[test]
fn a_second_sender_is_named_as_such() {
    let rows = rows();
    // With plausible (genuine) values only the second-sender detector can see it.
    for name in [
        "second sender, answering each frame, genuine",
        "second sender, own counter sequence, genuine",
    ] {
        assert_eq!(row(&rows, name).reason, "SECOND_SENDER", "{name}");
    }
    assert_eq!(row(&rows, "accel stuck at 0").reason, "IMPLAUSIBLE_SENSOR");
}

#[test]
fn the_sweep_raises_no_false_alarm() {
    let cells =
        suspension::sweep::run_sweep(true, 1e-3, 1, &ecu::config::EcuConfig::car()).expect("sweep");
    let alarms: Vec<_> = cells
        .iter()
        .filter(|c| c.safety_alarms > 0)
        .map(|c| format!("{} {}: {}", c.name, c.actuator, c.safety_alarms))
        .collect();
    assert!(alarms.is_empty(), "false alarms: {alarms:?}");
    let quiet = suspension::sweep::run_sweep(true, 0.0, 1, &ecu::config::EcuConfig::car())
        .expect("noise-free sweep");
    assert!(quiet.iter().all(|c| c.safety_alarms == 0));
}
