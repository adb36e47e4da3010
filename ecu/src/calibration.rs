//! On-line calibration: the configuration keys that may change while the ECU runs, and how a
//! running node takes a new validated configuration ([`crate::node::EcuNode::retune`]).
//!
//! A calibration tool (XCP, `dbc/calibration.toml`) names configuration keys; each must be in
//! [`TUNABLE`]. The tool's side sets the key in a copy of the running configuration and runs
//! the full validator (range and discrete-time stability); only an accepted configuration
//! reaches the control thread, which applies the tunable fields between two cycles. Every
//! other field of the configuration it carries is ignored there (it equals the running one).

use crate::config::EcuConfig;

/// A configuration key that may change on line.
#[derive(Debug, Clone, Copy)]
pub struct Tunable {
    /// `section.key`, as in the TOML file.
    pub key: &'static str,
    /// Its value in `cfg`.
    pub get: fn(&EcuConfig) -> f64,
    /// Sets it in `cfg` (integers must be integral and in range; nothing else is checked here:
    /// the validator does).
    pub set: fn(&mut EcuConfig, f64) -> Result<(), String>,
}

fn as_u32(v: f64) -> Result<u32, String> {
    if v.fract() == 0.0 && (0.0..=f64::from(u32::MAX)).contains(&v) {
        Ok(v as u32)
    } else {
        Err(format!("{v}: an integer 0..={}", u32::MAX))
    }
}

fn as_u64(v: f64) -> Result<u64, String> {
    if v.fract() == 0.0 && (0.0..=9.0e15).contains(&v) {
        Ok(v as u64)
    } else {
        Err(format!("{v}: a non-negative integer"))
    }
}

/// Every key the running node can take ([`crate::node::EcuNode::retune`] applies exactly these).
pub const TUNABLE: &[Tunable] = &[
    Tunable {
        key: "controller.S",
        get: |c| c.controller.s,
        set: |c, v| {
            c.controller.s = v;
            Ok(())
        },
    },
    Tunable {
        key: "controller.k1",
        get: |c| c.controller.k1,
        set: |c, v| {
            c.controller.k1 = v;
            Ok(())
        },
    },
    Tunable {
        key: "controller.w",
        get: |c| c.controller.w,
        set: |c, v| {
            c.controller.w = v;
            Ok(())
        },
    },
    Tunable {
        key: "limits.v_max",
        get: |c| c.limits.v_max,
        set: |c, v| {
            c.limits.v_max = v;
            Ok(())
        },
    },
    Tunable {
        key: "limits.rate_max_per_s",
        get: |c| c.limits.rate_max_per_s,
        set: |c, v| {
            c.limits.rate_max_per_s = v;
            Ok(())
        },
    },
    Tunable {
        key: "supervisor.max_hold_cycles",
        get: |c| f64::from(c.supervisor.max_hold_cycles),
        set: |c, v| {
            c.supervisor.max_hold_cycles = as_u32(v)?;
            Ok(())
        },
    },
    Tunable {
        key: "supervisor.max_frame_age_us",
        get: |c| c.supervisor.max_frame_age_us as f64,
        set: |c, v| {
            c.supervisor.max_frame_age_us = as_u64(v)?;
            Ok(())
        },
    },
    Tunable {
        key: "supervisor.deadline_slack_us",
        get: |c| c.supervisor.deadline_slack_us as f64,
        set: |c, v| {
            c.supervisor.deadline_slack_us = as_u64(v)?;
            Ok(())
        },
    },
    Tunable {
        key: "monitor.innovation_threshold",
        get: |c| c.monitor.innovation_threshold,
        set: |c, v| {
            c.monitor.innovation_threshold = v;
            Ok(())
        },
    },
];

/// The tunable key `key`.
pub fn tunable(key: &str) -> Option<&'static Tunable> {
    TUNABLE.iter().find(|t| t.key == key)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_tunable_key_round_trips_through_the_configuration() {
        for t in TUNABLE {
            let mut c = EcuConfig::car();
            let v = (t.get)(&c) + 1.0;
            (t.set)(&mut c, v).unwrap();
            assert_eq!((t.get)(&c), v, "{}", t.key);
        }
    }

    #[test]
    fn an_integer_key_refuses_a_fraction() {
        let mut c = EcuConfig::car();
        let e = (tunable("supervisor.max_hold_cycles").unwrap().set)(&mut c, 2.5).unwrap_err();
        assert!(e.contains("integer"), "{e}");
        assert_eq!(
            c.supervisor.max_hold_cycles,
            EcuConfig::car().supervisor.max_hold_cycles
        );
    }
}
