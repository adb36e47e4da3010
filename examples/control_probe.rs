//! Development probe (issue 16): LDO RMS against passive over a set of roads with ECU knobs
//! from the environment. `cargo run --release --example control_probe`
use plant_emulator::prelude::*;
use plant_emulator::road::{IsoParams, PAPER_ROAD2_INTENSITY_DIVISOR};
use suspension::cli::ActuatorArg;
use suspension::closed_loop::{self, ControllerChoice, PathChoice, RunSpec};
use suspension::tables::{case_spec, parallel_map, Case};

fn env(k: &str) -> Option<f64> {
    std::env::var(k).ok().and_then(|v| v.parse().ok())
}

fn main() -> anyhow::Result<()> {
    let roads: Vec<String> = std::env::var("ROADS")
        .unwrap_or("bump-dip paper-road-2 A10 A30 B10 C30 D10 D30".into())
        .split_whitespace()
        .map(String::from)
        .collect();
    let acts = [ActuatorArg::DeadZone, ActuatorArg::Hysteresis];
    let mut jobs = vec![];
    for r in &roads {
        for a in acts {
            jobs.push((r.clone(), a));
        }
    }
    let rows = parallel_map(&jobs, |(road, act)| {
        let make = |controller| -> anyhow::Result<RunSpec> {
            let case = Case {
                label: "",
                controller,
                actuator: *act,
            };
            let base = if road.len() <= 3 {
                "bump-dip"
            } else {
                road.as_str()
            };
            let mut s = case_spec(&case, base, PathChoice::Stack, 1)?;
            if road.len() <= 3 {
                let class = road.chars().next().unwrap();
                let v: f64 = road[1..].parse()?;
                let mut p = IsoParams::class(class, s.seed).unwrap();
                p.speed_mps = v;
                p.intensity_divisor = PAPER_ROAD2_INTENSITY_DIVISOR;
                s.road = RoadSpec::Iso(p);
            }
            if let Some(v) = env("NOISE") {
                s.sensors.accel_noise_density = v;
            }
            let c = &mut s.ecu.controller;
            if let Some(v) = env("QHOP") {
                c.observer_q_hop = v;
            }
            if let Some(v) = env("QDRIFT") {
                c.observer_q_drift = v;
            }
            if let Some(v) = env("LEAD") {
                c.d1_lead_s = v;
            }
            if let Some(v) = env("HOPZ") {
                c.observer_hop_damping = v;
            }
            if let Some(v) = env("SCHED") {
                c.observer_schedule = v > 0.0;
            }
            if let Some(v) = env("QMIN") {
                c.observer_q_min = v;
            }
            if let Some(v) = env("QMAX") {
                c.observer_q_max = v;
            }
            if let Some(v) = env("TAU") {
                c.observer_severity_s = v;
            }
            if let Ok(k) = std::env::var("EST") {
                s.ecu.estimator.kind = match k.as_str() {
                    "model" => ecu::config::EstimatorKind::ModelKalman,
                    "diff" => ecu::config::EstimatorKind::Differentiator,
                    _ => ecu::config::EstimatorKind::KinematicKalman,
                };
            }
            if let Ok(k) = std::env::var("OBS") {
                c.observer = match k.as_str() {
                    "paper" => ecu::config::ObserverKind::Paper,
                    "ma" => ecu::config::ObserverKind::MeasuredAccel,
                    "ma2" => ecu::config::ObserverKind::MeasuredAccel2,
                    _ => ecu::config::ObserverKind::InternalModel,
                };
            }
            if let Some(v) = env("QD") {
                s.ecu.estimator.q_disturbance = v;
            }
            if let Some(v) = env("W") {
                c.w = v;
            }
            if let Some(v) = env("K1") {
                c.k1 = v;
            }
            if let Some(v) = env("S") {
                c.s = v;
            }
            if let Some(v) = env("RNOISE") {
                s.ecu.estimator.accel_noise_density = v;
            }
            Ok(s)
        };
        let p = closed_loop::run(&make(ControllerChoice::Passive)?, false, None)?;
        let a = closed_loop::run(&make(ControllerChoice::LdoSmc)?, false, None)?;
        Ok((
            road.clone(),
            *act,
            p.metrics.rms_accel_mps2,
            a.metrics.rms_accel_mps2,
            a.metrics.wrms_accel_mps2,
            a.extras.max_abs_rsd,
            a.metrics.peak_rtf,
        ))
    })?;
    for (r, a, p, l, w, rsd, rtf) in rows {
        println!("{r:<14}{:>12?} passive {p:.5} ldo {l:.5} wrms {w:.5} cut {:6.1} % rsd {rsd:.3} rtf {rtf:.3}", a, 100.0 * (1.0 - l / p));
    }
    Ok(())
}
