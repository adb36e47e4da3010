//! `sensors`: what the accelerometer buys (issue 16's sensor-set study, pure simulation).
//! Every road (road 1, paper road 2, ISO A-D at 10-30 m/s calibrated like paper road 2) runs
//! passive and LDO-SMC through the stack with an accelerometer of each datasheet class, the
//! ECU told that part's noise density (`[estimator] accel_noise_density`), with the `car` and
//! the `car-production` observers. The encoder is the DBC's (2 um) throughout.
use anyhow::Result;
use plant_emulator::prelude::*;
use plant_emulator::road::{IsoParams, PAPER_ROAD2_INTENSITY_DIVISOR};
use serde::Serialize;

use crate::cli::ActuatorArg;
use crate::closed_loop::{self, ControllerChoice, PathChoice};
use crate::tables::{case_spec, parallel_map, Case};

/// An accelerometer class: a name and its white-noise density.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct AccelPart {
    /// Datasheet class.
    pub name: &'static str,
    /// Noise density [(m/s^2)/sqrt(Hz)].
    pub density: f64,
}

/// The classes studied: today's default, and a 25 ug/sqrt(Hz) part of the ADXL355 class
/// (1 g = 9.80665 m/s^2).
pub const PARTS: [AccelPart; 2] = [
    AccelPart {
        name: "100 ug/sqrt(Hz) (default)",
        density: 1e-3,
    },
    AccelPart {
        name: "25 ug/sqrt(Hz) (ADXL355 class)",
        density: 25e-6 * 9.806_65,
    },
];

/// One row: a road, a part, an ECU preset; both actuators.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// Road.
    pub road: String,
    /// Accelerometer class.
    pub part: &'static str,
    /// ECU preset.
    pub preset: &'static str,
    /// Passive RMS acceleration [m/s^2].
    pub passive_rms: f64,
    /// LDO-SMC RMS, dead-zone and hysteresis [m/s^2].
    pub active_rms: [f64; 2],
    /// RMS cut against passive, dead-zone and hysteresis [%].
    pub cut_pct: [f64; 2],
}

fn roads() -> Vec<(String, Option<(char, f64)>)> {
    let mut r = vec![
        ("road 1 (bump-dip)".to_string(), None),
        ("paper road 2".to_string(), None),
    ];
    for class in ['A', 'B', 'C', 'D'] {
        for v in [10.0, 20.0, 30.0] {
            r.push((format!("ISO {class}, {v} m/s"), Some((class, v))));
        }
    }
    r
}

/// Runs the study (all cores).
pub fn run_study(seed: u64) -> Result<Vec<Row>> {
    let presets = [
        ("car", ecu::config::EcuConfig::validated_preset("car")?),
        (
            "car-production",
            ecu::config::EcuConfig::validated_preset("car-production")?,
        ),
    ];
    let roads = roads();
    let mut jobs = Vec::new();
    for (ri, _) in roads.iter().enumerate() {
        for part in PARTS {
            for (pi, _) in presets.iter().enumerate() {
                jobs.push((ri, part, pi));
            }
        }
    }
    parallel_map(&jobs, |&(ri, part, pi)| {
        let (road_label, iso) = &roads[ri];
        let (preset, ecu) = &presets[pi];
        let run = |controller, actuator| -> Result<f64> {
            let case = Case {
                label: "",
                controller,
                actuator,
            };
            let base = if ri == 1 { "paper-road-2" } else { "bump-dip" };
            let mut s = case_spec(&case, base, PathChoice::Stack, seed)?;
            if let Some((class, v)) = *iso {
                let mut p = IsoParams::class(class, seed)
                    .ok_or_else(|| anyhow::anyhow!("ISO class {class}"))?;
                p.speed_mps = v;
                p.intensity_divisor = PAPER_ROAD2_INTENSITY_DIVISOR;
                s.road = RoadSpec::Iso(p);
            }
            s.ecu = *ecu;
            s.ecu.estimator.accel_noise_density = part.density;
            s.sensors.accel_noise_density = part.density;
            Ok(closed_loop::run(&s, false, None)?.metrics.rms_accel_mps2)
        };
        let passive = run(ControllerChoice::Passive, ActuatorArg::DeadZone)?;
        let active = [
            run(ControllerChoice::LdoSmc, ActuatorArg::DeadZone)?,
            run(ControllerChoice::LdoSmc, ActuatorArg::Hysteresis)?,
        ];
        Ok(Row {
            road: road_label.clone(),
            part: part.name,
            preset,
            passive_rms: passive,
            active_rms: active,
            cut_pct: active.map(|a| 100.0 * (1.0 - a / passive)),
        })
    })
}

/// The study as a text table.
pub fn render(rows: &[Row]) -> String {
    let mut s = format!(
        "{:<20}{:<32}{:<16}{:>12}{:>12}{:>8}{:>12}{:>8}\n",
        "road",
        "accelerometer",
        "ECU preset",
        "passive RMS",
        "dead-zone",
        "cut %",
        "hysteresis",
        "cut %"
    );
    for r in rows {
        s.push_str(&format!(
            "{:<20}{:<32}{:<16}{:>12.5}{:>12.5}{:>8.1}{:>12.5}{:>8.1}\n",
            r.road,
            r.part,
            r.preset,
            r.passive_rms,
            r.active_rms[0],
            r.cut_pct[0],
            r.active_rms[1],
            r.cut_pct[1]
        ));
    }
    s
}
