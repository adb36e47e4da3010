//! Quarter-car parameters (Table 1, Table 4) and their presets.
//!
//! Table 1 carries two misprints that the `car` preset fixes:
//! the rattle-space limit `x_r` (0.015 m printed, 0.15 m reproduces the RSD values) and the
//! tyre damping `b_t` (14500 N s/m printed, about 145 N s/m reproduces the passive rows).

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Standard gravity used throughout \[m/s^2\].
pub const G_MPS2: f64 = 9.81;

/// Form of the quadratic damper term of eq (6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum DamperForm {
    /// `b_snl (x2 - x4)^2` exactly as printed in eq (6) (not sign-preserving; fits the paper's
    /// numbers slightly better, paper-notes).
    #[default]
    Printed,
    /// `b_snl (x2 - x4) |x2 - x4|`: a sign-preserving (dissipative) quadratic damper.
    SignPreserving,
}

/// How eq (10) (tyre lift-off) is applied.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum LiftOff {
    /// Physical: the tyre cannot pull the wheel down. When the dynamic tyre force
    /// `k_t (x3 - z_r) + b_t (x4 - dz_r)` reaches the static load `(m_s + m_us) g` (the lift-off
    /// condition of eq (10)), the total contact force is zero, i.e. the dynamic force (about the
    /// static equilibrium) is held at `(m_s + m_us) g`.
    #[default]
    Physical,
    /// Eq (10) literally: the dynamic tyre force is set to 0 when lifted, which leaves the full
    /// static load on a wheel in the air (non-physical; can run away, paper-notes).
    AsPrinted,
}

/// Physical parameters of the quarter car, eqs (1)-(10), SI units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QuarterCarParams {
    /// Sprung mass m_s \[kg\].
    pub m_s_kg: f64,
    /// Unsprung mass m_us \[kg\].
    pub m_us_kg: f64,
    /// Linear spring coefficient k_sl of eq (5) \[N/m\].
    pub k_sl_n_per_m: f64,
    /// Cubic spring coefficient k_snl of eq (5) \[N/m^3\].
    pub k_snl_n_per_m3: f64,
    /// Linear damper coefficient b_sl of eq (6) \[N s/m\].
    pub b_sl_n_s_per_m: f64,
    /// Quadratic damper coefficient b_snl of eq (6) \[N s^2/m^2\].
    pub b_snl_n_s2_per_m2: f64,
    /// Tyre stiffness k_t of eq (8) \[N/m\].
    pub k_t_n_per_m: f64,
    /// Tyre damping b_t of eq (9) \[N s/m\].
    pub b_t_n_s_per_m: f64,
    /// Rattle-space limit x_r of eq (16) \[m\].
    pub x_r_m: f64,
    /// Gravity g of eqs (10), (17) \[m/s^2\].
    pub g_mps2: f64,
    /// Form of the damper's quadratic term, eq (6).
    #[serde(default)]
    pub damper_form: DamperForm,
    /// Tyre lift-off handling, eq (10).
    #[serde(default)]
    pub lift_off: LiftOff,
}

/// A parameter set that cannot be simulated.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ParamsError {
    /// A parameter is non-finite or outside its physical range.
    #[error("parameter `{name}` = {value} is invalid: {allowed}")]
    Invalid {
        /// Parameter name (as in the scenario file).
        name: &'static str,
        /// The offending value.
        value: f64,
        /// What is allowed.
        allowed: &'static str,
    },
    /// A preset name is unknown.
    #[error("unknown parameter preset `{0}`: allowed are car, car-as-printed, rig")]
    UnknownPreset(String),
}

impl QuarterCarParams {
    /// Table 1 with the paper-fit values of paper-notes: x_r = 0.15 m, b_t = 145 N s/m.
    pub fn car() -> Self {
        Self {
            x_r_m: 0.15,
            b_t_n_s_per_m: 145.0,
            ..Self::car_as_printed()
        }
    }

    /// Table 1 exactly as printed (x_r = 0.015 m, b_t = 14500 N s/m).
    pub fn car_as_printed() -> Self {
        Self {
            m_s_kg: 390.0,
            m_us_kg: 59.0,
            k_sl_n_per_m: 14500.0,
            k_snl_n_per_m3: 160000.0,
            b_sl_n_s_per_m: 1385.0,
            b_snl_n_s2_per_m2: 524.0,
            k_t_n_per_m: 190000.0,
            b_t_n_s_per_m: 14500.0,
            x_r_m: 0.015,
            g_mps2: G_MPS2,
            damper_form: DamperForm::Printed,
            lift_off: LiftOff::Physical,
        }
    }

