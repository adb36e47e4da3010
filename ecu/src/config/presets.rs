//! The shipped configuration files are the presets: `ecu/config/*.toml`, embedded. Any file,
//! preset or not, is read over the car preset, so a key it leaves out takes `car.toml`'s value.

use super::{ConfigError, EcuConfig};

/// A shipped configuration: name, file (the origin in errors) and text.
#[derive(Debug, Clone, Copy)]
pub struct Preset {
    /// Preset name.
    pub name: &'static str,
    /// File in the repository.
    pub file: &'static str,
    /// The file's text.
    pub text: &'static str,
}

/// The base of every file: the car preset.
const CAR: Preset = Preset {
    name: "car",
    file: "ecu/config/car.toml",
    text: include_str!("../../config/car.toml"),
};

/// Every preset.
pub const PRESETS: [Preset; 4] = [
    CAR,
    Preset {
        name: "car-production",
        file: "ecu/config/car-production.toml",
        text: include_str!("../../config/car-production.toml"),
    },
    Preset {
        name: "car-as-printed",
        file: "ecu/config/car-as-printed.toml",
        text: include_str!("../../config/car-as-printed.toml"),
    },
    Preset {
        name: "rig",
        file: "ecu/config/rig.toml",
        text: include_str!("../../config/rig.toml"),
    },
];

/// The preset names, comma separated.
pub fn names() -> String {
    PRESETS.map(|p| p.name).join(", ")
}

/// The preset called `name`.
pub fn find(name: &str) -> Result<&'static Preset, ConfigError> {
    PRESETS
        .iter()
        .find(|p| p.name == name)
        .ok_or_else(|| ConfigError::UnknownPreset(name.to_string()))
}

fn table(text: &str, origin: &str) -> Result<toml::Table, ConfigError> {
    text.parse::<toml::Table>().map_err(|e| ConfigError::Parse {
        path: origin.to_string(),
        message: e.to_string().trim_end().to_string(),
    })
}

