//! One calibration authority for every tool: XCP (`xcp_shell`) and UDS (`diagnostics`) both
//! change the running configuration through it, so each sees the other's changes, and each
//! change runs the same validator.
//!
//! It holds the running configuration and the requesting end of the control thread's link
//! ([`ControlRemote`]). Shared as `Arc<Mutex<_>>` between the XCP and the diagnostic threads
//! (both ordinary threads); the control thread never takes the lock: it sees only the
//! wait-free rings.

use std::sync::{Arc, Mutex};

use tracing::{info, warn};
use xcp::WritableWhile;

use crate::calibration::{tunable, Tunable};
use crate::config::EcuConfig;
use crate::node::EcuNode;
use crate::rt::{ControlRemote, ControlRequest};
use crate::self_test::SelfTestParams;

/// Why a change was not made.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum AuthorityError {
    /// The value or the configuration it makes is invalid (names the key and why).
    #[error("{0}")]
    Invalid(String),
    /// Allowed only in another supervisor state (a SAFE-only value, a reset outside INIT or
    /// SAFE, a self-test outside SAFE or with force applied).
    #[error("not in this supervisor state")]
    WrongState,
    /// The control loop did not answer in time.
    #[error("the control loop did not answer")]
    NotAnswered,
}

/// The authority (see the module docs).
#[derive(Debug)]
pub struct CalibrationAuthority {
    running: EcuConfig,
    /// Per tunable key, when it may change (from `dbc/calibration.toml`; a key it does not
    /// list may change only in SAFE).
    rules: Vec<(&'static str, WritableWhile)>,
    remote: ControlRemote,
    /// Incremented with every applied change (a tool's view of the values is stale when its
    /// generation is older).
    generation: u64,
}

/// The shared handle.
pub type SharedAuthority = Arc<Mutex<CalibrationAuthority>>;

/// The tunable key and the rule of each of `desc`'s characteristics, in order (an error names
/// a characteristic whose key cannot change on line).
pub fn characteristic_tunables(
    desc: &xcp::Description,
) -> Result<Vec<(&'static Tunable, WritableWhile)>, String> {
    desc.characteristics
        .iter()
        .map(|c| {
            tunable(&c.key).map(|t| (t, c.writable)).ok_or_else(|| {
                format!(
                    "dbc/calibration.toml: characteristic `{}`: key `{}` cannot change on line",
                    c.name, c.key
                )
            })
        })
        .collect()
}

impl CalibrationAuthority {
    /// Starting from `running`, with the rules of `desc`'s characteristics (an error names a
    /// characteristic whose key cannot change on line).
    pub fn new(
        running: EcuConfig,
        desc: &xcp::Description,
        remote: ControlRemote,
    ) -> Result<SharedAuthority, String> {
        let rules = characteristic_tunables(desc)?
            .into_iter()
            .map(|(t, w)| (t.key, w))
            .collect();
        Ok(Arc::new(Mutex::new(Self {
            running,
            rules,
            remote,
            generation: 0,
        })))
    }

    /// The running configuration.
    pub fn running(&self) -> &EcuConfig {
        &self.running
    }

    /// Changes applied since start.
    pub fn generation(&self) -> u64 {
        self.generation
    }

    /// Sets `changes` in a copy of the running configuration and validates it; with `apply`,
    /// sends it to the control thread and, once applied there, makes it the running one.
    /// `origin` names the tool in the log.
    pub fn set(
        &mut self,
        changes: &[(&'static Tunable, f64)],
        apply: bool,
        origin: &str,
    ) -> Result<(), AuthorityError> {
        let mut cfg = self.running;
        let mut needs_safe = false;
        for (t, v) in changes {
            (t.set)(&mut cfg, *v)
                .map_err(|e| AuthorityError::Invalid(format!("{}: {e}", t.key)))?;
            needs_safe |= self
                .rules
                .iter()
                .find(|(k, _)| *k == t.key)
                .is_none_or(|(_, w)| *w == WritableWhile::Safe);
        }
        if let Err(e) = cfg.validate_as(origin) {
            warn!(error = %e, "calibration refused by the validator");
            return Err(AuthorityError::Invalid(e.to_string()));
        }
        if !apply {
            return Ok(());
        }
        let ack = self
            .remote
            .request(ControlRequest::Retune { cfg, needs_safe })
            .map_err(|_| {
                warn!("calibration not answered by the control loop in time");
                AuthorityError::NotAnswered
            })?;
        if !ack.applied {
            warn!(
                origin,
                "calibration refused: a SAFE-only value while the supervisor is not SAFE"
            );
            return Err(AuthorityError::WrongState);
        }
        let changed: Vec<String> = changes
            .iter()
            .map(|(t, _)| format!("{} {} -> {}", t.key, (t.get)(&self.running), (t.get)(&cfg)))
            .collect();
        info!(origin, changes = %changed.join(", "), "calibration applied");
        self.running = cfg;
        self.generation += 1;
        Ok(())
    }

    /// 0x11 ECUReset: a fresh node from the running configuration replaces the control
    /// thread's (only in INIT or SAFE). The node is built and the old one freed here.
    pub fn reset(&mut self) -> Result<(), AuthorityError> {
        let fresh = Box::new(EcuNode::new(&self.running));
        let ack = self
            .remote
            .request(ControlRequest::Reset(fresh))
            .map_err(|_| AuthorityError::NotAnswered)?;
        drop(ack.node); // the replaced node (or the refused fresh one), freed in this thread
        if ack.applied {
            info!("ECU reset: the control loop re-initialised (INIT)");
            Ok(())
        } else {
            Err(AuthorityError::WrongState)
        }
    }

    /// Starts the actuator self-test in the control thread.
    pub fn start_self_test(&mut self, p: SelfTestParams) -> Result<(), AuthorityError> {
        let ack = self
            .remote
            .request(ControlRequest::SelfTestStart(p))
            .map_err(|_| AuthorityError::NotAnswered)?;
        ack.applied.then_some(()).ok_or(AuthorityError::WrongState)
    }

    /// Stops it; `Ok(false)`: none was running.
    pub fn stop_self_test(&mut self) -> Result<bool, AuthorityError> {
        let ack = self
            .remote
            .request(ControlRequest::SelfTestStop)
            .map_err(|_| AuthorityError::NotAnswered)?;
        Ok(ack.applied)
    }
}
