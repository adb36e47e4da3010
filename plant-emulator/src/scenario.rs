//! Scenario files (TOML, `scenarios/*.toml`): parameters, road, actuator, sensors, duration,
//! seed and timing. Unknown keys are errors; every value is validated when the file is loaded
//! (the road is built, the simulation is built), so nothing runs half-configured. Errors name
//! the file, the key, the value and what is allowed.
//!
//! ```toml
//! description = "road 1, dead-zone actuator"
//! duration_s = 15.0
//! seed = 1
//! [params]
//! preset = "car"            # car | car-as-printed | rig; any field below overrides it
//! # b_t_n_s_per_m = 145.0
//! [road]
//! name = "bump-dip"         # bump-dip | paper-road-2 | iso-a..iso-h | rig-3 | sine | csv:FILE
//! [actuator]
//! model = "dead-zone"       # ideal | dead-zone | hysteresis | dead-zone-hysteresis
//! [sensors]                 # optional; defaults: 5e5 counts/m, 1e-3 (m/s^2)/sqrt(Hz), 500 Hz, 1e-4
//! [timing]                  # optional
//! mode = "lockstep"         # lockstep | realtime
//! ```

use crate::actuator::{Actuator, ActuatorConfig};
use crate::node::{PlantNode, PlantNodeConfig};
use crate::params::{DamperForm, LiftOff, ParamsError, QuarterCarParams};
use crate::road::{IsoParams, RoadError, RoadSpec, SineSweep};
use crate::sensors::SensorConfig;
use crate::sim::{QuarterCarSim, SimError};
use can_protocol::{AppMessage as _, Command, SensorSample};
use config_check::{Checker, Range};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// A scenario that cannot be used.
#[derive(Debug, Error)]
pub enum ScenarioError {
    /// The file could not be read.
    #[error("scenario {file}: {source}")]
    Io {
        /// File.
        file: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// TOML syntax, unknown key or wrong type (the message names the key and line).
    #[error("scenario {file}: {message}")]
    Parse {
        /// File.
        file: PathBuf,
        /// The TOML error.
        message: String,
    },
    /// A value is not allowed (names file, key, value and what is allowed).
    #[error("scenario {0}")]
    Invalid(#[from] config_check::Invalid),
}

/// Timing mode of the node's shell.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum TimingMode {
    /// Deterministic: wait for the command answering sensor frame k before advancing.
    #[default]
    Lockstep,
    /// Monotonic clock, absolute 1 ms deadlines.
    Realtime,
}

/// `[timing]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TimingSection {
    /// Shell timing mode.
    #[serde(default)]
    pub mode: TimingMode,
    /// Bus period \[us\]; default SprungSensors' `GenMsgCycleTime`.
    #[serde(default = "d_cycle")]
    pub cycle_us: u64,
    /// RK4 sub-steps per bus period.
    #[serde(default = "d_sub")]
    pub substeps: u32,
    /// Command watchdog \[ms\]; default ActuatorCommand's `E2ETimeoutMs`.
    #[serde(default = "d_cmd_timeout")]
    pub cmd_timeout_ms: u64,
    /// Lockstep: how long to wait for the answering command before advancing anyway \[ms\].
    #[serde(default = "d_lockstep_timeout")]
    pub lockstep_timeout_ms: u64,
}

fn d_cycle() -> u64 {
    SensorSample::SPEC.cycle_time_us()
}
fn d_sub() -> u32 {
    crate::sim::DEFAULT_SUBSTEPS
}
fn d_cmd_timeout() -> u64 {
    Command::SPEC.timeout_ms.into()
}
fn d_lockstep_timeout() -> u64 {
    100
}

impl Default for TimingSection {
    fn default() -> Self {
        Self {
            mode: TimingMode::default(),
            cycle_us: d_cycle(),
            substeps: d_sub(),
            cmd_timeout_ms: d_cmd_timeout(),
            lockstep_timeout_ms: d_lockstep_timeout(),
        }
    }
}

