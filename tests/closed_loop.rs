//! Issue 5's acceptance values, asserted on the real stack (plant node and ECU node over the
//! in-process bus, lockstep) and on the ideal path. Each floor sits just below the value measured (given beside it, with the goal).
use suspension::cli::ActuatorArg;
use suspension::closed_loop::{self, ControllerChoice, PathChoice, RunResult};
use suspension::paper::{self, PaperRow};
use suspension::sweep;
use suspension::tables::{case_spec, Case};

fn run(
    controller: ControllerChoice,
    actuator: ActuatorArg,
    road: &str,
    path: PathChoice,
    noise: Option<f64>,
) -> RunResult {
    let case = Case {
        label: "",
        controller,
        actuator,
    };
    let mut spec = case_spec(&case, road, path, 1).expect("spec");
    if let Some(n) = noise {
        spec.sensors.accel_noise_density = n;
    }
    closed_loop::run(&spec, false, None).expect("run")
}

fn rel(ours: f64, paper: f64) -> f64 {
    (ours / paper - 1.0).abs()
}

fn paper_row(label: &str) -> PaperRow {
    paper::find(&paper::TABLE2, label).expect("paper row")
}

#[test]
fn passive_road1_matches_table2_within_1pct_through_the_stack() {
    let r = run(
        ControllerChoice::Passive,
        ActuatorArg::DeadZone,
        "bump-dip",
        PathChoice::Stack,
        None,
    );
    let p = paper_row("Passive");
    let m = &r.metrics;
    let cols = [
        ("peak accel", m.peak_accel_mps2, p.peak_accel),
        ("rms accel", m.rms_accel_mps2, p.rms_accel),
        ("wrms accel", m.wrms_accel_mps2, p.wrms_accel.unwrap()),
        ("peak rsd", m.peak_rsd, p.peak_rsd),
        ("peak rtf", m.peak_rtf, p.peak_rtf),
        ("rms rtf", m.rms_rtf, p.rms_rtf),
    ];
    for (name, ours, paper) in cols {
        assert!(
            rel(ours, paper) < 0.01,
            "{name}: ours {ours} vs paper {paper}"
        );
    }
    let e = r.ecu.unwrap();
    assert_eq!(e.rejected_frames, 0);
    assert_eq!(
        e.good_frames, 15_000,
        "every sensor frame crossed the bus and was accepted"
    );
}

#[test]
fn ideal_path_road1_ldo_smc_matches_table2() {
    for (act, label) in [
        (ActuatorArg::DeadZone, "Dead-zone LDO-SMC"),
        (ActuatorArg::Hysteresis, "Hysteresis LDO-SMC"),
    ] {
        let r = run(
            ControllerChoice::LdoSmc,
            act,
            "bump-dip",
            PathChoice::Ideal,
            None,
        );
        let p = paper_row(label);
        let m = &r.metrics;
        assert!(
            rel(m.rms_accel_mps2, p.rms_accel) < 0.20,
            "{label} rms {} vs {}",
            m.rms_accel_mps2,
            p.rms_accel
        );
        assert!(
            rel(m.wrms_accel_mps2, p.wrms_accel.unwrap()) < 0.20,
            "{label} wrms {}",
            m.wrms_accel_mps2
        );
        for (name, ours, paper) in [
            ("peak v", m.peak_v, p.peak_v.unwrap()),
            ("rms v", m.rms_v, p.rms_v.unwrap()),
            ("peak rsd", m.peak_rsd, p.peak_rsd),
            ("peak rtf", m.peak_rtf, p.peak_rtf),
            ("rms rtf", m.rms_rtf, p.rms_rtf),
        ] {
            assert!(
                rel(ours, paper) < 0.02,
                "{label} {name}: ours {ours} vs paper {paper}"
            );
        }
    }
}

/// Measured 1.450x (dead-zone) and 1.361x (hysteresis); goal 1.2x (issue 16).
#[test]
fn stack_with_noise_free_sensors_is_within_1_47x_of_ideal() {
    for act in [ActuatorArg::DeadZone, ActuatorArg::Hysteresis] {
        let ideal = run(
            ControllerChoice::LdoSmc,
            act,
            "bump-dip",
            PathChoice::Ideal,
            None,
        );
        let stack = run(
            ControllerChoice::LdoSmc,
            act,
            "bump-dip",
            PathChoice::Stack,
            Some(0.0),
        );
        let ratio = stack.metrics.rms_accel_mps2 / ideal.metrics.rms_accel_mps2;
        assert!(ratio <= 1.47, "{act:?}: stack/ideal RMS = {ratio:.3}");
    }
}

