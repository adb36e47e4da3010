//! Safety supervisor: a pure state machine driven by E2E verdicts and virtual time.
//!
//! ```text
//! INIT --N good frames--> ACTIVE --missed/invalid frame--> DEGRADED --good frame--> ACTIVE
//! ACTIVE/DEGRADED/INIT --no good sensor frame for T_safe--> SAFE --M consecutive good--> ACTIVE
//! any --non-finite output--> FAULT (latched until restart)
//! ACTIVE/DEGRADED/INIT/SAFE --CAN bus-off--> SAFE, held until the controller restarts; then
//!                                           M consecutive good frames --> ACTIVE
//! ```
//! In DEGRADED the last command is held for at most K missed cycles, then 0 is commanded.

use can_protocol::EcuMode;

/// Supervisor tuning (from [`crate::config`], validated there; T_safe defaults to the DBC's
/// SprungSensors `E2ETimeoutMs`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SupervisorConfig {
    /// N: good sensor frames to leave INIT.
    pub init_good_frames: u32,
    /// K: missed cycles the last command may be held in DEGRADED.
    pub max_hold_cycles: u32,
    /// T_safe [us]: no good sensor frame for this long -> SAFE.
    pub t_safe_us: u64,
    /// M: consecutive good frames to leave SAFE.
    pub recover_good_frames: u32,
}

/// What the node must do with a good sensor frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameAction {
    /// Mode to put in the command.
    pub mode: EcuMode,
    /// Whether the computed command may be applied (ACTIVE); otherwise command 0.
    pub apply: bool,
    /// Re-initialise estimator and observer (bumpless) before computing.
    pub reinit: bool,
}

/// What the node must do on a missed cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MissAction {
    /// Nothing to send (INIT, SAFE, FAULT: no command without a sensor frame).
    None,
    /// Hold the last command (DEGRADED, within K cycles).
    Hold,
    /// Command 0 in the given mode (DEGRADED past K, or SAFE just entered).
    Zero(EcuMode),
}

/// The supervisor.
#[derive(Debug, Clone)]
pub struct Supervisor {
    cfg: SupervisorConfig,
    state: EcuMode,
    good_run: u32,
    held: u32,
    last_good_us: Option<u64>,
    started_us: Option<u64>,
    transitions: u32,
    matrix: [[u32; 5]; 5],
    timed_out: bool,
    bus_off: bool,
}

fn idx(m: EcuMode) -> usize {
    u8::from(m) as usize
}

impl Supervisor {
    /// A supervisor in INIT.
    pub fn new(cfg: SupervisorConfig) -> Self {
        Self {
            cfg,
            state: EcuMode::Init,
            good_run: 0,
            held: 0,
            last_good_us: None,
            started_us: None,
            transitions: 0,
            matrix: [[0; 5]; 5],
            timed_out: false,
            bus_off: false,
        }
    }
    /// Current state.
    pub fn state(&self) -> EcuMode {
        self.state
    }
    /// Transitions since start.
    pub fn transitions(&self) -> u32 {
        self.transitions
    }
    /// Transitions from `from` to `to` since start.
    pub fn transitions_between(&self, from: EcuMode, to: EcuMode) -> u32 {
        self.matrix[idx(from)][idx(to)]
    }
    /// Time of the last good sensor frame.
    pub fn last_good_us(&self) -> Option<u64> {
        self.last_good_us
    }
    /// Whether SAFE was entered by a sensor timeout (until ACTIVE again).
    pub fn timed_out(&self) -> bool {
        self.timed_out
    }
    /// The configuration.
    pub fn config(&self) -> &SupervisorConfig {
        &self.cfg
    }

    fn go(&mut self, to: EcuMode) {
        if to != self.state {
            self.matrix[idx(self.state)][idx(to)] += 1;
            self.transitions += 1;
            self.state = to;
        }
    }

    /// A good (E2E-accepted, fresh) sensor frame at `now_us`.
    pub fn on_good_frame(&mut self, now_us: u64) -> FrameAction {
        self.last_good_us = Some(now_us);
        self.started_us.get_or_insert(now_us);
        self.held = 0;
        self.good_run = self.good_run.saturating_add(1);
        let (mode, apply, reinit) = match self.state {
            EcuMode::Init if self.good_run >= self.cfg.init_good_frames => {
                self.go(EcuMode::Active);
                (EcuMode::Active, true, true)
            }
            EcuMode::Init => (EcuMode::Init, false, false),
            EcuMode::Active => (EcuMode::Active, true, false),
            EcuMode::Degraded => {
                self.go(EcuMode::Active);
                (EcuMode::Active, true, false)
            }
            EcuMode::Safe if !self.bus_off && self.good_run >= self.cfg.recover_good_frames => {
                self.go(EcuMode::Active);
                self.timed_out = false;
                (EcuMode::Active, true, true)
            }
            EcuMode::Safe => (EcuMode::Safe, false, false),
            EcuMode::Fault => (EcuMode::Fault, false, false),
        };
        FrameAction {
            mode,
            apply,
            reinit,
        }
    }

