//! Bench safety logic (pure, virtual time `now_us`).
//!
//! Rules, each reported in the PlantStatus frame:
//! - no valid actuator command for `command_timeout_ms` (default: the DBC's ActuatorCommand
//!   `E2ETimeoutMs`) -> motor off
//!   (`FlagCmdTimeout`, state CMD_TIMEOUT); it re-enables on the next valid command;
//! - suspension travel `|x1 - x3|` at or beyond `travel_m` -> motor off (`FlagTravelLimit`)
//!   until the deflection is back below `travel_rearm_fraction * travel_m`;
//! - e-stop input -> motor off, latched (`FlagEStop`, state ESTOP) until [`Safety::reset_estop`]
//!   is called with the input released;
//! - motor current (measured, or modelled where the bench has no sensor) above `current_a`
//!   -> motor off for `trip_hold_ms` (`FlagCurrentLimit`). The drive mapping never demands more
//!   than the current or voltage limit (it clamps, and the node reports the clamp as
//!   `FlagActuatorSaturated`), so a trip means the motor drew current it was not asked for;
//! - CAN bus-off -> motor off (`FlagBusOff` with `FlagCmdTimeout`, state CMD_TIMEOUT) until
//!   the controller restarts and a valid command arrives after the restart;
//! - stop (SIGTERM) -> motor off for good (state STOPPED).

use crate::calibration::LimitCalibration;

/// The plant node's state (the DBC's PlantState values).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RigState {
    /// No valid command seen yet.
    Init,
    /// Commands arrive; the motor may be driven.
    Running,
    /// Commands stopped arriving: motor off.
    CmdTimeout,
    /// E-stop active or latched: motor off.
    EStop,
    /// Internal fault: motor off.
    Fault,
    /// Stopped (SIGTERM): motor off.
    Stopped,
}

/// Safety flags of one evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SafetyFlags {
    /// No valid command within the timeout.
    pub cmd_timeout: bool,
    /// Travel limit reached (motor off).
    pub travel_limit: bool,
    /// E-stop active or latched.
    pub estop: bool,
    /// Current trip active (motor off).
    pub current_limit: bool,
    /// CAN controller bus-off (motor off).
    pub bus_off: bool,
}

/// Inputs of one evaluation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetyInputs {
    /// Virtual time [us].
    pub now_us: u64,
    /// E-stop input active.
    pub estop_input: bool,
    /// Suspension deflection x1 - x3 [m].
    pub deflection_m: f64,
    /// Motor current, measured or modelled [A].
    pub motor_current_a: f64,
}

/// Result of one evaluation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetyVerdict {
    /// The motor may be driven this cycle.
    pub motor_enabled: bool,
    /// Flags for the status frame.
    pub flags: SafetyFlags,
    /// State for the status frame.
    pub state: RigState,
}

/// The safety state machine.
#[derive(Debug, Clone)]
pub struct Safety {
    timeout_us: u64,
    travel_m: f64,
    rearm_m: f64,
    current_a: f64,
    trip_hold_us: u64,
    start_us: Option<u64>,
    last_valid_cmd_us: Option<u64>,
    estop_latched: bool,
    travel_tripped: bool,
    current_trip_until_us: Option<u64>,
    stopped: bool,
    fault: bool,
    bus_off: bool,
    awaiting_command: bool,
}

impl Safety {
    /// From validated limits.
    pub fn new(limits: &LimitCalibration) -> Safety {
        Safety {
            timeout_us: u64::from(limits.command_timeout_ms) * 1000,
            travel_m: limits.travel_m,
            rearm_m: limits.travel_m * limits.travel_rearm_fraction,
            current_a: limits.current_a,
            trip_hold_us: u64::from(limits.trip_hold_ms) * 1000,
            start_us: None,
            last_valid_cmd_us: None,
            estop_latched: false,
            travel_tripped: false,
            current_trip_until_us: None,
            stopped: false,
            fault: false,
            bus_off: false,
            awaiting_command: false,
        }
    }

    /// The CAN controller went bus-off: motor off until [`Safety::on_bus_restart`].
    pub fn on_bus_off(&mut self, _now_us: u64) {
        self.bus_off = true;
    }

