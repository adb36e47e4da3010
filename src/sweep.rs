//! `sweep`: robustness over a grid of roads, plant parameters, actuator defects, sensor noise
//! and ECU period, with the controller's parameters never retuned (the paper's claim).
//! Every cell runs passive and LDO-SMC through the stack and reports the RMS cut.
use anyhow::Result;
use plant_emulator::prelude::*;
use plant_emulator::road::{IsoParams, PAPER_ROAD2_INTENSITY_DIVISOR};
use serde::Serialize;

use crate::cli::ActuatorArg;
use crate::closed_loop::{self, ControllerChoice, PathChoice, RunSpec};
use crate::tables::{case_spec, parallel_map, Case};

/// The acceptance floor of issue 5 for every acceptance cell [%].
pub const ACCEPTANCE_CUT_PCT: f64 = 85.0;

/// One grid cell.
#[derive(Debug, Clone, Serialize)]
pub struct Cell {
    /// What is varied.
    pub name: String,
    /// Actuator model.
    pub actuator: &'static str,
    /// Part of issue 5's acceptance grid.
    pub acceptance: bool,
    /// Passive RMS acceleration [m/s^2].
    pub passive_rms: f64,
    /// LDO-SMC RMS acceleration [m/s^2].
    pub active_rms: f64,
    /// RMS cut [%].
    pub cut_pct: f64,
    /// Largest |RSD|.
    pub max_abs_rsd: f64,
    /// Peak RTF.
    pub peak_rtf: f64,
    /// Final ECU mode.
    pub final_mode: &'static str,
    /// Safety-monitor detections in the LDO-SMC run (false alarms: the roads are clean).
    pub safety_alarms: u32,
    /// The plausibility monitor's peaks in the LDO-SMC run.
    pub monitor_peaks: ecu::monitor::Peaks,
}

type Modifier = Box<dyn Fn(&mut RunSpec) + Send + Sync>;

struct CellDef {
    name: String,
    road: &'static str,
    acceptance: bool,
    actuators: Vec<ActuatorArg>,
    modify: Modifier,
}

fn def(name: &str, acceptance: bool, actuators: &[ActuatorArg], modify: Modifier) -> CellDef {
    CellDef {
        name: name.to_string(),
        road: "bump-dip",
        acceptance,
        actuators: actuators.to_vec(),
        modify,
    }
}

fn iso_d(speed: f64) -> Modifier {
    Box::new(move |s: &mut RunSpec| {
        let mut p = IsoParams::class('D', s.seed).expect("class D exists");
        p.speed_mps = speed;
        p.intensity_divisor = PAPER_ROAD2_INTENSITY_DIVISOR;
        s.road = RoadSpec::Iso(p);
        s.road_name = format!("iso-d (calibrated like paper road 2), {speed} m/s");
    })
}

fn grid(full: bool) -> Vec<CellDef> {
    use ActuatorArg::{DeadZone, Hysteresis};
    let both = [DeadZone, Hysteresis];
    let mut cells = vec![
        def("nominal (road 1)", false, &both, Box::new(|_| {})),
        def("ISO class D, 20 m/s", true, &both, iso_d(20.0)),
        def("ISO class D, 30 m/s", true, &both, iso_d(30.0)),
        def(
            "sprung mass -20 %",
            true,
            &both,
            Box::new(|s| s.params.m_s_kg *= 0.8),
        ),
        def(
            "sprung mass +20 %",
            true,
            &both,
            Box::new(|s| s.params.m_s_kg *= 1.2),
        ),
        def(
            "spring and damper -30 %",
            true,
            &both,
            Box::new(|s| scale_suspension(s, 0.7)),
        ),
        def(
            "spring and damper +30 %",
            true,
            &both,
            Box::new(|s| scale_suspension(s, 1.3)),
        ),
        def(
            "dead-zone twice as wide",
            true,
            &[DeadZone],
            Box::new(|s| {
                s.actuator = ActuatorConfig::DeadZone {
                    m: 1.8,
                    b_l: -6.0,
                    b_r: 4.0,
                    lag_s: None,
                    saturation_n: None,
                }
            }),
        ),
    ];
    if full {
        for v in [10.0, 20.0, 30.0] {
            for class in ['A', 'B', 'C', 'D'] {
                if class == 'D' && v > 10.0 {
                    continue; // ISO D at 20 and 30 m/s are acceptance cells above
                }
                cells.push(def(
                    &format!("ISO {class} (cal. as road 2), {v} m/s"),
                    false,
                    &both,
                    Box::new(move |s| {
                        let mut p = IsoParams::class(class, s.seed).expect("class exists");
                        p.speed_mps = v;
                        p.intensity_divisor = PAPER_ROAD2_INTENSITY_DIVISOR;
                        s.road = RoadSpec::Iso(p);
                    }),
                ));
            }
        }
        for (g, a) in [(1.0, 0.5), (4.0, 2.0)] {
            cells.push(def(
                &format!("hysteresis gamma {g}, alpha {a}"),
                false,
                &[Hysteresis],
                Box::new(move |s| {
                    s.actuator = ActuatorConfig::Hysteresis {
                        mu1: 1.8,
                        mu2: 1.0,
                        gamma: g,
                        alpha: a,
                        n: 1.0,
                        lag_s: None,
                        saturation_n: None,
                    }
                }),
            ));
        }
        for d in [0.0, 3e-4, 2e-3] {
            cells.push(def(
                &format!("accelerometer {d:.0e} (m/s^2)/sqrt(Hz)"),
                false,
                &both,
                Box::new(move |s| s.sensors.accel_noise_density = d),
            ));
        }
        for period in [500u64, 2000] {
            cells.push(def(
                &format!("ECU and bus period {period} us"),
                false,
                &both,
                // The d1 prediction horizon is 0.75 of a period (it compensates the
                // zero-order hold), so it follows the period; the gains do not change.
                Box::new(move |s| {
                    s.ecu.controller.d1_lead_s *= period as f64 / s.cycle_us as f64;
                    s.cycle_us = period;
                }),
            ));
        }
    }
    cells
}

