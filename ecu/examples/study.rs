//! Design study: the ECU core (estimator + LDO-SMC + limits) sampled at 1 kHz against
//! plant-emulator's physics and sensor model, without CAN frames (the frame quantisation is
//! the sensor model's: 2 um, 1e-4 m/s^2). Prints RMS acceleration and the cut against passive.
//!
//! `cargo run --release -p ecu --example study -- [key=value ...]`
//! keys: road (bump-dip|paper-road-2|iso-d...), act (dead-zone|hysteresis|ideal), est
//! (kalman|differentiator), obs (paper|measured-accel), w, qd, noise, aa (0 = none), dur,
//! seed, ms (sprung-mass factor), ks (spring/damper factor), dz (dead-zone width factor);
//! obs=ma2 (type-2: zeta, lead) and obs=im (internal model: hop, hz, qh, qc, rf = measurement
//! variance factor, lead; kn = density the filters assume); road iso-d-cal with speed=20|30
//! is the sweep's calibrated class D. The shipped car design is
//! `est=kin obs=im hop=56.7 hz=0.03 qh=200 qc=200 lead=0.00075 kn=1e-3`.
use ecu::controller::{LdoSmcParams, ObserverForm};
use ecu::core::{AnyController, AnyEstimator, EcuCore, Limits};
use ecu::estimator::{Differentiator, Kalman, KalmanModel, Measurement};
use plant_emulator::prelude::*;
use std::collections::HashMap;