/// Issue 16's noise-free goal (stack RMS / ideal RMS <= 1.2x): the ratio above is the filter
/// tuned for the default 100 ug/sqrt(Hz) part while the sensor is noise-free. Told the data
/// sheet of a 25 ug/sqrt(Hz) part (ADXL355 class, `[estimator] accel_noise_density`), the
/// same stack measures 0.977x (dead-zone) and 0.875x (hysteresis). Bounds 1.0x and 0.9x.
#[test]
fn stack_with_noise_free_sensors_tuned_for_a_25ug_part_is_within_1_2x_of_ideal() {
    for (act, bound) in [(ActuatorArg::DeadZone, 1.0), (ActuatorArg::Hysteresis, 0.9)] {
        let ideal = run(
            ControllerChoice::LdoSmc,
            act,
            "bump-dip",
            PathChoice::Ideal,
            None,
        );
        let case = Case {
            label: "",
            controller: ControllerChoice::LdoSmc,
            actuator: act,
        };
        let mut spec = case_spec(&case, "bump-dip", PathChoice::Stack, 1).expect("spec");
        spec.sensors.accel_noise_density = 0.0;
        spec.ecu.estimator.accel_noise_density = suspension::sensor_study::PARTS[1].density;
        let stack = closed_loop::run(&spec, false, None).expect("run");
        let ratio = stack.metrics.rms_accel_mps2 / ideal.metrics.rms_accel_mps2;
        println!("{act:?}: stack/ideal RMS = {ratio:.3}");
        assert!(
            ratio <= bound,
            "{act:?}: stack/ideal RMS = {ratio:.3} > {bound}"
        );
    }
}

/// Road 1 measured 94.0 % / 94.0 % (dead-zone / hysteresis; goal 95 %, issue 5's floor 90 %);
/// paper road 2, seed 1, measured 79.8 % / 80.2 % (goal 85 %).
#[test]
fn stack_with_default_sensors_cuts_road1_by_93_5pct_road2_by_79_5pct_and_keeps_rsd_rtf_below_1() {
    for (road, floor) in [("bump-dip", 0.935), ("paper-road-2", 0.795)] {
        let passive = run(
            ControllerChoice::Passive,
            ActuatorArg::DeadZone,
            road,
            PathChoice::Stack,
            None,
        );
        for act in [ActuatorArg::DeadZone, ActuatorArg::Hysteresis] {
            let r = run(ControllerChoice::LdoSmc, act, road, PathChoice::Stack, None);
            let cut = 1.0 - r.metrics.rms_accel_mps2 / passive.metrics.rms_accel_mps2;
            assert!(
                cut >= floor,
                "{road} {act:?}: cut {:.1} % < {:.1} %",
                100.0 * cut,
                100.0 * floor
            );
            assert!(
                r.extras.max_abs_rsd < 1.0,
                "{road} {act:?}: |RSD| {}",
                r.extras.max_abs_rsd
            );
            assert!(
                r.metrics.peak_rtf < 1.0 && r.extras.min_rtf > -1.0,
                "{road} {act:?}: RTF"
            );
            assert_eq!(r.ecu.unwrap().final_mode, "ACTIVE");
        }
    }
}

fn robustness_cells(select: impl Fn(&sweep::Cell) -> bool) {
    let cells = sweep::run_sweep(false, 1e-3, 1, &ecu::config::EcuConfig::car()).expect("sweep");
    let table = sweep::render(&cells);
    let mut checked = 0;
    for c in cells.iter().filter(|c| c.acceptance && select(c)) {
        checked += 1;
        assert!(
            c.cut_pct >= sweep::ACCEPTANCE_CUT_PCT,
            "{} {}: {:.1} %\n{table}",
            c.name,
            c.actuator,
            c.cut_pct
        );
        assert!(
            c.max_abs_rsd < 1.0,
            "{} {}: |RSD| {}",
            c.name,
            c.actuator,
            c.max_abs_rsd
        );
    }
    assert!(checked > 0, "no acceptance cell selected");
}

#[test]
fn robustness_plant_and_actuator_variations_keep_85pct_cut_with_unchanged_parameters() {
    robustness_cells(|c| !c.name.starts_with("ISO class D"));
}

/// ISO class D (calibrated like paper road 2) at 20 and 30 m/s with the default accelerometer:
/// the stack reaches 86.0-87.4 % with the ECU's internal-model observer (85 % floor).
#[test]
fn robustness_iso_class_d_keeps_85pct_cut_with_unchanged_parameters() {
    robustness_cells(|c| c.name.starts_with("ISO class D"));
}