    /// Table 4, the laboratory rig: linear spring and damper, eqs (47)-(52). Table 4's
    /// `b_us` = 5 N s/m is the tyre damping b_t of eq (52).
    pub fn rig() -> Self {
        Self {
            m_s_kg: 2.5,
            m_us_kg: 1.0,
            k_sl_n_per_m: 980.0,
            k_snl_n_per_m3: 0.0,
            b_sl_n_s_per_m: 7.5,
            b_snl_n_s2_per_m2: 0.0,
            k_t_n_per_m: 2500.0,
            b_t_n_s_per_m: 5.0,
            x_r_m: 0.038,
            g_mps2: G_MPS2,
            damper_form: DamperForm::Printed,
            lift_off: LiftOff::Physical,
        }
    }

    /// Look a preset up by its CLI / scenario name (`car`, `car-as-printed`, `rig`).
    pub fn preset(name: &str) -> Result<Self, ParamsError> {
        match name {
            "car" => Ok(Self::car()),
            "car-as-printed" | "car_as_printed" => Ok(Self::car_as_printed()),
            "rig" => Ok(Self::rig()),
            other => Err(ParamsError::UnknownPreset(other.to_string())),
        }
    }

    /// Static tyre load (m_s + m_us) g \[N\], the denominator of eq (17).
    pub fn static_tyre_load_n(&self) -> f64 {
        (self.m_s_kg + self.m_us_kg) * self.g_mps2
    }

    /// Check every parameter once, at construction (masses, stiffnesses, x_r > 0; the rest >= 0).
    pub fn validate(&self) -> Result<(), ParamsError> {
        let positive: [(&'static str, f64); 5] = [
            ("m_s_kg", self.m_s_kg),
            ("m_us_kg", self.m_us_kg),
            ("k_t_n_per_m", self.k_t_n_per_m),
            ("x_r_m", self.x_r_m),
            ("g_mps2", self.g_mps2),
        ];
        for (name, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(ParamsError::Invalid {
                    name,
                    value,
                    allowed: "a finite number > 0",
                });
            }
        }
        let non_negative: [(&'static str, f64); 5] = [
            ("k_sl_n_per_m", self.k_sl_n_per_m),
            ("k_snl_n_per_m3", self.k_snl_n_per_m3),
            ("b_sl_n_s_per_m", self.b_sl_n_s_per_m),
            ("b_snl_n_s2_per_m2", self.b_snl_n_s2_per_m2),
            ("b_t_n_s_per_m", self.b_t_n_s_per_m),
        ];
        for (name, value) in non_negative {
            if !(value.is_finite() && value >= 0.0) {
                return Err(ParamsError::Invalid {
                    name,
                    value,
                    allowed: "a finite number >= 0",
                });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_validate_and_differ_where_documented() {
        for p in [
            QuarterCarParams::car(),
            QuarterCarParams::car_as_printed(),
            QuarterCarParams::rig(),
        ] {
            p.validate().unwrap();
        }
        let c = QuarterCarParams::car();
        let a = QuarterCarParams::car_as_printed();
        assert_eq!(c.x_r_m, 0.15);
        assert_eq!(a.x_r_m, 0.015);
        assert_eq!(c.b_t_n_s_per_m, 145.0);
        assert_eq!(a.b_t_n_s_per_m, 14500.0);
        assert_eq!(QuarterCarParams::rig().b_t_n_s_per_m, 5.0);
        assert!(QuarterCarParams::preset("nope").is_err());
    }

    #[test]
    fn validation_rejects_bad_values() {
        let mut p = QuarterCarParams::car();
        p.m_s_kg = f64::NAN;
        assert!(p.validate().is_err());
        let mut p = QuarterCarParams::car();
        p.b_t_n_s_per_m = -1.0;
        assert!(matches!(
            p.validate(),
            Err(ParamsError::Invalid {
                name: "b_t_n_s_per_m",
                ..
            })
        ));
    }
}
