//! Second-sender detection on one protected id.
//!
//! E2E cannot authenticate: the CRC parameters and data ids are public in the DBC, so a second
//! node can send frames that pass the check. What it cannot hide is that two counter sequences
//! now share the id: whatever its timing, the receiver sees CRC-valid frames whose counters
//! conflict (a repeat when the intruder sends the next counter first, jump after jump when it
//! runs its own sequence). A single sender with a fault gives one or two conflicts and then
//! either a run of repeats of one stuck value (counted once) or a resynchronisation, never a
//! sustained rate. A path that reorders frames looks like a second sender too (and is a fault
//! worth SAFE of its own). Optionally an arrival
//! sooner than `min_interval_us` after the previous frame also counts (a real-time bus only: in
//! lockstep timing frames follow each other as fast as the nodes answer).
//!
//! Pure and allocation-free: verdicts and receive times in, a latched decision out.

use crate::e2e::Verdict;

/// Detector tuning.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SenderCheckConfig {
    /// Frames in the sliding window (1..=64).
    pub window: u8,
    /// Conflicts within the window that mean a second sender (1..=window).
    pub conflicts_to_detect: u8,
    /// An arrival sooner than this after the previous frame is a conflict; 0 = not checked.
    pub min_interval_us: u64,
    /// Consecutive frames without a conflict that clear a detection.
    pub clear_frames: u32,
}

impl SenderCheckConfig {
    /// The tuning every node uses unless configured: 3 conflicts in 32 frames, cleared after
    /// 500 clean frames, no interval check.
    pub const DEFAULT: Self = Self {
        window: 32,
        conflicts_to_detect: 3,
        min_interval_us: 0,
        clear_frames: 500,
    };

    /// `Some` when the fields are consistent (window 1..=64, threshold 1..=window, clear > 0).
    pub fn checked(self) -> Option<Self> {
        let ok = (1..=64).contains(&self.window)
            && (1..=self.window).contains(&self.conflicts_to_detect)
            && self.clear_frames > 0;
        ok.then_some(self)
    }
}

impl Default for SenderCheckConfig {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// The detector of one receiver.
#[derive(Debug, Clone)]
pub struct SecondSenderDetector {
    cfg: SenderCheckConfig,
    /// Bit i set: the i-th most recent frame was a conflict.
    history: u64,
    last_repeated: bool,
    last_t_us: Option<u64>,
    detected: bool,
    clean_run: u32,
    conflicts_total: u64,
    detections: u32,
}

impl SecondSenderDetector {
    /// A detector; `cfg` must satisfy [`SenderCheckConfig::checked`] (an invalid one is
    /// replaced by [`SenderCheckConfig::DEFAULT`], so `on_frame` never sees a bad value).
    pub fn new(cfg: SenderCheckConfig) -> Self {
        Self {
            cfg: cfg.checked().unwrap_or(SenderCheckConfig::DEFAULT),
            history: 0,
            last_repeated: false,
            last_t_us: None,
            detected: false,
            clean_run: 0,
            conflicts_total: 0,
            detections: 0,
        }
    }

    /// One received frame of the id with its E2E verdict and receive time; returns whether a
    /// second sender is detected (latched until `clear_frames` frames without a conflict).
    pub fn on_frame(&mut self, verdict: Verdict, t_us: u64) -> bool {
        // A frame that fails the CRC or the length is noise, not a sender: it says nothing
        // about counter sequences and leaves the window alone.
        if matches!(verdict, Verdict::CrcError | Verdict::WrongLength { .. }) {
            return self.detected;
        }
        let early = self.cfg.min_interval_us > 0
            && self
                .last_t_us
                .is_some_and(|t| t_us.saturating_sub(t) < self.cfg.min_interval_us);
        // A stuck sender repeats one counter: its run of repeats is one conflict.
        let stuck_run = verdict == Verdict::Repeated && self.last_repeated;
        let conflict = (verdict.is_counter_error() && !stuck_run) || early;
        self.last_t_us = Some(t_us);
        self.last_repeated = verdict == Verdict::Repeated;
        let mask = if self.cfg.window >= 64 {
            u64::MAX
        } else {
            (1u64 << self.cfg.window) - 1
        };
        self.history = ((self.history << 1) | u64::from(conflict)) & mask;
        if conflict {
            self.conflicts_total += 1;
            self.clean_run = 0;
        } else {
            self.clean_run = self.clean_run.saturating_add(1);
        }
        if !self.detected && self.conflicts_in_window() >= u32::from(self.cfg.conflicts_to_detect) {
            self.detected = true;
            self.detections += 1;
        } else if self.detected && self.clean_run >= self.cfg.clear_frames {
            self.detected = false;
        }
        self.detected
    }