/// Issue 16's "never worse than passive": with the production observer (`car-production`:
/// the internal model's severity schedule on), every cell of `sweep --full` (ISO A-D at
/// 10-30 m/s, every actuator variant, the parameter variations, accelerometer noise, 0.5 and
/// 2 ms periods) beats passive. Worst cell ISO A at 10 m/s, dead-zone: 14.4 % (goal > 0 %;
/// the `car` preset, which reproduces the tables, reaches -21.6 % there). Floor 12 %.
#[test]
fn production_preset_beats_passive_in_every_full_sweep_cell() {
    let ecu = ecu::config::EcuConfig::validated_preset("car-production").expect("preset");
    let cells = sweep::run_sweep(true, 1e-3, 1, &ecu).expect("sweep");
    let table = sweep::render(&cells);
    assert!(cells.len() >= 47, "{table}");
    for c in &cells {
        assert!(
            c.cut_pct >= 12.0,
            "{} {}: {:.1} %\n{table}",
            c.name,
            c.actuator,
            c.cut_pct
        );
        assert!(
            c.max_abs_rsd < 1.0 && c.peak_rtf < 1.0,
            "{} {}\n{table}",
            c.name,
            c.actuator
        );
        assert_eq!(c.final_mode, "ACTIVE", "{} {}", c.name, c.actuator);
    }
}

/// The sensor-set study, run once for the tests below.
fn sensor_study() -> &'static [suspension::sensor_study::Row] {
    static ROWS: std::sync::OnceLock<Vec<suspension::sensor_study::Row>> =
        std::sync::OnceLock::new();
    ROWS.get_or_init(|| suspension::sensor_study::run_study(1).expect("study"))
}

/// Issue 16's sensor-set study: with a 25 ug/sqrt(Hz) accelerometer (ADXL355 class) and the
/// ECU told its noise, the cut goals of default sensors (road 1 >= 95 %, paper road 2 >= 85 %)
/// are met with the DBC's sensor set; the default 100 ug/sqrt(Hz) part misses them (asserted
/// in `tables`' tests). Measured (dead-zone): road 1 97.6 % (car), 97.8 % (car-production and
/// with k0 identified); paper road 2 90.9 %, 90.6 %, 90.2 %; floors 97 % and 90 %.
#[test]
fn adxl355_class_accelerometer_meets_the_road_1_and_road_2_cut_goals() {
    let rows = sensor_study();
    let table = suspension::sensor_study::render(rows);
    let adxl = suspension::sensor_study::PARTS[1].name;
    let dbc = suspension::sensor_study::SETS[0].name;
    for r in rows.iter().filter(|r| r.part == adxl && r.set == dbc) {
        let floor = match r.road.as_str() {
            "road 1 (bump-dip)" => 97.0,
            "paper road 2" => 90.0,
            _ => 0.0, // every other road: better than passive
        };
        for cut in r.cut_pct {
            assert!(cut > floor, "{} {}: {cut:.1} %\n{table}", r.road, r.preset);
        }
    }
}

/// Issue 16's sensor-set study, the richer sets with today's 100 ug/sqrt(Hz) parts: a wheel
/// accelerometer, with the actuator gain identified (k0 = 1.62) and the production observer,
/// meets both cut goals (road 1 >= 95 %, paper road 2 >= 85 %); a ride-height sensor beside it
/// adds a little. Measured (dead-zone / hysteresis): wheel accelerometer road 1 95.6 / 95.7 %,
/// road 2 85.6 / 87.7 %; with the ride-height sensor 96.6 / 97.2 % and 86.1 / 89.5 %. Floors
/// 95.4 / 85.4 % and 96.4 / 85.9 %. Every cell of that configuration beats passive (the worst:
/// ISO A at 10 m/s, 15.3 % with the DBC's set; floor 14 %).
#[test]
fn wheel_accelerometer_with_identified_actuator_gain_meets_the_cut_goals_with_default_parts() {
    use suspension::sensor_study::{PARTS, SETS, VARIANTS};
    let rows = sensor_study();
    let table = suspension::sensor_study::render(rows);
    let find = |road: &str, set: &str| {
        rows.iter()
            .find(|r| {
                r.road == road
                    && r.part == PARTS[0].name
                    && r.preset == VARIANTS[2].name
                    && r.set == set
            })
            .unwrap_or_else(|| panic!("no row {road} {set}\n{table}"))
    };
    for (set, road1, road2) in [(SETS[1].name, 95.4, 85.4), (SETS[2].name, 96.4, 85.9)] {
        for (road, floor) in [("road 1 (bump-dip)", road1), ("paper road 2", road2)] {
            for cut in find(road, set).cut_pct {
                assert!(
                    cut > floor,
                    "{road}, {set}: {cut:.1} % (floor {floor})\n{table}"
                );
            }
        }
    }
    for r in rows
        .iter()
        .filter(|r| r.part == PARTS[0].name && r.preset == VARIANTS[2].name)
    {
        for cut in r.cut_pct {
            assert!(cut > 14.0, "{} {}: {cut:.1} %\n{table}", r.road, r.set);
        }
    }
}