    /// The controller restarted at `now_us`: commands taken before it no longer count, so the
    /// motor stays off (CMD_TIMEOUT) until a valid command after the restart.
    pub fn on_bus_restart(&mut self, _now_us: u64) {
        self.bus_off = false;
        self.awaiting_command = true;
    }

    /// A valid (E2E-checked) actuator command arrived at `now_us`.
    pub fn on_valid_command(&mut self, now_us: u64) {
        self.last_valid_cmd_us = Some(now_us);
        if !self.bus_off {
            self.awaiting_command = false;
        }
    }

    /// Clears the e-stop latch if the input is released; returns whether it is cleared.
    pub fn reset_estop(&mut self, estop_input: bool) -> bool {
        if !estop_input {
            self.estop_latched = false;
        }
        !self.estop_latched
    }

    /// Motor off for good (SIGTERM).
    pub fn stop(&mut self) {
        self.stopped = true;
    }

    /// Latches an internal fault (a bench I/O error): motor off until restart.
    pub fn fault(&mut self) {
        self.fault = true;
    }

    /// Whether [`Safety::stop`] was called.
    pub fn is_stopped(&self) -> bool {
        self.stopped
    }

    /// Evaluates every rule.
    pub fn evaluate(&mut self, inp: &SafetyInputs) -> SafetyVerdict {
        let now = inp.now_us;
        let start = *self.start_us.get_or_insert(now);
        let since = self.last_valid_cmd_us.unwrap_or(start);
        let cmd_timeout =
            self.bus_off || self.awaiting_command || now.saturating_sub(since) > self.timeout_us;

        if inp.estop_input {
            self.estop_latched = true;
        }
        let defl = if inp.deflection_m.is_finite() {
            inp.deflection_m.abs()
        } else {
            f64::INFINITY
        };
        if defl >= self.travel_m {
            self.travel_tripped = true;
        } else if defl < self.rearm_m {
            self.travel_tripped = false;
        }
        let current = inp.motor_current_a;
        if !current.is_finite() || current.abs() > self.current_a {
            self.current_trip_until_us = Some(now + self.trip_hold_us);
        }
        let current_trip = matches!(self.current_trip_until_us, Some(t) if now < t);
        if !current_trip {
            self.current_trip_until_us = None;
        }

        let flags = SafetyFlags {
            cmd_timeout,
            travel_limit: self.travel_tripped,
            estop: self.estop_latched,
            current_limit: current_trip,
            bus_off: self.bus_off,
        };
        let state = if self.stopped {
            RigState::Stopped
        } else if self.fault {
            RigState::Fault
        } else if self.estop_latched {
            RigState::EStop
        } else if self.last_valid_cmd_us.is_none() {
            if cmd_timeout {
                RigState::CmdTimeout
            } else {
                RigState::Init
            }
        } else if cmd_timeout {
            RigState::CmdTimeout
        } else {
            RigState::Running
        };
        let motor_enabled = state == RigState::Running && !self.travel_tripped && !current_trip;
        SafetyVerdict {
            motor_enabled,
            flags,
            state,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::calibration::Calibration;

    fn safety() -> Safety {
        Safety::new(&Calibration::sim_default().limits)
    }
    fn inp(now_us: u64) -> SafetyInputs {
        SafetyInputs {
            now_us,
            estop_input: false,
            deflection_m: 0.0,
            motor_current_a: 0.0,
        }
    }

    #[test]
    fn init_until_first_command_then_running() {
        let mut s = safety();
        let v = s.evaluate(&inp(0));
        assert_eq!(v.state, RigState::Init);
        assert!(!v.motor_enabled);
        s.on_valid_command(1000);
        let v = s.evaluate(&inp(1000));
        assert_eq!(v.state, RigState::Running);
        assert!(v.motor_enabled && v.flags == SafetyFlags::default());
    }

    #[test]
    fn command_timeout_after_10_ms_and_recovery() {
        let mut s = safety();
        s.on_valid_command(0);
        assert!(s.evaluate(&inp(10_000)).motor_enabled); // exactly 10 ms: still ok
        let v = s.evaluate(&inp(10_001));
        assert!(!v.motor_enabled && v.flags.cmd_timeout);
        assert_eq!(v.state, RigState::CmdTimeout);
        s.on_valid_command(12_000);
        let v = s.evaluate(&inp(12_000));
        assert!(v.motor_enabled && !v.flags.cmd_timeout);
        // Never a command at all: timeout after 10 ms from start too.
        let mut s = safety();
        s.evaluate(&inp(5_000));
        let v = s.evaluate(&inp(15_001));
        assert_eq!(v.state, RigState::CmdTimeout);
        assert!(v.flags.cmd_timeout && !v.motor_enabled);
    }

    #[test]
    fn bus_off_is_motor_off_until_restart_and_a_later_command() {
        let mut s = safety();
        s.on_valid_command(0);
        assert!(s.evaluate(&inp(1000)).motor_enabled);
        s.on_bus_off(1500);
        for t in [2000, 3000] {
            s.on_valid_command(t); // vcan still delivers: not enough while bus-off
            let v = s.evaluate(&inp(t));
            assert!(!v.motor_enabled && v.flags.bus_off && v.flags.cmd_timeout);
            assert_eq!(v.state, RigState::CmdTimeout);
        }
        s.on_bus_restart(3500);
        let v = s.evaluate(&inp(3600));
        assert!(
            !v.motor_enabled && !v.flags.bus_off,
            "no command since the restart"
        );
        assert_eq!(v.state, RigState::CmdTimeout);
        s.on_valid_command(4000);
        let v = s.evaluate(&inp(4000));
        assert!(v.motor_enabled && v.state == RigState::Running);
    }

    #[test]
    fn travel_limit_with_rearm_band() {
        let mut s = safety();
        s.on_valid_command(0);
        let mut i = inp(1000);
        i.deflection_m = -0.035;
        let v = s.evaluate(&i);
        assert!(!v.motor_enabled && v.flags.travel_limit);
        i.deflection_m = 0.030; // inside the limit but above the 0.8 * 0.035 = 0.028 re-arm
        assert!(!s.evaluate(&i).motor_enabled);
        i.deflection_m = 0.027;
        let v = s.evaluate(&i);
        assert!(v.motor_enabled && !v.flags.travel_limit);
        i.deflection_m = f64::NAN;
        assert!(!s.evaluate(&i).motor_enabled);
    }

    #[test]
    fn estop_latches_until_reset_with_input_released() {
        let mut s = safety();
        s.on_valid_command(0);
        let mut i = inp(1000);
        i.estop_input = true;
        let v = s.evaluate(&i);
        assert_eq!(v.state, RigState::EStop);
        assert!(!v.motor_enabled && v.flags.estop);
        assert!(
            !s.reset_estop(true),
            "reset refused while the input is active"
        );
        i.estop_input = false;
        s.on_valid_command(2000);
        i.now_us = 2000;
        let v = s.evaluate(&i);
        assert!(!v.motor_enabled && v.flags.estop, "latched after release");
        assert!(s.reset_estop(false));
        let v = s.evaluate(&i);
        assert!(v.motor_enabled && !v.flags.estop);
    }

    #[test]
    fn current_trip_holds_then_rearms() {
        let mut s = safety();
        s.on_valid_command(0);
        let mut i = inp(0);
        i.motor_current_a = 5.1;
        assert!(!s.evaluate(&i).motor_enabled);
        i.motor_current_a = 0.0;
        for t in [1_000, 50_000, 99_999] {
            s.on_valid_command(t);
            i.now_us = t;
            let v = s.evaluate(&i);
            assert!(!v.motor_enabled && v.flags.current_limit, "{t}");
        }
        s.on_valid_command(100_000);
        i.now_us = 100_000;
        let v = s.evaluate(&i);
        assert!(v.motor_enabled && !v.flags.current_limit);
    }

    #[test]
    fn stop_is_final() {
        let mut s = safety();
        s.on_valid_command(0);
        s.stop();
        s.on_valid_command(1000);
        let v = s.evaluate(&inp(1000));
        assert_eq!(v.state, RigState::Stopped);
        assert!(!v.motor_enabled);
    }
}