    /// A sensor frame rejected by the E2E check (or stale): breaks the good run; ACTIVE ->
    /// DEGRADED. The command for the cycle is handled by [`Supervisor::on_missed_cycle`].
    pub fn on_bad_frame(&mut self, _now_us: u64) {
        self.good_run = 0;
        if self.state == EcuMode::Active {
            self.go(EcuMode::Degraded);
        }
    }

    /// A cycle passed without a good sensor frame (the node's deadline watchdog).
    pub fn on_missed_cycle(&mut self, now_us: u64) -> MissAction {
        self.good_run = 0;
        if let Some(a) = self.check_timeout(now_us) {
            return a;
        }
        match self.state {
            EcuMode::Active | EcuMode::Degraded => {
                self.go(EcuMode::Degraded);
                self.held += 1;
                if self.held <= self.cfg.max_hold_cycles {
                    MissAction::Hold
                } else {
                    MissAction::Zero(EcuMode::Degraded)
                }
            }
            _ => MissAction::None,
        }
    }

    /// The instant [us] at which [`Supervisor::check_timeout`] enters SAFE if no good frame
    /// comes first (`None` when SAFE, FAULT or before any time was seen). The shell wakes at
    /// it, so SAFE is not left to the next periodic tick.
    pub fn safe_deadline_us(&self) -> Option<u64> {
        let since = self.last_good_us.or(self.started_us)?;
        self.can_time_out().then(|| since + self.cfg.t_safe_us + 1)
    }

    /// States that a sensor timeout sends to SAFE.
    fn can_time_out(&self) -> bool {
        matches!(
            self.state,
            EcuMode::Active | EcuMode::Degraded | EcuMode::Init
        )
    }

    /// Timeout check at `now_us`; `Some(Zero(SAFE))` when SAFE is entered now.
    pub fn check_timeout(&mut self, now_us: u64) -> Option<MissAction> {
        let since = match self.last_good_us.or(self.started_us) {
            Some(t) => now_us.saturating_sub(t),
            None => {
                self.started_us = Some(now_us);
                0
            }
        };
        if self.can_time_out() && since > self.cfg.t_safe_us {
            self.go(EcuMode::Safe);
            self.good_run = 0;
            self.timed_out = true;
            return Some(MissAction::Zero(EcuMode::Safe));
        }
        None
    }

    /// The CAN controller went bus-off at `now_us`: SAFE with a zero command (FAULT stays
    /// FAULT), held until [`Supervisor::on_bus_restart`]; frames seen meanwhile do not count
    /// toward the M good frames of recovery.
    pub fn on_bus_off(&mut self, _now_us: u64) -> MissAction {
        self.bus_off = true;
        self.good_run = 0;
        if self.state == EcuMode::Fault {
            return MissAction::None;
        }
        self.go(EcuMode::Safe);
        MissAction::Zero(EcuMode::Safe)
    }

    /// The controller was restarted after bus-off: SAFE may recover by M good frames from now.
    pub fn on_bus_restart(&mut self, _now_us: u64) {
        self.bus_off = false;
        self.good_run = 0;
    }

    /// Whether SAFE is held by a bus-off (until the controller restarts).
    pub fn bus_off(&self) -> bool {
        self.bus_off
    }

    /// Internal error (non-finite output): FAULT, latched.
    pub fn on_fault(&mut self) {
        self.go(EcuMode::Fault);
    }

