//! ECU configuration (TOML), validated once at load: every bad value is reported with its file,
//! key, value and allowed range ([`config_check`]); unknown keys are errors; LDO-SMC gains are
//! checked for discrete-time stability at the configured period ([`crate::stability`]).
//!
//! - [`schema`]: the serde types of every table;
//! - [`presets`]: the shipped files `ecu/config/*.toml`, embedded; a file's omitted keys take
//!   the car preset's values;
//! - [`validate`]: the range and stability checks;
//! - [`translate`]: the validated configuration turned into each part's settings (core,
//!   controller, supervisor).

pub mod presets;
pub mod schema;
pub mod translate;
pub mod validate;

pub use schema::{
    ActuatorCompensationConfig, CompensationKind, ControllerConfig, ControllerKind, EcuConfig,
    EstimatorConfig, EstimatorKind, LimitsConfig, MonitorToml, ObserverKind, RealtimeConfig,
    ReceiveWait, SupervisorToml,
};

use std::path::Path;
use thiserror::Error;

/// A configuration that cannot be used.
#[derive(Debug, Error)]
pub enum ConfigError {
    /// File unreadable.
    #[error("cannot read config file {path}: {source}")]
    Io {
        /// File.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// TOML syntax, wrong type or unknown key (the message names it).
    #[error("{path}: {message}")]
    Parse {
        /// File.
        path: String,
        /// toml's message (names the key).
        message: String,
    },
    /// A value outside its allowed range (names file, key, value and range).
    #[error(transparent)]
    Invalid(#[from] config_check::Invalid),
    /// Gains unstable at the configured period.
    #[error(
        "{origin}: LDO-SMC gains unstable at period {period_us} us: w = {w} 1/s gives a discrete \
         closed-loop spectral radius of {radius:.3} (must be < 1){why}; {suggestion}"
    )]
    Unstable {
        /// File (or preset) the configuration came from.
        origin: String,
        /// Period.
        period_us: u64,
        /// Observer gain.
        w: f64,
        /// Worst spectral radius.
        radius: f64,
        /// Explanation.
        why: String,
        /// What would be stable.
        suggestion: String,
    },
    /// Unknown preset name.
    #[error("unknown preset `{0}` (allowed: {names})", names = presets::names())]
    UnknownPreset(String),
}

impl EcuConfig {
    /// Parses TOML text (`origin` names it in errors; omitted keys take the car preset's
    /// values) and validates.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let cfg = presets::parse(text, origin)?;
        cfg.validate_as(origin)?;
        Ok(cfg)
    }

    /// Reads, parses and validates a file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }
}