/// `over`'s keys replace `base`'s; tables present in both are merged key by key.
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (key, value) in over {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

/// Parses `text` over the car preset (not validated); `origin` names it in errors.
pub fn parse(text: &str, origin: &str) -> Result<EcuConfig, ConfigError> {
    let mut base = table(CAR.text, CAR.file)?;
    merge(&mut base, table(text, origin)?);
    // Without the text, toml names the table of a bad key on a second line ("in `controller`").
    toml::Value::Table(base)
        .try_into()
        .map_err(|e| ConfigError::Parse {
            path: origin.to_string(),
            message: e.to_string().trim_end().replace('\n', " "),
        })
}

impl EcuConfig {
    /// A preset by name (`car`, `car-production`, `car-as-printed`, `rig`), not validated.
    pub fn preset(name: &str) -> Result<Self, ConfigError> {
        let p = find(name)?;
        parse(p.text, p.file)
    }

    /// A preset by name, validated (its file named in errors).
    pub fn validated_preset(name: &str) -> Result<Self, ConfigError> {
        let p = find(name)?;
        EcuConfig::from_toml_str(p.text, p.file)
    }

    fn shipped(name: &str) -> Self {
        Self::preset(name).expect("the shipped presets parse (tested in config::presets)")
    }

    /// The car preset, `ecu/config/car.toml` (paper's Section 5 gains, this ECU's observer
    /// design).
    pub fn car() -> Self {
        Self::shipped("car")
    }

    /// The car preset with the production observer (severity schedule on),
    /// `ecu/config/car-production.toml`.
    pub fn car_production() -> Self {
        Self::shipped("car-production")
    }

    /// Section 5 with w literally as printed and the paper's observer,
    /// `ecu/config/car-as-printed.toml`: refused by [`EcuConfig::validate`] at 1 ms.
    pub fn car_as_printed() -> Self {
        Self::shipped("car-as-printed")
    }

    /// The Section 6 rig preset, `ecu/config/rig.toml`.
    pub fn rig() -> Self {
        Self::shipped("rig")
    }

    /// The same configuration with `[actuator_compensation] kind` set to `kind`. The table's
    /// parameters are kept; without a table, switching on uses the rig preset's dead-zone
    /// ([`super::ActuatorCompensationConfig::rig_dead_zone`]).
    pub fn with_compensation_kind(mut self, kind: super::CompensationKind) -> Self {
        use super::{ActuatorCompensationConfig, CompensationKind};
        self.actuator_compensation = match (self.actuator_compensation, kind) {
            (None, CompensationKind::None) => None,
            (None, k) => Some(ActuatorCompensationConfig {
                kind: k,
                ..ActuatorCompensationConfig::rig_dead_zone()
            }),
            (Some(a), k) => Some(ActuatorCompensationConfig { kind: k, ..a }),
        };
        self
    }
}

impl super::ActuatorCompensationConfig {
    /// The rig preset's `[actuator_compensation]` (Section 6's emulated dead-zone) with
    /// `kind = "dead-zone-inverse"`.
    pub fn rig_dead_zone() -> Self {
        let table = EcuConfig::rig()
            .actuator_compensation
            .expect("rig.toml has an [actuator_compensation] table (tested)");
        Self {
            kind: super::CompensationKind::DeadZoneInverse,
            ..table
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{ActuatorCompensationConfig, CompensationKind, ObserverKind};

    #[test]
    fn every_preset_parses_and_all_but_as_printed_validate() {
        for p in PRESETS {
            let cfg = EcuConfig::preset(p.name).unwrap();
            let checked = EcuConfig::validated_preset(p.name);
            if p.name == "car-as-printed" {
                assert!(checked.is_err(), "{}", p.name);
            } else {
                assert_eq!(checked.unwrap(), cfg, "{}", p.name);
            }
        }
    }

    #[test]
    fn car_as_printed_is_refused_at_1_ms_with_the_reason() {
        let cfg = EcuConfig::car_as_printed();
        assert_eq!((cfg.period_us, cfg.controller.w), (1000, 315_000.0));
        assert_eq!(cfg.controller.observer, ObserverKind::Paper);
        let e = EcuConfig::validated_preset("car-as-printed").unwrap_err();
        let msg = e.to_string();
        assert!(matches!(e, ConfigError::Unstable { .. }), "{msg}");
        assert!(msg.starts_with("ecu/config/car-as-printed.toml: "), "{msg}");
        assert!(
            msg.contains("315000") && msg.contains("stable for w <="),
            "{msg}"
        );
        assert!(msg.contains("wT < 2"), "{msg}");
    }

    #[test]
    fn omitted_keys_take_the_car_presets_values() {
        let car = EcuConfig::car();
        let c = parse("[controller]\nk1 = 10.0\n", "t.toml").unwrap();
        assert_eq!(c.controller.k1, 10.0);
        assert_eq!(c.controller.w, car.controller.w);
        assert_eq!(c.estimator, car.estimator);
        assert_eq!(parse("", "empty.toml").unwrap(), car);
    }

    #[test]
    fn bus_timing_defaults_to_the_dbc() {
        use can_protocol::{AppMessage as _, SensorSample};
        let car = EcuConfig::car();
        assert_eq!(car.period_us, SensorSample::SPEC.cycle_time_us());
        assert_eq!(car.supervisor.t_safe_us, SensorSample::SPEC.timeout_us());
        assert_eq!((car.period_us, car.supervisor.t_safe_us), (1000, 5000));
    }

    #[test]
    fn unknown_preset_lists_the_names() {
        let e = EcuConfig::preset("truck").unwrap_err().to_string();
        assert!(
            e.contains("truck") && e.contains("car, car-production, car-as-printed, rig"),
            "{e}"
        );
    }

    #[test]
    fn rig_preset_ships_its_dead_zone_switched_off() {
        let rig = EcuConfig::rig();
        assert!(rig.compensation().is_none());
        assert!(EcuConfig::car().actuator_compensation.is_none());
        let on = ActuatorCompensationConfig::rig_dead_zone();
        assert_eq!(on.kind, CompensationKind::DeadZoneInverse);
        assert_eq!(
            Some(ActuatorCompensationConfig {
                kind: CompensationKind::None,
                ..on
            }),
            rig.actuator_compensation
        );
    }
}