    /// Orderly stop (SIGTERM): SAFE.
    pub fn on_shutdown(&mut self) {
        if self.state != EcuMode::Fault {
            self.go(EcuMode::Safe);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sup() -> Supervisor {
        Supervisor::new(SupervisorConfig {
            init_good_frames: 3,
            max_hold_cycles: 2,
            t_safe_us: 5000,
            recover_good_frames: 4,
        })
    }

    #[test]
    fn init_to_active_after_n_good_frames() {
        let mut s = sup();
        for k in 0..2 {
            let a = s.on_good_frame(k * 1000);
            assert_eq!(
                a,
                FrameAction {
                    mode: EcuMode::Init,
                    apply: false,
                    reinit: false
                }
            );
        }
        let a = s.on_good_frame(2000);
        assert_eq!(
            a,
            FrameAction {
                mode: EcuMode::Active,
                apply: true,
                reinit: true
            }
        );
        assert_eq!(s.transitions_between(EcuMode::Init, EcuMode::Active), 1);
    }

    #[test]
    fn bad_frame_in_init_restarts_the_count() {
        let mut s = sup();
        s.on_good_frame(0);
        s.on_good_frame(1000);
        s.on_bad_frame(2000);
        assert_eq!(s.on_good_frame(3000).mode, EcuMode::Init);
        s.on_good_frame(4000);
        assert_eq!(s.on_good_frame(5000).mode, EcuMode::Active);
    }

    fn active() -> Supervisor {
        let mut s = sup();
        for k in 0..3 {
            s.on_good_frame(k * 1000);
        }
        assert_eq!(s.state(), EcuMode::Active);
        s
    }

    #[test]
    fn invalid_frame_degrades_and_good_frame_recovers() {
        let mut s = active();
        s.on_bad_frame(3000);
        assert_eq!(s.state(), EcuMode::Degraded);
        let a = s.on_good_frame(4000);
        assert_eq!(
            a,
            FrameAction {
                mode: EcuMode::Active,
                apply: true,
                reinit: false
            }
        );
        assert_eq!(s.transitions_between(EcuMode::Active, EcuMode::Degraded), 1);
        assert_eq!(s.transitions_between(EcuMode::Degraded, EcuMode::Active), 1);
    }

    #[test]
    fn missed_cycles_hold_at_most_k_then_zero_then_safe_after_t_safe() {
        let mut s = active(); // last good at 2000
        assert_eq!(s.on_missed_cycle(3000), MissAction::Hold);
        assert_eq!(s.state(), EcuMode::Degraded);
        assert_eq!(s.on_missed_cycle(4000), MissAction::Hold);
        assert_eq!(s.on_missed_cycle(5000), MissAction::Zero(EcuMode::Degraded));
        assert_eq!(s.on_missed_cycle(6000), MissAction::Zero(EcuMode::Degraded));
        assert_eq!(s.on_missed_cycle(7000), MissAction::Zero(EcuMode::Degraded)); // 5000 us: not yet
        assert_eq!(
            s.safe_deadline_us(),
            Some(7001),
            "the first instant that times out"
        );
        assert_eq!(s.on_missed_cycle(7001), MissAction::Zero(EcuMode::Safe));
        assert_eq!(s.state(), EcuMode::Safe);
        assert!(s.timed_out());
        assert_eq!(
            s.safe_deadline_us(),
            None,
            "nothing left to time out in SAFE"
        );
        assert_eq!(s.on_missed_cycle(8000), MissAction::None);
    }

    #[test]
    fn safe_recovers_after_m_consecutive_good_frames_with_reinit() {
        let mut s = active();
        s.check_timeout(8000);
        assert_eq!(s.state(), EcuMode::Safe);
        for k in 0..3 {
            assert_eq!(s.on_good_frame(9000 + k * 1000).mode, EcuMode::Safe);
        }
        s.on_bad_frame(12000); // breaks the run
        for k in 0..3 {
            assert_eq!(s.on_good_frame(13000 + k * 1000).mode, EcuMode::Safe);
        }
        let a = s.on_good_frame(16000);
        assert_eq!(
            a,
            FrameAction {
                mode: EcuMode::Active,
                apply: true,
                reinit: true
            }
        );
        assert_eq!(s.transitions_between(EcuMode::Safe, EcuMode::Active), 1);
        assert!(!s.timed_out());
    }

    #[test]
    fn init_without_frames_times_out_to_safe() {
        let mut s = sup();
        assert_eq!(s.check_timeout(0), None);
        assert_eq!(s.check_timeout(5000), None);
        assert_eq!(s.check_timeout(5001), Some(MissAction::Zero(EcuMode::Safe)));
    }

    #[test]
    fn bus_off_is_safe_until_restart_then_m_good_frames() {
        let mut s = active();
        assert_eq!(s.on_bus_off(3000), MissAction::Zero(EcuMode::Safe));
        assert_eq!(s.state(), EcuMode::Safe);
        assert!(s.bus_off() && !s.timed_out());
        for k in 0..10 {
            let a = s.on_good_frame(4000 + k * 1000);
            assert_eq!(
                (a.mode, a.apply),
                (EcuMode::Safe, false),
                "held while bus-off"
            );
        }
        s.on_bus_restart(14_000);
        assert!(!s.bus_off());
        for k in 0..3 {
            assert_eq!(s.on_good_frame(15_000 + k * 1000).mode, EcuMode::Safe);
        }
        let a = s.on_good_frame(18_000);
        assert_eq!(
            a,
            FrameAction {
                mode: EcuMode::Active,
                apply: true,
                reinit: true
            },
            "the M-th good frame after the restart"
        );
        assert_eq!(s.transitions_between(EcuMode::Active, EcuMode::Safe), 1);
    }

    #[test]
    fn bus_off_leaves_fault_latched() {
        let mut s = active();
        s.on_fault();
        assert_eq!(s.on_bus_off(5000), MissAction::None);
        assert_eq!(s.state(), EcuMode::Fault);
    }

    #[test]
    fn fault_is_latched() {
        let mut s = active();
        s.on_fault();
        for k in 0..50 {
            assert_eq!(s.on_good_frame(10_000 + k * 1000).mode, EcuMode::Fault);
        }
        assert_eq!(s.on_missed_cycle(100_000), MissAction::None);
        s.on_shutdown();
        assert_eq!(s.state(), EcuMode::Fault);
        assert_eq!(s.transitions(), 2);
    }
}
