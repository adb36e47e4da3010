//! From command-line arguments (and an optional scenario file) to a validated [`RunSpec`].
use anyhow::{anyhow, Context, Result};
use ecu::config::EcuConfig;
use ecu::controller::LdoSmcParams;
use plant_emulator::node::PlantNodeConfig;
use plant_emulator::prelude::*;
use plant_emulator::scenario::Scenario;

use crate::cli::{ActuatorArg, ControllerArg, ParamsArg, PathArg, RoadArg, RunArgs};
use crate::closed_loop::{ControllerChoice, PathChoice, RunSpec};

pub use plant_emulator::passive::PAPER_RECORD_S;

/// The CLI name of a road.
pub fn road_name(r: &RoadArg) -> String {
    match r {
        RoadArg::BumpDip => "bump-dip".into(),
        RoadArg::PaperRoad2 => "paper-road-2".into(),
        RoadArg::Iso(c) => format!("iso-{c}"),
        RoadArg::Rig3 => "rig-3".into(),
        RoadArg::Sine => "sine".into(),
        RoadArg::Csv(p) => format!("csv:{}", p.display()),
    }
}

/// The actuator model of a CLI choice, with Table 1's coefficients.
pub fn actuator_config(a: ActuatorArg) -> ActuatorConfig {
    match a {
        ActuatorArg::Ideal => ActuatorConfig::ideal(1.8),
        ActuatorArg::DeadZone => ActuatorConfig::paper_dead_zone(),
        ActuatorArg::Hysteresis => ActuatorConfig::paper_hysteresis(),
        ActuatorArg::Both => ActuatorConfig::DeadZoneHysteresis {
            m: 1.8,
            b_l: -3.0,
            b_r: 2.0,
            mu2: 1.0,
            gamma: 2.0,
            alpha: 1.0,
            n: 1.0,
            lag_s: None,
            saturation_n: None,
        },
    }
}

/// A parameter preset: the plant, the ECU's configuration (stack path) and the paper's law
/// (ideal path).
pub struct Preset {
    /// Plant parameters.
    pub params: QuarterCarParams,
    /// ECU configuration.
    pub ecu: EcuConfig,
    /// The paper's LDO-SMC parameters for the continuous-time path.
    pub ideal_law: LdoSmcParams,
    /// Preset name.
    pub name: &'static str,
}

/// The presets of `--params`.
pub fn preset(p: ParamsArg) -> Preset {
    match p {
        ParamsArg::Car => Preset {
            params: QuarterCarParams::car(),
            ecu: EcuConfig::car(),
            ideal_law: LdoSmcParams::car(),
            name: "car",
        },
        ParamsArg::CarAsPrinted => Preset {
            params: QuarterCarParams::car_as_printed(),
            ecu: EcuConfig::car_as_printed(),
            ideal_law: LdoSmcParams::car_as_printed(),
            name: "car-as-printed",
        },
        ParamsArg::Rig => Preset {
            params: QuarterCarParams::rig(),
            ecu: EcuConfig::rig(),
            ideal_law: LdoSmcParams::rig(),
            name: "rig",
        },
    }
}

/// RK4 sub-steps per 1 ms cycle: the converged default, more when a stiff continuous-time
/// observer (w as printed, 315,000 1/s) needs h w <= 1 on the ideal path.
fn substeps_for(path: PathChoice, law: &LdoSmcParams) -> u32 {
    let base = DEFAULT_SUBSTEPS;
    if path == PathChoice::Ideal {
        let need = (law.w * 1e-3).ceil();
        if need.is_finite() && need > f64::from(base) {
            return need.min(4000.0) as u32;
        }
    }
    base
}

/// Build the run from the arguments. `explicit` tells which flags the user typed (they win
/// over the scenario file).
pub fn spec_from_args(a: &RunArgs) -> Result<RunSpec> {
    let Preset {
        params,
        ecu,
        ideal_law,
        name: params_name,
    } = preset(a.params);
    let mut params = params;
    let mut ecu = match &a.ecu_preset {
        Some(name) => {
            EcuConfig::validated_preset(name).map_err(|e| anyhow!("--ecu-preset: {e}"))?
        }
        None => ecu,
    };
    if let Some(d) = a.ecu_accel_noise {
        if !(d.is_finite() && d > 0.0) {
            return Err(anyhow!(
                "--ecu-accel-noise {d}: must be a finite density > 0 in (m/s^2)/sqrt(Hz)"
            ));
        }
        ecu.estimator.accel_noise_density = d;
    }
    let controller = match a.controller {
        ControllerArg::LdoSmc => ControllerChoice::LdoSmc,
        ControllerArg::Passive => ControllerChoice::Passive,
        ControllerArg::Skyhook => ControllerChoice::Skyhook,
    };
    let path = match a.path {
        PathArg::Stack => PathChoice::Stack,
        PathArg::Ideal => PathChoice::Ideal,
    };
    if !(a.accel_noise.is_finite() && a.accel_noise >= 0.0) {
        return Err(anyhow!(
            "--accel-noise {}: must be a finite density >= 0 in (m/s^2)/sqrt(Hz)",
            a.accel_noise
        ));
    }
    let mut road_arg = a.road.clone();
    if a.params == ParamsArg::Rig && road_arg == RoadArg::BumpDip {
        road_arg = RoadArg::Rig3; // the rig's road is road 3
    }
    let mut road_label = road_name(&road_arg);
    let mut road =
        RoadSpec::from_name(&road_label, a.seed).map_err(|e| anyhow!("road {road_label}: {e}"))?;
    let mut actuator = actuator_config(a.actuator);
    let mut sensors = SensorConfig {
        accel_noise_density: a.accel_noise,
        seed: a.seed,
        ..SensorConfig::default()
    };
    let mut duration_s = a.duration.unwrap_or(PAPER_RECORD_S);
    let mut plant_node = PlantNodeConfig::default();
    let mut scenario_substeps = None;
    if let Some(file) = &a.scenario {
        let sc = Scenario::load(file).map_err(|e| anyhow!("{e}"))?;
        params = sc.params;
        road = sc.road.clone();
        road_label = sc.raw.road.name.clone();
        actuator = sc.raw.actuator;
        sensors = sc.sensors;
        plant_node = sc.node;
        scenario_substeps = Some(sc.raw.timing.substeps);
        if a.duration.is_none() {
            duration_s = sc.raw.duration_s;
        }
    }
    // Validate everything once, here, so a run never starts half-configured.
    actuator.build().map_err(|e| anyhow!("actuator: {e}"))?;
    road.build(None)
        .map_err(|e| anyhow!("road {road_label}: {e}"))?;
    sensors.validate().map_err(|e| anyhow!("sensors: {e}"))?;
    params.validate().map_err(|e| anyhow!("params: {e}"))?;
    let substeps = substeps_for(path, &ideal_law).max(scenario_substeps.unwrap_or(0));
    Ok::<_, anyhow::Error>(RunSpec {
        road_name: road_label,
        road,
        actuator,
        params,
        params_name: params_name.to_string(),
        sensors,
        controller,
        ecu,
        ideal_law,
        path,
        duration_s,
        substeps,
        cycle_us: crate::closed_loop::CYCLE_US,
        plant_node,
        seed: a.seed,
    })
    .context("building the run")
}
