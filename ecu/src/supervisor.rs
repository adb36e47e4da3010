//! Safety supervisor: a pure state machine driven by E2E verdicts and virtual time.
//!
//! ```text
//! INIT --N good frames--> ACTIVE --missed/invalid frame--> DEGRADED --good frame--> ACTIVE
//! ACTIVE/DEGRADED/INIT --no good sensor frame for T_safe--> SAFE --M consecutive good--> ACTIVE
//! any --non-finite output--> FAULT (latched until restart)
//! any but FAULT --monitor hold (implausible sensor, second sender, flapping, bus-off)--> SAFE
//! ```
//! In DEGRADED the last command is held for at most K missed cycles, then 0 is commanded.
//! A monitor hold keeps SAFE until the monitor that set it clears it (docs/SAFETY.md); only then
//! do the M good frames count. ACTIVE <-> DEGRADED flapping faster than the configured rate is
//! itself a hold (a second sender that loses half its frames to E2E looks like this).

use can_protocol::{EcuMode, SafetyReason};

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
    /// ACTIVE -> DEGRADED transitions per [`FLAP_WINDOW_US`] above which the supervisor holds
    /// SAFE ([`SafetyReason::StateFlapping`]); 0 = not checked.
    pub max_degrades_per_window: u32,
    /// Time without flapping that clears the flapping hold [us].
    pub flap_clear_us: u64,
}

/// The supervisor's graph: every transition it can make, as data (the diagram above). `go`
/// checks it in debug builds, and the fuzz target of the node checks every transition against
/// it (`fuzz/`).
pub const TRANSITIONS: [(EcuMode, EcuMode); 11] = [
    (EcuMode::Init, EcuMode::Active),
    (EcuMode::Init, EcuMode::Safe),
    (EcuMode::Init, EcuMode::Fault),
    (EcuMode::Active, EcuMode::Degraded),
    (EcuMode::Active, EcuMode::Safe),
    (EcuMode::Active, EcuMode::Fault),
    (EcuMode::Degraded, EcuMode::Active),
    (EcuMode::Degraded, EcuMode::Safe),
    (EcuMode::Degraded, EcuMode::Fault),
    (EcuMode::Safe, EcuMode::Active),
    (EcuMode::Safe, EcuMode::Fault),
];

/// Whether `from -> to` is an edge of [`TRANSITIONS`].
pub fn is_transition(from: EcuMode, to: EcuMode) -> bool {
    TRANSITIONS.contains(&(from, to))
}

/// The window over which ACTIVE -> DEGRADED transitions are counted [us].
pub const FLAP_WINDOW_US: u64 = 100_000;

/// Why SAFE is held: one bit per monitor (cleared by that monitor only).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Holds(u8);

impl Holds {
    fn bit(r: SafetyReason) -> u8 {
        1 << u8::from(r)
    }
    /// Whether `r` holds SAFE.
    pub fn contains(self, r: SafetyReason) -> bool {
        self.0 & Self::bit(r) != 0
    }
    /// No hold.
    pub fn is_empty(self) -> bool {
        self.0 == 0
    }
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
    reason: SafetyReason,
    holds: Holds,
    flap_window_start_us: u64,
    flap_count: u32,
    last_flap_us: Option<u64>,
    hold_events: u32,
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
            reason: SafetyReason::None,
            holds: Holds::default(),
            flap_window_start_us: 0,
            flap_count: 0,
            last_flap_us: None,
            hold_events: 0,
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

    /// K, the missed cycles the last command may be held (on-line calibration).
    pub fn set_max_hold_cycles(&mut self, k: u32) {
        self.cfg.max_hold_cycles = k;
    }

    /// Why SAFE (or FAULT) was last entered; `None` once ACTIVE again.
    pub fn reason(&self) -> SafetyReason {
        self.reason
    }
    /// Holds set since start (each monitor detection counts once until released).
    pub fn hold_events(&self) -> u32 {
        self.hold_events
    }
    /// The monitor holds keeping SAFE.
    pub fn holds(&self) -> Holds {
        self.holds
    }

    /// A monitor detected `r`: SAFE (from any state but FAULT), held until [`Self::release`].
    /// Returns whether SAFE was entered now (the node then ramps the force to zero).
    pub fn hold(&mut self, r: SafetyReason) -> bool {
        if !self.holds.contains(r) {
            self.hold_events += 1;
        }
        self.holds.0 |= Holds::bit(r);
        self.good_run = 0;
        if matches!(self.state, EcuMode::Fault | EcuMode::Safe) {
            return false;
        }
        self.go(EcuMode::Safe);
        self.reason = r;
        true
    }

    /// The monitor that set `r` sees clean data again: the hold is lifted (SAFE is left after
    /// M good frames once no hold is left).
    pub fn release(&mut self, r: SafetyReason) {
        self.holds.0 &= !Holds::bit(r);
    }

    fn note_degrade(&mut self, now_us: u64) {
        if self.cfg.max_degrades_per_window == 0 {
            return;
        }
        if now_us.saturating_sub(self.flap_window_start_us) >= FLAP_WINDOW_US {
            self.flap_window_start_us = now_us;
            self.flap_count = 0;
        }
        self.flap_count += 1;
        if self.flap_count > self.cfg.max_degrades_per_window {
            self.last_flap_us = Some(now_us);
            self.hold(SafetyReason::StateFlapping);
        }
    }