/// `[params]`: a preset plus optional overrides of every field.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParamsSection {
    /// `car`, `car-as-printed` or `rig`.
    pub preset: String,
    /// Override m_s \[kg\].
    pub m_s_kg: Option<f64>,
    /// Override m_us \[kg\].
    pub m_us_kg: Option<f64>,
    /// Override k_sl \[N/m\].
    pub k_sl_n_per_m: Option<f64>,
    /// Override k_snl \[N/m^3\].
    pub k_snl_n_per_m3: Option<f64>,
    /// Override b_sl \[N s/m\].
    pub b_sl_n_s_per_m: Option<f64>,
    /// Override b_snl \[N s^2/m^2\].
    pub b_snl_n_s2_per_m2: Option<f64>,
    /// Override k_t \[N/m\].
    pub k_t_n_per_m: Option<f64>,
    /// Override b_t \[N s/m\].
    pub b_t_n_s_per_m: Option<f64>,
    /// Override x_r \[m\].
    pub x_r_m: Option<f64>,
    /// Override g \[m/s^2\].
    pub g_mps2: Option<f64>,
    /// Damper form of eq (6).
    pub damper_form: Option<DamperForm>,
    /// Lift-off handling of eq (10).
    pub lift_off: Option<LiftOff>,
}

/// `[road]`: a named road plus the overrides that apply to its kind.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoadSection {
    /// `bump-dip`, `paper-road-2`, `iso-a`..`iso-h`, `rig-3`, `sine`, `csv:FILE` (relative to
    /// the scenario file).
    pub name: String,
    /// bump-dip / rig-3: scale of the whole profile.
    pub scale: Option<f64>,
    /// Random roads: seed (default: the scenario seed).
    pub seed: Option<u64>,
    /// Random roads: intensity divisor (1 = standard ISO).
    pub intensity_divisor: Option<f64>,
    /// Random roads: Phi0 \[m^3\].
    pub phi0_m3: Option<f64>,
    /// Random roads: V \[m/s\].
    pub speed_mps: Option<f64>,
    /// Random roads: delta \[rad/m\].
    pub delta_per_m: Option<f64>,
    /// Random roads: knot spacing \[s\].
    pub knot_dt_s: Option<f64>,
    /// Sine: amplitude \[m\].
    pub amplitude_m: Option<f64>,
    /// Sine: start frequency \[Hz\].
    pub f0_hz: Option<f64>,
    /// Sine: end frequency \[Hz\].
    pub f1_hz: Option<f64>,
    /// Sine: sweep duration \[s\].
    pub sweep_s: Option<f64>,
}

/// The file as written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioFile {
    /// Free text.
    #[serde(default)]
    pub description: String,
    /// Run length \[s\].
    pub duration_s: f64,
    /// Seed of every random part (road, sensors) unless overridden.
    #[serde(default)]
    pub seed: u64,
    /// Physical parameters.
    pub params: ParamsSection,
    /// Road.
    pub road: RoadSection,
    /// Actuator model.
    pub actuator: ActuatorConfig,
    /// Sensors (`seed` = 0 means: use the scenario seed).
    #[serde(default)]
    pub sensors: SensorConfig,
    /// Timing.
    #[serde(default)]
    pub timing: TimingSection,
}

/// A loaded, fully validated scenario.
#[derive(Debug, Clone)]
pub struct Scenario {
    /// Where it came from.
    pub file: PathBuf,
    /// The file's content.
    pub raw: ScenarioFile,
    /// Resolved parameters.
    pub params: QuarterCarParams,
    /// Built actuator.
    pub actuator: Actuator,
    /// Resolved road.
    pub road: RoadSpec,
    /// Resolved sensors.
    pub sensors: SensorConfig,
    /// Node configuration.
    pub node: PlantNodeConfig,
}