    /// Whether a second sender is detected now.
    pub fn detected(&self) -> bool {
        self.detected
    }
    /// Conflicts in the current window.
    pub fn conflicts_in_window(&self) -> u32 {
        self.history.count_ones()
    }
    /// Conflicts since start.
    pub fn conflicts_total(&self) -> u64 {
        self.conflicts_total
    }
    /// Detections since start.
    pub fn detections(&self) -> u32 {
        self.detections
    }
    /// The tuning in use.
    pub fn config(&self) -> SenderCheckConfig {
        self.cfg
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const JUMP: Verdict = Verdict::CounterJump { by: 6 };

    fn det() -> SecondSenderDetector {
        SecondSenderDetector::new(SenderCheckConfig {
            clear_frames: 10,
            ..SenderCheckConfig::DEFAULT
        })
    }

    #[test]
    fn interleaved_repeats_are_detected_at_the_third_conflict() {
        // The intruder answers each genuine frame with the next counter: ok, ok, repeated, ...
        let mut d = det();
        let seq = [Verdict::Ok, Verdict::Ok, Verdict::Repeated];
        let mut at = None;
        for k in 0..30u64 {
            if d.on_frame(seq[(k % 3) as usize], k * 500) && at.is_none() {
                at = Some(k);
            }
        }
        assert_eq!(at, Some(8), "third conflict");
        assert!(d.detected());
    }

    #[test]
    fn own_sequence_intruder_is_detected() {
        let mut d = det();
        for k in 0..12u64 {
            d.on_frame(if k % 2 == 0 { Verdict::Ok } else { JUMP }, k * 500);
        }
        assert!(d.detected());
        assert_eq!(d.detections(), 1);
    }

    #[test]
    fn an_own_sequence_the_checker_resynchronises_on_is_detected() {
        // Every frame a jump (the E2E checker resynchronises on each): no accepted frame at all.
        let mut d = det();
        for k in 0..3u64 {
            d.on_frame(JUMP, k * 500);
        }
        assert!(d.detected());
    }

    #[test]
    fn a_stuck_counter_or_one_jump_is_not_a_second_sender() {
        let mut d = det();
        for k in 0..5 {
            d.on_frame(Verdict::Ok, k * 1000);
        }
        for k in 5..25 {
            d.on_frame(Verdict::Repeated, k * 1000); // stuck for 20 frames
        }
        d.on_frame(JUMP, 25_000); // released
        for k in 26..40 {
            d.on_frame(Verdict::Ok, k * 1000);
        }
        d.on_frame(Verdict::CounterJump { by: 8 }, 40_000);
        d.on_frame(Verdict::Ok, 41_000);
        assert!(
            !d.detected(),
            "three conflicts, never three within 32 frames"
        );
        assert_eq!(d.conflicts_total(), 3, "stuck run once, release, jump");
    }

    #[test]
    fn crc_errors_do_not_count_and_detection_clears_after_clean_frames() {
        let mut d = det();
        for k in 0..100 {
            d.on_frame(Verdict::CrcError, k);
        }
        assert!(!d.detected());
        for k in 0..10u64 {
            d.on_frame(if k % 2 == 0 { Verdict::Ok } else { JUMP }, k);
        }
        assert!(d.detected());
        for k in 0..9 {
            assert!(
                d.on_frame(Verdict::Ok, 100 + k),
                "held until 10 clean frames"
            );
        }
        assert!(!d.on_frame(Verdict::Ok, 200));
    }

    #[test]
    fn early_arrivals_count_only_when_configured() {
        let mut off = det();
        let mut on = SecondSenderDetector::new(SenderCheckConfig {
            min_interval_us: 250,
            ..SenderCheckConfig::DEFAULT
        });
        for k in 0..6u64 {
            // every frame in sequence, but two per millisecond
            off.on_frame(Verdict::Ok, k * 500 + (k % 2) * 100);
            on.on_frame(Verdict::Ok, (k / 2) * 1000 + (k % 2) * 100);
        }
        assert!(!off.detected());
        assert!(on.detected());
    }

    #[test]
    fn an_invalid_config_falls_back_to_the_default() {
        let d = SecondSenderDetector::new(SenderCheckConfig {
            window: 0,
            ..SenderCheckConfig::DEFAULT
        });
        assert_eq!(d.config(), SenderCheckConfig::DEFAULT);
        let wide = SecondSenderDetector::new(SenderCheckConfig {
            window: 64,
            ..SenderCheckConfig::DEFAULT
        });
        assert_eq!(wide.config().window, 64);
    }
}
