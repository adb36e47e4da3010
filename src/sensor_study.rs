//! `sensors`: what each sensor set buys (issue 16's sensor-set study, pure simulation).
//! Every road (road 1, paper road 2, ISO A-D at 10-30 m/s calibrated like paper road 2) runs
//! passive and LDO-SMC through the stack with each sensor set, every accelerometer of one
//! datasheet class, the ECU told that part's noise density, with the `car` and the
//! `car-production` observers. The encoder is the DBC's (2 um) throughout.
//!
//! The sets: the DBC's (body accelerometer and encoder); plus a wheel (unsprung)
//! accelerometer; plus a wheel accelerometer and a ride-height (suspension deflection) sensor.
//! The wheel sensors' samples reach the ECU beside the bus (the DBC has no frame for them;
//! `closed_loop::run_stack_lockstep`), and the ECU's internal-model observer follows only what
//! they leave of d1 ([`ecu::controller::RoadForce`]).
use anyhow::Result;
use plant_emulator::prelude::*;
use plant_emulator::road::{IsoParams, PAPER_ROAD2_INTENSITY_DIVISOR};
use plant_emulator::sensors::{RideHeightConfig, WheelAccelConfig};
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

/// A sensor set beyond the DBC's body accelerometer and encoder.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct SensorSet {
    /// Short name.
    pub name: &'static str,
    /// A wheel accelerometer (of the body accelerometer's class).
    pub wheel_accel: bool,
    /// A ride-height sensor's resolution [m], if fitted.
    pub ride_height_step_m: Option<f64>,
}

/// A 12-bit Hall-effect ride-height sensor over +-100 mm of travel: 200 mm / 4096 = 48.8 um.
pub const RIDE_HEIGHT_STEP_M: f64 = 0.2 / 4096.0;

/// The wheel accelerometer's resolution [m/s^2] (a +-50 g part in 20 bits).
pub const WHEEL_ACCEL_QUANTUM_MPS2: f64 = 1e-3;

/// The sets studied.
pub const SETS: [SensorSet; 3] = [
    SensorSet {
        name: "body accel + encoder (DBC)",
        wheel_accel: false,
        ride_height_step_m: None,
    },
    SensorSet {
        name: "+ wheel accel",
        wheel_accel: true,
        ride_height_step_m: None,
    },
    SensorSet {
        name: "+ wheel accel + ride height",
        wheel_accel: true,
        ride_height_step_m: Some(RIDE_HEIGHT_STEP_M),
    },
];

/// One row: a road, a part, a sensor set, an ECU preset; both actuators.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// Road.
    pub road: String,
    /// Accelerometer class.
    pub part: &'static str,
    /// Sensor set.
    pub set: &'static str,
    /// ECU configuration ([`EcuVariant::name`]).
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

/// An ECU configuration of the study: a shipped preset, optionally with the actuator gain
/// identified.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct EcuVariant {
    /// Row label.
    pub name: &'static str,
    /// The shipped preset (`ecu/config/<preset>.toml`).
    pub preset: &'static str,
    /// eq (23)'s `k0 / m_s0` set to the plant's actuator gain over its sprung mass,
    /// `k0 = k m_s0 / m_s` (1.62 for the car's actuators: k = 1.8, m_s = 390 kg, m_s0 =
    /// 350 kg), as an end-of-line identification of the actuator would give it; the presets
    /// keep the paper's k0 = 1.
    pub identified_gain: bool,
}

/// The ECU configurations studied.
pub const VARIANTS: [EcuVariant; 3] = [
    EcuVariant {
        name: "car",
        preset: "car",
        identified_gain: false,
    },
    EcuVariant {
        name: "car-production",
        preset: "car-production",
        identified_gain: false,
    },
    EcuVariant {
        name: "car-production, k0 identified",
        preset: "car-production",
        identified_gain: true,
    },
];

/// Runs the study (all cores).
pub fn run_study(seed: u64) -> Result<Vec<Row>> {
    let roads = roads();
    // Each preset read and validated once, not per job.
    let presets = VARIANTS
        .iter()
        .map(|v| ecu::config::EcuConfig::validated_preset(v.preset))
        .collect::<Result<Vec<_>, _>>()?;
    let mut jobs = Vec::new();
    for (ri, _) in roads.iter().enumerate() {
        for part in PARTS {
            for vi in 0..VARIANTS.len() {
                for set in SETS {
                    jobs.push((ri, part, vi, set));
                }
            }
        }
    }
    parallel_map(&jobs, |&(ri, part, vi, set)| {
        let (road_label, iso) = &roads[ri];
        let (variant, ecu) = (VARIANTS[vi], presets[vi]);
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
            s.ecu = ecu;
            s.ecu.estimator.accel_noise_density = part.density;
            if variant.identified_gain {
                let k = s.actuator.build()?.kind.gain();
                s.ecu.controller.k0 = k * s.ecu.controller.m_s0 / s.params.m_s_kg;
            }
            s.ecu
                .validate_as(variant.name)
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            s.sensors.accel_noise_density = part.density;
            s.sensors.wheel_accel = set.wheel_accel.then_some(WheelAccelConfig {
                noise_density: part.density,
                quantum_mps2: WHEEL_ACCEL_QUANTUM_MPS2,
            });
            s.sensors.ride_height = set.ride_height_step_m.map(|step_m| RideHeightConfig {
                step_m,
                noise_m: 0.0,
            });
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
            set: set.name,
            preset: variant.name,
            passive_rms: passive,
            active_rms: active,
            cut_pct: active.map(|a| 100.0 * (1.0 - a / passive)),
        })
    })
}

/// The study as text: one block per accelerometer class and ECU configuration, a row per
/// road, the RMS cut against passive of each sensor set (dead-zone / hysteresis) [%].
pub fn render(rows: &[Row]) -> String {
    let mut s = String::new();
    for part in PARTS {
        for variant in VARIANTS {
            s.push_str(&format!(
                "accelerometers {}, ECU {}: cut against passive, dead-zone / hysteresis [%]\n",
                part.name, variant.name
            ));
            s.push_str(&format!("{:<20}{:>12}", "road", "passive RMS"));
            for set in SETS {
                s.push_str(&format!("{:>30}", set.name));
            }
            s.push('\n');
            for (road, _) in roads() {
                let mut line = String::new();
                for set in SETS {
                    let Some(r) = rows.iter().find(|r| {
                        r.road == road
                            && r.part == part.name
                            && r.preset == variant.name
                            && r.set == set.name
                    }) else {
                        continue;
                    };
                    if line.is_empty() {
                        line = format!("{:<20}{:>12.5}", road, r.passive_rms);
                    }
                    line.push_str(&format!(
                        "{:>30}",
                        format!("{:.1} / {:.1}", r.cut_pct[0], r.cut_pct[1])
                    ));
                }
                if !line.is_empty() {
                    s.push_str(&line);
                    s.push('\n');
                }
            }
            s.push('\n');
        }
    }
    s
}