impl Scenario {
    /// Load and validate a scenario file.
    pub fn load(path: &Path) -> Result<Self, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Io {
            file: path.to_path_buf(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Parse and validate TOML text; `path` names the file in errors and anchors `csv:` roads.
    pub fn parse(text: &str, path: &Path) -> Result<Self, ScenarioError> {
        let file = path.to_path_buf();
        let raw: ScenarioFile = toml::from_str(text).map_err(|e| ScenarioError::Parse {
            file: file.clone(),
            message: e.to_string().trim_end().to_string(),
        })?;
        let origin = file.display().to_string();
        let c = Checker::new(&origin);
        let invalid = |key: &str, value: String, allowed: &str| c.invalid(key, value, allowed);
        c.f64("duration_s", raw.duration_s, Range::open_closed(0.0, 1e6))?;
        // params
        let ps = &raw.params;
        let mut p = QuarterCarParams::preset(&ps.preset).map_err(|_| {
            invalid(
                "params.preset",
                format!("\"{}\"", ps.preset),
                "one of \"car\", \"car-as-printed\", \"rig\"",
            )
        })?;
        let set = |dst: &mut f64, v: Option<f64>| {
            if let Some(v) = v {
                *dst = v;
            }
        };
        set(&mut p.m_s_kg, ps.m_s_kg);
        set(&mut p.m_us_kg, ps.m_us_kg);
        set(&mut p.k_sl_n_per_m, ps.k_sl_n_per_m);
        set(&mut p.k_snl_n_per_m3, ps.k_snl_n_per_m3);
        set(&mut p.b_sl_n_s_per_m, ps.b_sl_n_s_per_m);
        set(&mut p.b_snl_n_s2_per_m2, ps.b_snl_n_s2_per_m2);
        set(&mut p.k_t_n_per_m, ps.k_t_n_per_m);
        set(&mut p.b_t_n_s_per_m, ps.b_t_n_s_per_m);
        set(&mut p.x_r_m, ps.x_r_m);
        set(&mut p.g_mps2, ps.g_mps2);
        if let Some(d) = ps.damper_form {
            p.damper_form = d;
        }
        if let Some(l) = ps.lift_off {
            p.lift_off = l;
        }
        p.validate().map_err(|e| match e {
            ParamsError::Invalid {
                name,
                value,
                allowed,
            } => invalid(&format!("params.{name}"), value.to_string(), allowed),
            ParamsError::UnknownPreset(n) => {
                invalid("params.preset", n, "car, car-as-printed, rig")
            }
        })?;
        // actuator
        let actuator = raw.actuator.build_in(&c.section("actuator"))?;
        // road
        let road = resolve_road(&raw.road, raw.seed)
            .map_err(|(key, value, allowed)| invalid(&format!("road.{key}"), value, &allowed))?;
        let base = path.parent().map(Path::to_path_buf);
        let road = match road {
            RoadSpec::Csv { path: p } if p.is_relative() => RoadSpec::Csv {
                path: base.clone().unwrap_or_default().join(p),
            },
            other => other,
        };
        road.build(None).map_err(|e| match e {
            RoadError::Invalid {
                name,
                value,
                allowed,
            } => invalid(&format!("road.{name}"), value.to_string(), allowed),
            other => invalid(
                "road.name",
                format!("\"{}\"", raw.road.name),
                &other.to_string(),
            ),
        })?;
        // sensors
        let mut sensors = raw.sensors;
        if sensors.seed == 0 {
            sensors.seed = raw.seed.wrapping_add(1);
        }
        sensors.validate().map_err(|e| {
            invalid(
                &format!("sensors.{}", e.name),
                e.value.to_string(),
                e.allowed,
            )
        })?;
        // The wheel sensors have no frame in the DBC: a scenario that fits them would send
        // nothing of them.
        if sensors.wheel_accel.is_some() || sensors.ride_height.is_some() {
            let key = if sensors.wheel_accel.is_some() {
                "sensors.wheel_accel"
            } else {
                "sensors.ride_height"
            };
            return Err(invalid(
                key,
                "a table".to_string(),
                "absent: the DBC has no frame for the wheel sensors (the `sensors` study only)",
            )
            .into());
        }
        // timing
        let t = &raw.timing;
        let tc = c.section("timing");
        tc.int("cycle_us", t.cycle_us, Range::closed(100, 100_000))?;
        tc.int("substeps", t.substeps, Range::closed(1, 1000))?;
        tc.int("cmd_timeout_ms", t.cmd_timeout_ms, Range::closed(1, 10_000))?;
        tc.int(
            "lockstep_timeout_ms",
            t.lockstep_timeout_ms,
            Range::closed(1, 60_000),
        )?;
        let node = PlantNodeConfig {
            cycle_us: t.cycle_us,
            cmd_timeout_us: t.cmd_timeout_ms * 1000,
            ..PlantNodeConfig::default()
        };
        let sc = Self {
            file: file.clone(),
            raw: raw.clone(),
            params: p,
            actuator,
            road,
            sensors,
            node,
        };
        sc.build_sim()
            .map_err(|e| invalid("timing", format!("{:?}", raw.timing), &e.to_string()))?;
        Ok(sc)
    }

    /// Bus period \[s\].
    pub fn cycle_s(&self) -> f64 {
        self.raw.timing.cycle_us as f64 * 1e-6
    }

    /// Number of bus cycles in the run.
    pub fn cycles(&self) -> u64 {
        (self.raw.duration_s / self.cycle_s()).round() as u64
    }

    /// A fresh simulation at t = 0.
    pub fn build_sim(&self) -> Result<QuarterCarSim, SimError> {
        let road = self
            .road
            .build(None)
            .map_err(|e| SimError::Step(e.to_string()))?;
        QuarterCarSim::new(
            self.params,
            self.actuator,
            road,
            self.sensors,
            self.cycle_s() / self.raw.timing.substeps as f64,
        )
    }

    /// A fresh plant node at t = 0.
    pub fn build_node(&self) -> Result<PlantNode, SimError> {
        Ok(PlantNode::new(self.build_sim()?, self.node))
    }
}

type KeyErr = (String, String, String);

fn resolve_road(r: &RoadSection, seed: u64) -> Result<RoadSpec, KeyErr> {
    let seed = r.seed.unwrap_or(seed);
    let spec = RoadSpec::from_name(&r.name, seed).map_err(|_| {
        (
            "name".to_string(),
            format!("\"{}\"", r.name),
            "one of bump-dip, paper-road-2, iso-a .. iso-h, rig-3, sine, csv:FILE".to_string(),
        )
    })?;
    let given: Vec<(&str, bool)> = vec![
        ("scale", r.scale.is_some()),
        ("seed", r.seed.is_some()),
        ("intensity_divisor", r.intensity_divisor.is_some()),
        ("phi0_m3", r.phi0_m3.is_some()),
        ("speed_mps", r.speed_mps.is_some()),
        ("delta_per_m", r.delta_per_m.is_some()),
        ("knot_dt_s", r.knot_dt_s.is_some()),
        ("amplitude_m", r.amplitude_m.is_some()),
        ("f0_hz", r.f0_hz.is_some()),
        ("f1_hz", r.f1_hz.is_some()),
        ("sweep_s", r.sweep_s.is_some()),
    ];
    let allowed: &[&str] = match &spec {
        RoadSpec::BumpDip { .. } => &["scale"],
        RoadSpec::Iso(_) => &[
            "seed",
            "intensity_divisor",
            "phi0_m3",
            "speed_mps",
            "delta_per_m",
            "knot_dt_s",
        ],
        RoadSpec::Sine(_) => &["amplitude_m", "f0_hz", "f1_hz", "sweep_s"],
        RoadSpec::Csv { .. } => &[],
    };
    for (key, present) in given {
        if present && !allowed.contains(&key) {
            return Err((
                key.to_string(),
                "(set)".to_string(),
                format!(
                    "not applicable to road \"{}\"; its keys are: {}",
                    r.name,
                    if allowed.is_empty() {
                        "none".to_string()
                    } else {
                        allowed.join(", ")
                    }
                ),
            ));
        }
    }
    Ok(match spec {
        RoadSpec::BumpDip { scale } => RoadSpec::BumpDip {
            scale: r.scale.unwrap_or(scale),
        },
        RoadSpec::Iso(p) => RoadSpec::Iso(IsoParams {
            intensity_divisor: r.intensity_divisor.unwrap_or(p.intensity_divisor),
            phi0_m3: r.phi0_m3.unwrap_or(p.phi0_m3),
            speed_mps: r.speed_mps.unwrap_or(p.speed_mps),
            delta_per_m: r.delta_per_m.unwrap_or(p.delta_per_m),
            knot_dt_s: r.knot_dt_s.unwrap_or(p.knot_dt_s),
            seed,
        }),
        RoadSpec::Sine(s) => RoadSpec::Sine(SineSweep {
            amplitude_m: r.amplitude_m.unwrap_or(s.amplitude_m),
            f0_hz: r.f0_hz.unwrap_or(s.f0_hz),
            f1_hz: r.f1_hz.unwrap_or(s.f1_hz),
            sweep_s: r.sweep_s.unwrap_or(s.sweep_s),
        }),
        csv => csv,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
duration_s = 2.0
seed = 3
[params]
preset = "car"
[road]
name = "bump-dip"
[actuator]
model = "dead-zone"
"#;

    fn err(text: &str) -> String {
        Scenario::parse(text, Path::new("scenarios/t.toml"))
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn good_scenario_loads() {
        let s = Scenario::parse(GOOD, Path::new("t.toml")).unwrap();
        assert_eq!(s.cycles(), 2000);
        assert_eq!(s.params, QuarterCarParams::car());
        assert_eq!(s.sensors.seed, 4);
    }

    #[test]
    fn unknown_key_is_named_with_file() {
        let e = err(&GOOD.replace("seed = 3", "seed = 3\nsede = 4"));
        assert!(e.contains("scenarios/t.toml") && e.contains("sede"), "{e}");
        let e = err(&GOOD.replace("model = \"dead-zone\"", "model = \"dead-zone\"\nslope = 2"));
        assert!(e.contains("slope"), "{e}");
    }

    #[test]
    fn bad_values_name_key_value_and_allowed() {
        let e = err(&GOOD.replace("preset = \"car\"", "preset = \"truck\""));
        assert!(
            e.contains("params.preset") && e.contains("truck") && e.contains("car-as-printed"),
            "{e}"
        );
        let e = err(&GOOD.replace("name = \"bump-dip\"", "name = \"gravel\""));
        assert!(e.contains("road.name") && e.contains("gravel"), "{e}");
        let e = err(&GOOD.replace("preset = \"car\"", "preset = \"car\"\nm_s_kg = -3"));
        assert!(e.contains("params.m_s_kg") && e.contains("-3"), "{e}");
        let e = err(&GOOD.replace("model = \"dead-zone\"", "model = \"dead-zone\"\nb_l = 1.0"));
        assert!(e.contains("actuator.b_l") && e.contains("< 0"), "{e}");
        let e = err(&GOOD.replace("name = \"bump-dip\"", "name = \"bump-dip\"\nphi0_m3 = 1e-6"));
        assert!(e.contains("road.phi0_m3") && e.contains("scale"), "{e}");
        let e = err(&GOOD.replace("duration_s = 2.0", "duration_s = -1.0"));
        assert!(e.contains("duration_s"), "{e}");
        let e = err(&format!("{GOOD}[timing]\nsubsteps = 0\n"));
        assert!(e.contains("timing.substeps"), "{e}");
        let e = err(&format!("{GOOD}[sensors]\naccel_antialias_hz = -5.0\n"));
        assert!(e.contains("sensors.accel_antialias_hz"), "{e}");
        let e = err(&GOOD.replace("name = \"bump-dip\"", "name = \"csv:missing.csv\""));
        assert!(e.contains("road.name") && e.contains("missing.csv"), "{e}");
    }

    #[test]
    fn shipped_scenarios_load() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios");
        let mut n = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let p = entry.unwrap().path();
            if p.extension().and_then(|e| e.to_str()) == Some("toml") {
                Scenario::load(&p).unwrap_or_else(|e| panic!("{e}"));
                n += 1;
            }
        }
        assert!(n >= 5, "only {n} scenarios in {}", dir.display());
    }

    #[test]
    fn a_scenario_cannot_fit_the_wheel_sensors_the_dbc_cannot_carry() {
        let text = r#"
description = "x"
duration_s = 1.0
[params]
preset = "car"
[road]
name = "bump-dip"
[actuator]
model = "ideal"
[sensors.wheel_accel]
noise_density = 1e-3
quantum_mps2 = 1e-3
"#;
        let e = Scenario::parse(text, Path::new("wheel.toml"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("sensors.wheel_accel") && e.contains("no frame"),
            "{e}"
        );
    }
}