fn scale_suspension(s: &mut RunSpec, f: f64) {
    s.params.k_sl_n_per_m *= f;
    s.params.k_snl_n_per_m3 *= f;
    s.params.b_sl_n_s_per_m *= f;
    s.params.b_snl_n_s2_per_m2 *= f;
}

/// Run the grid (all cores), returning one row per (cell, actuator), with the ECU configured
/// as `ecu` (the car preset's gains; `car-production` for the production observer).
pub fn run_sweep(
    full: bool,
    accel_noise: f64,
    seed: u64,
    ecu: &ecu::config::EcuConfig,
) -> Result<Vec<Cell>> {
    let defs = grid(full);
    let mut jobs = Vec::new();
    for (i, d) in defs.iter().enumerate() {
        for a in &d.actuators {
            jobs.push((i, *a));
        }
    }
    parallel_map(&jobs, |(i, act)| {
        let d = &defs[*i];
        let make = |controller| -> Result<RunSpec> {
            let case = Case {
                label: "",
                controller,
                actuator: *act,
            };
            let mut s = case_spec(&case, d.road, PathChoice::Stack, seed)?;
            s.ecu = *ecu;
            s.sensors.accel_noise_density = accel_noise;
            (d.modify)(&mut s);
            Ok(s)
        };
        let passive = closed_loop::run(&make(ControllerChoice::Passive)?, false, None)?;
        let active = closed_loop::run(&make(ControllerChoice::LdoSmc)?, false, None)?;
        Ok(Cell {
            name: d.name.clone(),
            actuator: match act {
                ActuatorArg::DeadZone => "dead-zone",
                ActuatorArg::Hysteresis => "hysteresis",
                ActuatorArg::Both => "both",
                ActuatorArg::Ideal => "ideal",
            },
            acceptance: d.acceptance,
            passive_rms: passive.metrics.rms_accel_mps2,
            active_rms: active.metrics.rms_accel_mps2,
            cut_pct: 100.0 * (1.0 - active.metrics.rms_accel_mps2 / passive.metrics.rms_accel_mps2),
            max_abs_rsd: active.extras.max_abs_rsd,
            peak_rtf: active.metrics.peak_rtf,
            final_mode: active.ecu.map(|e| e.final_mode).unwrap_or("-"),
            safety_alarms: active.ecu.map_or(0, |e| e.safety_alarms),
            monitor_peaks: active.ecu.map(|e| e.monitor_peaks).unwrap_or_default(),
        })
    })
}

/// The sweep as a text table.
pub fn render(cells: &[Cell]) -> String {
    let mut s = format!(
        "{:<40}{:>12}{:>12}{:>12}{:>9}{:>9}{:>9}{:>8}  {}\n",
        "cell (controller parameters unchanged)",
        "actuator",
        "passive RMS",
        "LDO RMS",
        "cut %",
        "max|RSD|",
        "peak RTF",
        "alarms",
        "acceptance"
    );
    for c in cells {
        let verdict = if !c.acceptance {
            "-".to_string()
        } else if c.cut_pct >= ACCEPTANCE_CUT_PCT {
            format!(">= {ACCEPTANCE_CUT_PCT} %: pass")
        } else {
            format!(">= {ACCEPTANCE_CUT_PCT} %: FAIL")
        };
        s.push_str(&format!(
            "{:<40}{:>12}{:>12.4}{:>12.5}{:>9.1}{:>9.3}{:>9.3}{:>8}  {}\n",
            c.name,
            c.actuator,
            c.passive_rms,
            c.active_rms,
            c.cut_pct,
            c.max_abs_rsd,
            c.peak_rtf,
            c.safety_alarms,
            verdict
        ));
    }
    s.push_str(&render_monitor_margins(cells));
    s
}

/// The false alarms over the grid and how close its clean runs came to each plausibility
/// threshold (the car preset's; cells with other sensors run the same monitor).
pub fn render_monitor_margins(cells: &[Cell]) -> String {
    let alarms: u32 = cells.iter().map(|c| c.safety_alarms).sum();
    let max = |f: fn(&ecu::monitor::Peaks) -> f64| {
        cells
            .iter()
            .map(|c| f(&c.monitor_peaks))
            .fold(0.0, f64::max)
    };
    let m = ecu::config::EcuConfig::car().monitor;
    format!(
        "safety monitor over {} LDO-SMC runs: {alarms} false alarms; largest values seen vs the \
         car thresholds: averaged innovation (NIS) {:.1} / {}, position rate {:.3} / {} m/s, \
         accel step {:.2} / {} m/s^2, identical accel run {:.0} / {} frames, saturation {:.0} / {} ms\n",
        cells.len(),
        max(|p| p.nis_position.max(p.nis_accel)),
        m.innovation_threshold,
        max(|p| p.position_rate_mps),
        m.max_position_rate_mps,
        max(|p| p.accel_step_mps2),
        m.max_accel_step_mps2,
        max(|p| f64::from(p.frozen_frames)),
        m.frozen_frames,
        max(|p| p.saturated_us as f64 * 1e-3),
        m.saturation_max_ms,
    )
}