    /// Lifts the flapping hold once no flapping was seen for `flap_clear_us`.
    fn check_flapping_clear(&mut self, now_us: u64) {
        if let Some(t) = self.last_flap_us {
            if now_us.saturating_sub(t) >= self.cfg.flap_clear_us {
                self.last_flap_us = None;
                self.release(SafetyReason::StateFlapping);
            }
        }
    }

    fn go(&mut self, to: EcuMode) {
        if to != self.state {
            debug_assert!(
                is_transition(self.state, to),
                "supervisor: {:?} -> {to:?} is not in TRANSITIONS",
                self.state
            );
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
        self.check_flapping_clear(now_us);
        self.good_run = if self.holds.is_empty() {
            self.good_run.saturating_add(1)
        } else {
            0
        };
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
            EcuMode::Safe if self.good_run >= self.cfg.recover_good_frames => {
                self.go(EcuMode::Active);
                self.timed_out = false;
                self.reason = SafetyReason::None;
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
    pub fn on_bad_frame(&mut self, now_us: u64) {
        self.good_run = 0;
        if self.state == EcuMode::Active {
            self.go(EcuMode::Degraded);
            self.note_degrade(now_us);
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
                if self.state == EcuMode::Active {
                    self.go(EcuMode::Degraded);
                    self.note_degrade(now_us);
                    if self.state == EcuMode::Safe {
                        return MissAction::Zero(EcuMode::Safe);
                    }
                }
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
            self.reason = SafetyReason::SensorTimeout;
            return Some(MissAction::Zero(EcuMode::Safe));
        }
        None
    }

    /// The CAN controller went bus-off at `now_us`: SAFE with a zero command (FAULT stays
    /// FAULT), held until [`Supervisor::on_bus_restart`]; frames seen meanwhile do not count
    /// toward the M good frames of recovery.
    pub fn on_bus_off(&mut self, _now_us: u64) -> MissAction {
        self.hold(SafetyReason::BusOff);
        if self.state == EcuMode::Fault {
            return MissAction::None;
        }
        MissAction::Zero(EcuMode::Safe)
    }

    /// The controller was restarted after bus-off: SAFE may recover by M good frames from now.
    pub fn on_bus_restart(&mut self, _now_us: u64) {
        self.release(SafetyReason::BusOff);
        self.good_run = 0;
    }

    /// Whether SAFE is held by a bus-off (until the controller restarts).
    pub fn bus_off(&self) -> bool {
        self.holds.contains(SafetyReason::BusOff)
    }

    /// Internal error (non-finite output): FAULT, latched.
    pub fn on_fault(&mut self) {
        self.go(EcuMode::Fault);
        self.reason = SafetyReason::NonFinite;
    }

    /// Orderly stop (SIGTERM): SAFE.
    pub fn on_shutdown(&mut self) {
        if self.state != EcuMode::Fault {
            self.go(EcuMode::Safe);
            self.reason = SafetyReason::Shutdown;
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
            max_degrades_per_window: 5,
            flap_clear_us: 50_000,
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
    fn a_hold_keeps_safe_until_released_then_m_good_frames() {
        let mut s = active();
        assert!(s.hold(SafetyReason::ImplausibleSensor));
        assert_eq!(s.state(), EcuMode::Safe);
        assert_eq!(s.reason(), SafetyReason::ImplausibleSensor);
        assert!(!s.hold(SafetyReason::SecondSender), "already SAFE");
        for k in 0..50 {
            assert_eq!(s.on_good_frame(10_000 + k * 1000).mode, EcuMode::Safe);
        }
        s.release(SafetyReason::ImplausibleSensor);
        for k in 0..10 {
            assert_eq!(s.on_good_frame(60_000 + k * 1000).mode, EcuMode::Safe);
        }
        s.release(SafetyReason::SecondSender);
        for k in 0..3 {
            assert_eq!(s.on_good_frame(70_000 + k * 1000).mode, EcuMode::Safe);
        }
        assert_eq!(s.on_good_frame(73_000).mode, EcuMode::Active);
        assert_eq!(s.reason(), SafetyReason::None);
    }

    #[test]
    fn flapping_above_the_rate_holds_safe_until_it_stops() {
        let mut s = active();
        let mut t = 3000;
        for _ in 0..6 {
            s.on_bad_frame(t);
            s.on_good_frame(t + 500);
            t += 1000;
        }
        assert_eq!(s.state(), EcuMode::Safe, "6 degrades in 100 ms > 5");
        assert_eq!(s.reason(), SafetyReason::StateFlapping);
        // clean frames: the hold lifts 50 ms after the last flap, then M = 4 frames
        let mut k = 0;
        while s.state() == EcuMode::Safe {
            s.on_good_frame(t + k * 1000);
            k += 1;
            assert!(k < 100);
        }
        assert_eq!(k, 50 + 4 - 1);
    }

    #[test]
    fn five_degrades_in_a_window_are_tolerated() {
        let mut s = active();
        for k in 0..5 {
            s.on_bad_frame(3000 + k * 20_000);
            s.on_good_frame(3500 + k * 20_000);
        }
        assert_eq!(s.state(), EcuMode::Active);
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