fn main() {
    let args: HashMap<String, String> = std::env::args()
        .skip(1)
        .filter_map(|a| {
            a.split_once('=')
                .map(|(k, v)| (k.to_string(), v.to_string()))
        })
        .collect();
    let get = |k: &str, d: &str| args.get(k).cloned().unwrap_or_else(|| d.to_string());
    let f = |k: &str, d: f64| args.get(k).map_or(d, |v| v.parse().unwrap());
    let road = get("road", "bump-dip");
    let act = get("act", "dead-zone");
    let seed = f("seed", 1.0) as u64;
    let dur = f("dur", 15.0);
    let noise = f("noise", 1e-3);
    let aa = f("aa", 500.0);
    let dt = f("dt", 1e-3);
    let mut pp = QuarterCarParams::car();
    pp.m_s_kg *= f("ms", 1.0);
    pp.k_sl_n_per_m *= f("ks", 1.0);
    pp.k_snl_n_per_m3 *= f("ks", 1.0);
    pp.b_sl_n_s_per_m *= f("bs", 1.0);
    pp.b_snl_n_s2_per_m2 *= f("bs", 1.0);
    let dz = f("dz", 1.0);
    let actuator = match act.as_str() {
        "dead-zone" => ActuatorConfig::DeadZone {
            m: 1.8,
            b_l: -3.0 * dz,
            b_r: 2.0 * dz,
            lag_s: None,
            saturation_n: None,
        },
        "hysteresis" => ActuatorConfig::paper_hysteresis(),
        _ => ActuatorConfig::ideal(1.8),
    };
    let sensors = SensorConfig {
        accel_noise_density: noise,
        accel_antialias_hz: if aa > 0.0 { Some(aa) } else { None },
        seed: seed.wrapping_add(17),
        ..SensorConfig::default()
    };
    let mk = |sensors: SensorConfig| {
        QuarterCarSim::new(
            pp,
            actuator.build().unwrap(),
            road_spec(&road, seed, f("speed", 30.0))
                .build(None)
                .unwrap(),
            sensors,
            dt / DEFAULT_SUBSTEPS as f64,
        )
        .unwrap()
    };
    // passive reference
    let mut sim = mk(sensors);
    let n = (dur / dt).round() as usize;
    for _ in 0..n {
        sim.step(0.0, dt);
    }
    let passive = sim.metrics().row();

    let params = LdoSmcParams {
        w: f("w", 900.0),
        ..LdoSmcParams::car()
    };
    let form = match get("obs", "measured-accel").as_str() {
        "paper" => ObserverForm::Paper,
        "ma2" => ObserverForm::MeasuredAccel2,
        "im" => ObserverForm::InternalModel,
        _ => ObserverForm::MeasuredAccel,
    };
    let model = KalmanModel {
        accel_noise_density: f("kn", noise.max(1e-5)),
        accel_band_hz: f("kaa", aa),
        q_disturbance: f("qd", 1e3),
        q_velocity: f("qv", 1e-6),
        kinematic: f("kin", 1.0) > 0.5,
        ..KalmanModel::default()
    };
    let est = match get("est", "kalman").as_str() {
        "differentiator" => AnyEstimator::Differentiator(Differentiator::new(
            f("wc", 2.0 * std::f64::consts::PI * 100.0),
            dt,
        )),
        "kin" => AnyEstimator::Kinematic(ecu::estimator::KinematicKalman::new(&model, dt)),
        _ => AnyEstimator::Kalman(Box::new(Kalman::new(&params, &model, dt))),
    };
    let ctrl = AnyController::LdoSmc(
        ecu::controller::LdoSmc::new(params, form, dt)
            .with_observer_substeps(f("sub", 0.0) as u32)
            .with_lead(f("lead", 0.0))
            .with_damping(f("zeta", 1.0))
            .with_internal_model(ecu::controller::InternalModel {
                hop_rad_s: f("hop", 56.7),
                hop_damping: f("hz", 0.05),
                q_hop: f("qh", 1e4),
                q_drift: f("qc", 1e4),
                r: f("rf", 1.0)
                    * ecu::controller::InternalModel::accel_variance(
                        f("kn", noise.max(1e-5)),
                        aa,
                        1e-4,
                    ),
                schedule: None,
            }),
    );
    if get("est", "") == "ideal" {
        let law = ecu::controller::LdoSmcContinuous::new(params);
        let mut c = OneStateController {
            law: |t: f64, x: &State, p: f64| law.v_and_p_dot(t, x[0], x[1], p),
            z: law.p0(),
        };
        let mut sim = mk(SensorConfig::ideal());
        for _ in 0..n {
            sim.step_with_controller(&mut c, dt);
        }
        let row = sim.metrics().row();
        println!(
            "ideal continuous: rms {:.5} wrms {:.5} peak {:.4} rms_v {:.1}",
            row.rms_accel_mps2, row.wrms_accel_mps2, row.peak_accel_mps2, row.rms_v
        );
        return;
    }
    let exact = get("est", "") == "exact";
    let mut core = EcuCore::new(
        est,
        ctrl,
        Limits {
            v_max: 2000.0,
            rate_max: 1e7,
        },
        dt,
    );
    let mut sim = mk(sensors);
    let mut v = 0.0;
    let mut verr = 0.0;
    // delay (s): the command computed from a sample reaches the actuator this much later
    // (a free-running time-triggered loop: uniformly 0..T, 0.5 T on average).
    let delay = f("delay", 0.0);
    let mut v_cur = 0.0;
    for _ in 0..n {
        let out = if delay > 0.0 {
            sim.step(v_cur, delay);
            v_cur = v;
            sim.step(v_cur, dt - delay)
        } else {
            sim.step(v, dt)
        };
        let y = if exact {
            Measurement {
                position_m: out.state[0],
                accel_mps2: out.sprung_accel_mps2,
            }
        } else {
            Measurement {
                position_m: out.sensors.position_m,
                accel_mps2: out.sensors.accel_mps2,
            }
        };
        match core.step(&y, true) {
            Some(o) => {
                v = o.applied.v;
                verr += (o.estimate.x2 - out.state[1]).powi(2);
            }
            None => {
                println!("non-finite");
                return;
            }
        }
    }
    let row = sim.metrics().row();
    println!(
        "passive rms {:.4}  active rms {:.5} wrms {:.5} peak {:.4} | cut {:.2} % | rms_v {:.1} peak_v {:.1} rsd {:.3} rtf {:.3} | vel err rms {:.2e}",
        passive.rms_accel_mps2,
        row.rms_accel_mps2,
        row.wrms_accel_mps2,
        row.peak_accel_mps2,
        100.0 * (1.0 - row.rms_accel_mps2 / passive.rms_accel_mps2),
        row.rms_v,
        row.peak_v,
        row.peak_rsd,
        row.peak_rtf,
        (verr / n as f64).sqrt()
    );
}

/// `iso-d-cal` (or any `iso-X-cal`): the class calibrated like paper road 2 (intensity / 219)
/// at `speed` [m/s], as the root sweep's ISO cells; other names as `RoadSpec::from_name`.
fn road_spec(name: &str, seed: u64, speed: f64) -> RoadSpec {
    if let Some(c) = name
        .strip_prefix("iso-")
        .and_then(|r| r.strip_suffix("-cal"))
    {
        let mut p =
            plant_emulator::road::IsoParams::class(c.chars().next().unwrap(), seed).unwrap();
        p.speed_mps = speed;
        p.intensity_divisor = plant_emulator::road::PAPER_ROAD2_INTENSITY_DIVISOR;
        RoadSpec::Iso(p)
    } else {
        RoadSpec::from_name(name, seed).unwrap()
    }
}
