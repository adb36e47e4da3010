//! Plausibility monitoring of well-formed sensor frames: the faults E2E cannot see (a stuck,
//! offset, drifting or noisy sensor in a frame with a valid CRC and a running counter).
//!
//! The checks are one table ([`CHECKS`]); each frame is judged by all of them, and the first
//! failure latches the monitor: until restart when `latch_until_restart` and a sensor check
//! failed (a sensor that lied once is not trusted again in this drive; an offset or drift, once
//! the jump that revealed it is over, is consistent again and would re-engage the law on a
//! wrong value), otherwise until every check has passed for `recover_us` of frame time.
//! Sustained saturation alone says the actuator does not act (a plant that cut its force, a
//! bench at its limit), not that a sensor lies: it is always released after `recover_us`.
//! - **Innovation**: the estimator predicts the encoder from the accelerometer (and, with the
//!   model Kalman filter, the accelerometer too); the exponentially averaged normalised
//!   innovation squared of a channel above `innovation_threshold` means the two sensors no longer
//!   describe one motion. Judged only once the estimator has settled after a (re)start.
//! - **Rate of change**: a position step larger than `max_position_rate_mps` allows over the
//!   sampling interval (sensor cycles elapsed by the alive counter, not receive times: a frame
//!   delayed on the bus was still sampled one cycle after the previous one), plus two encoder
//!   steps, or an acceleration step above `max_accel_step_mps2` between consecutive frames.
//! - **Frozen**: the accelerometer bit-identical for `frozen_frames` frames, judged only while
//!   its recent frame-to-frame variation (RMS over about a second, [`FROZEN_MIN_STEPS`]
//!   resolution steps or more) makes such a run implausible: a noise-free sensor on a body at
//!   rest repeats itself legitimately, a noisy or moving one cannot.
//! - **Sustained saturation**: the command at its limit for longer than `saturation_max_us`.
//!
//! Pure: measurement, innovation, saturation and frame time in, verdict out.

use crate::estimator::{Innovation, Measurement};

/// The frozen check is judged while the RMS frame-to-frame change of the accelerometer is at
/// least this many resolution steps.
pub const FROZEN_MIN_STEPS: f64 = 30.0;
/// Weight of the newest squared change in that RMS (about a 1000-frame average).
const FROZEN_ALPHA: f64 = 1e-3;

/// One plausibility check.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Check {
    /// Encoder and accelerometer disagree.
    Innovation,
    /// A value changed faster than the car can move.
    RateOfChange,
    /// The accelerometer is frozen.
    Frozen,
    /// The command stayed saturated.
    SaturationSustained,
}

/// A check's row in the table: what it sees and what it is for (docs/SAFETY.md quotes it).
#[derive(Debug, Clone, Copy)]
pub struct CheckSpec {
    /// The check.
    pub check: Check,
    /// Its `EcuSafety` flag.
    pub flag: &'static str,
    /// The failures it is there for.
    pub detects: &'static str,
}

/// Every check, in the order they are evaluated.
pub const CHECKS: [CheckSpec; 4] = [
    CheckSpec {
        check: Check::RateOfChange,
        flag: "FlagRateOfChange",
        detects: "a jump of either sensor (offset step, bit error with a recomputed CRC)",
    },
    CheckSpec {
        check: Check::Frozen,
        flag: "FlagFrozen",
        detects: "a stuck accelerometer",
    },
    CheckSpec {
        check: Check::Innovation,
        flag: "FlagInnovation",
        detects: "a stuck, offset, drifting or noisy encoder or accelerometer",
    },
    CheckSpec {
        check: Check::SaturationSustained,
        flag: "FlagSaturationSustained",
        detects: "any fault that drives the law to its limit for long (last line of defence)",
    },
];

/// The set of checks that failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Failed(u8);

impl Failed {
    fn bit(c: Check) -> u8 {
        1 << (c as u8)
    }
    fn insert(&mut self, c: Check) {
        self.0 |= Self::bit(c);
    }
    /// Whether `c` failed.
    pub fn contains(self, c: Check) -> bool {
        self.0 & Self::bit(c) != 0
    }
    /// No check failed.
    pub fn is_empty(self) -> bool {
        self.0 == 0
    }
    /// The first failed check in table order.
    pub fn first(self) -> Option<Check> {
        CHECKS.iter().map(|s| s.check).find(|c| self.contains(*c))
    }
    /// The union.
    pub fn union(self, o: Self) -> Self {
        Self(self.0 | o.0)
    }
}

/// Validated settings ([`crate::config`] builds them; the monitor never sees a bad value).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MonitorSettings {
    /// Whether the monitor runs at all.
    pub enabled: bool,
    /// Averaged NIS above which the innovation check fails.
    pub innovation_threshold: f64,
    /// Smoothing of the NIS: weight of the newest sample (0 < alpha <= 1).
    pub innovation_alpha: f64,
    /// Frames after a (re)start of the estimator before the innovation is judged.
    pub settle_frames: u32,
    /// Fastest plausible sprung-mass speed [m/s].
    pub max_position_rate_mps: f64,
    /// Encoder resolution [m] (two steps of slack on the rate check).
    pub position_step_m: f64,
    /// Largest plausible acceleration change between consecutive frames [m/s^2].
    pub max_accel_step_mps2: f64,
    /// Frames the accelerometer may repeat exactly; 0 = not checked.
    pub frozen_frames: u32,
    /// Accelerometer resolution [m/s^2] (the frozen check's activity floor).
    pub accel_step: f64,
    /// Longest time the command may stay saturated [us].
    pub saturation_max_us: u64,
    /// A detection holds until restart.
    pub latch_until_restart: bool,
    /// Clean frame time that releases a detection [us] (without `latch_until_restart`).
    pub recover_us: u64,
    /// A frame more than this after the previous one restarts the rate and frozen checks [us].
    pub max_gap_us: u64,
    /// The sensor's sampling period [s].
    pub sample_period_s: f64,
}

/// The largest value each check has seen since start (innovation: once settled): how far a
/// run stayed from the thresholds.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Peaks {
    /// Averaged encoder NIS.
    pub nis_position: f64,
    /// Averaged accelerometer NIS.
    pub nis_accel: f64,
    /// Position change over the frame interval [m/s].
    pub position_rate_mps: f64,
    /// Acceleration change between consecutive frames [m/s^2].
    pub accel_step_mps2: f64,
    /// Longest run of identical accelerometer values while the frozen check was judged [frames].
    pub frozen_frames: u32,
    /// Longest saturation [us].
    pub saturated_us: u64,
}

/// What the monitor says about one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MonitorVerdict {
    /// Checks that failed on this frame.
    pub failed: Failed,
    /// The check that tripped the monitor on this frame (it was clear before).
    pub tripped: Option<Check>,
    /// The monitor holds a detection (tripped now or earlier, not yet released).
    pub latched: bool,
    /// The detection was released on this frame.
    pub released: bool,
}

/// The plausibility monitor.
#[derive(Debug, Clone)]
pub struct PlausibilityMonitor {
    s: MonitorSettings,
    prev: Option<(Measurement, u64)>,
    same_accel: u32,
    /// Averaged squared frame-to-frame accelerometer change [(m/s^2)^2].
    accel_var: f64,
    nis_pos: f64,
    nis_acc: f64,
    settled: u32,
    saturated_since_us: Option<u64>,
    latched: bool,
    /// A sensor check (not only saturation) failed since the latch was set.
    sensor_failed: bool,
    last_fail_us: u64,
    period_failed: Failed,
    trips: u32,
    peaks: Peaks,
}

impl PlausibilityMonitor {
    /// The innovation threshold (on-line calibration; validated by the caller).
    pub fn set_innovation_threshold(&mut self, t: f64) {
        self.s.innovation_threshold = t;
    }

    /// A monitor with validated settings.
    pub fn new(s: MonitorSettings) -> Self {
        Self {
            s,
            prev: None,
            same_accel: 0,
            accel_var: 0.0,
            nis_pos: 0.0,
            nis_acc: 0.0,
            settled: 0,
            saturated_since_us: None,
            latched: false,
            sensor_failed: false,
            last_fail_us: 0,
            period_failed: Failed::default(),
            trips: 0,
            peaks: Peaks::default(),
        }
    }

    /// The settings.
    pub fn settings(&self) -> &MonitorSettings {
        &self.s
    }

    /// The estimator was (re)initialised or put out of step with the samples: its innovation
    /// is judged again after settling.
    pub fn on_estimator_reinit(&mut self) {
        self.settled = 0;
        self.nis_pos = 0.0;
        self.nis_acc = 0.0;
    }

    /// Judges one accepted frame received at `t_us`, `cycles` sensor cycles after the previous
    /// accepted one (its alive counter's step): the decoded measurement, the estimator's
    /// innovation for it, and whether the command computed from it was saturated.
    pub fn on_frame(
        &mut self,
        y: &Measurement,
        nis: Innovation,
        saturated: bool,
        t_us: u64,
        cycles: u32,
    ) -> MonitorVerdict {
        if !self.s.enabled {
            return MonitorVerdict::default();
        }
        let mut failed = Failed::default();
        let prev = self
            .prev
            .filter(|(_, t)| t_us.saturating_sub(*t) <= self.s.max_gap_us);
        match prev {
            Some((p, _)) => {
                let dt_s = f64::from(cycles.max(1)) * self.s.sample_period_s;
                let max_dx = self.s.max_position_rate_mps * dt_s + 2.0 * self.s.position_step_m;
                let dx = (y.position_m - p.position_m).abs();
                let da = (y.accel_mps2 - p.accel_mps2).abs();
                if dt_s > 0.0 {
                    let rate = (dx - 2.0 * self.s.position_step_m).max(0.0) / dt_s;
                    self.peaks.position_rate_mps = self.peaks.position_rate_mps.max(rate);
                }
                self.peaks.accel_step_mps2 = self.peaks.accel_step_mps2.max(da);
                // A frozen run is no variation: the average only learns from changing values.
                if da > 0.0 {
                    self.accel_var += FROZEN_ALPHA * (da.min(1e3).powi(2) - self.accel_var);
                }
                if dx > max_dx || da > self.s.max_accel_step_mps2 {
                    failed.insert(Check::RateOfChange);
                }
                self.same_accel = if y.accel_mps2 == p.accel_mps2 {
                    self.same_accel + 1
                } else {
                    0
                };
            }
            None => self.same_accel = 0,
        }
        self.prev = Some((*y, t_us));
        let lively = self.accel_var.sqrt() >= FROZEN_MIN_STEPS * self.s.accel_step;
        if lively {
            self.peaks.frozen_frames = self.peaks.frozen_frames.max(self.same_accel + 1);
        }
        if self.s.frozen_frames > 0 && lively && self.same_accel + 1 >= self.s.frozen_frames {
            failed.insert(Check::Frozen);
        }
        // NIS averages; a non-finite or huge NIS is capped so the average stays finite.
        let a = self.s.innovation_alpha;
        let cap = |v: f64| if v.is_finite() { v.min(1e9) } else { 1e9 };
        if let Some(v) = nis.position_nis {
            self.nis_pos += a * (cap(v) - self.nis_pos);
        }
        if let Some(v) = nis.accel_nis {
            self.nis_acc += a * (cap(v) - self.nis_acc);
        }
        self.settled = self.settled.saturating_add(1);
        if self.settled > self.s.settle_frames {
            self.peaks.nis_position = self.peaks.nis_position.max(self.nis_pos);
            self.peaks.nis_accel = self.peaks.nis_accel.max(self.nis_acc);
        }
        if self.settled > self.s.settle_frames
            && (self.nis_pos > self.s.innovation_threshold
                || self.nis_acc > self.s.innovation_threshold)
        {
            failed.insert(Check::Innovation);
        }
        if saturated {
            let since = *self.saturated_since_us.get_or_insert(t_us);
            self.peaks.saturated_us = self.peaks.saturated_us.max(t_us.saturating_sub(since));
            if t_us.saturating_sub(since) >= self.s.saturation_max_us {
                failed.insert(Check::SaturationSustained);
            }
        } else {
            self.saturated_since_us = None;
        }
        self.period_failed = self.period_failed.union(failed);
        let mut v = MonitorVerdict {
            failed,
            ..MonitorVerdict::default()
        };
        if !failed.is_empty() {
            self.last_fail_us = t_us;
            self.sensor_failed |= failed.0 & !Failed::bit(Check::SaturationSustained) != 0;
            if !self.latched {
                self.latched = true;
                self.trips += 1;
                v.tripped = failed.first();
            }
        } else if self.latched
            && !(self.s.latch_until_restart && self.sensor_failed)
            && t_us.saturating_sub(self.last_fail_us) >= self.s.recover_us
        {
            self.latched = false;
            self.sensor_failed = false;
            v.released = true;
        }
        v.latched = self.latched;
        v
    }

    /// Whether a detection is held.
    pub fn latched(&self) -> bool {
        self.latched
    }
    /// Detections since start.
    pub fn trips(&self) -> u32 {
        self.trips
    }
    /// The largest values seen since start.
    pub fn peaks(&self) -> &Peaks {
        &self.peaks
    }
    /// The averaged NIS of (encoder, accelerometer).
    pub fn statistics(&self) -> (f64, f64) {
        (self.nis_pos, self.nis_acc)
    }
    /// Checks failed since the last [`Self::take_period_failed`].
    pub fn period_failed(&self) -> Failed {
        self.period_failed
    }
    /// Checks failed since the last call (the status period's flags), cleared by the call.
    pub fn take_period_failed(&mut self) -> Failed {
        core::mem::take(&mut self.period_failed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings() -> MonitorSettings {
        MonitorSettings {
            enabled: true,
            innovation_threshold: 50.0,
            innovation_alpha: 0.1,
            settle_frames: 5,
            max_position_rate_mps: 3.0,
            position_step_m: 2e-6,
            max_accel_step_mps2: 5.0,
            frozen_frames: 8,
            accel_step: 1e-4,
            saturation_max_us: 50_000,
            latch_until_restart: false,
            recover_us: 100_000,
            max_gap_us: 5_000,
            sample_period_s: 1e-3,
        }
    }

    fn y(p: f64, a: f64) -> Measurement {
        Measurement {
            position_m: p,
            accel_mps2: a,
        }
    }

    fn nis(p: f64) -> Innovation {
        Innovation {
            position_nis: Some(p),
            accel_nis: None,
        }
    }

    /// The clean sine's position at frame k.
    fn pos(k: u64) -> f64 {
        0.01 * (10.0 * k as f64 * 1e-3).sin()
    }

    /// A clean sine: nothing fails.
    fn clean(m: &mut PlausibilityMonitor, from: u64, n: u64) {
        for k in from..from + n {
            let t = k as f64 * 1e-3;
            let v = m.on_frame(
                &y(
                    0.01 * (10.0 * t).sin(),
                    -(10.0 * t).sin() + 1e-3 * (k % 7) as f64,
                ),
                nis(1.0),
                false,
                k * 1000,
                1,
            );
            assert!(v.failed.is_empty(), "frame {k}: {v:?}");
        }
    }

    #[test]
    fn clean_motion_passes_every_check() {
        let mut m = PlausibilityMonitor::new(settings());
        clean(&mut m, 0, 2000);
        assert_eq!(m.trips(), 0);
    }

    #[test]
    fn a_position_jump_trips_rate_of_change_and_latches_for_recover_time() {
        let mut m = PlausibilityMonitor::new(settings());
        clean(&mut m, 0, 100);
        // 3 m/s over 1 ms is 3 mm; a 5 mm step is not a motion
        let v = m.on_frame(&y(-0.002, 0.0), nis(1.0), false, 100_000, 1);
        assert_eq!(v.tripped, Some(Check::RateOfChange));
        assert!(v.latched);
        let mut released_at = None;
        for k in 101..300u64 {
            let v = m.on_frame(
                &y(-0.002, 1e-3 * (k % 5) as f64),
                nis(1.0),
                false,
                k * 1000,
                1,
            );
            assert!(v.failed.is_empty());
            if v.released {
                released_at = Some(k);
                break;
            }
        }
        assert_eq!(
            released_at,
            Some(200),
            "released 100 ms after the last failure"
        );
    }

    #[test]
    fn frames_bunched_on_the_bus_are_judged_on_their_sampling_interval() {
        let mut m = PlausibilityMonitor::new(settings());
        clean(&mut m, 0, 100);
        // 2 mm in one cycle would be 2 m/s: fine, even when it arrives 50 us after the last;
        // 8 mm after 4 lost frames (5 cycles, 1.6 m/s) too.
        let v = m.on_frame(&y(pos(99) + 0.002, -0.8), nis(1.0), false, 99_050, 1);
        assert!(v.failed.is_empty(), "{v:?}");
        let v = m.on_frame(&y(pos(99) + 0.010, -0.81), nis(1.0), false, 104_000, 5);
        assert!(v.failed.is_empty(), "{v:?}");
    }

    #[test]
    fn a_latched_detection_is_never_released() {
        let mut m = PlausibilityMonitor::new(MonitorSettings {
            latch_until_restart: true,
            ..settings()
        });
        clean(&mut m, 0, 100);
        assert!(
            m.on_frame(&y(-0.002, 0.0), nis(1.0), false, 100_000, 1)
                .latched
        );
        for k in 101..5000u64 {
            let v = m.on_frame(
                &y(-0.002, 1e-3 * (k % 5) as f64),
                nis(1.0),
                false,
                k * 1000,
                1,
            );
            assert!(v.latched && !v.released);
        }
    }

    #[test]
    fn saturation_alone_is_released_even_with_the_latch() {
        let mut m = PlausibilityMonitor::new(MonitorSettings {
            latch_until_restart: true,
            ..settings()
        });
        clean(&mut m, 0, 20);
        let mut tripped = false;
        for k in 20..80u64 {
            let v = m.on_frame(
                &y(pos(k), 1e-3 * (k % 3) as f64),
                nis(1.0),
                true,
                k * 1000,
                1,
            );
            tripped |= v.tripped == Some(Check::SaturationSustained);
        }
        assert!(tripped && m.latched());
        let mut released = None;
        for k in 80..300u64 {
            let v = m.on_frame(
                &y(pos(k), 1e-3 * (k % 3) as f64),
                nis(1.0),
                false,
                k * 1000,
                1,
            );
            if v.released {
                released = Some(k);
                break;
            }
        }
        assert_eq!(released, Some(179), "100 ms after the last saturated frame");
    }

    #[test]
    fn a_frozen_accelerometer_trips_after_frozen_frames() {
        let mut m = PlausibilityMonitor::new(settings());
        clean(&mut m, 0, 50);
        let mut at = None;
        for k in 50..70u64 {
            let v = m.on_frame(&y(pos(k), 0.25), nis(1.0), false, k * 1000, 1);
            if v.tripped.is_some() {
                at = Some((k, v.tripped));
                break;
            }
        }
        // frame 50 is a step from the sine (below 5 m/s^2): 8 identical values end at frame 57
        assert_eq!(at, Some((57, Some(Check::Frozen))));
    }

    #[test]
    fn a_still_noise_free_accelerometer_may_repeat_itself() {
        let mut m = PlausibilityMonitor::new(settings());
        for k in 0..3000u64 {
            let a = if k % 500 < 480 {
                0.0
            } else {
                1e-4 * (k % 2) as f64
            };
            let v = m.on_frame(&y(0.0, a), nis(1.0), false, k * 1000, 1);
            assert!(v.failed.is_empty(), "{k}");
        }
    }

    #[test]
    fn innovation_is_judged_only_after_settling_and_on_the_average() {
        let mut m = PlausibilityMonitor::new(settings());
        for k in 0..5u64 {
            assert!(m
                .on_frame(&y(pos(k), 1e-3 * k as f64), nis(1e6), false, k * 1000, 1)
                .failed
                .is_empty());
        }
        m.on_estimator_reinit();
        clean(&mut m, 5, 100);
        // one outlier of 400 lifts the average to about 41: below 50
        let v = m.on_frame(&y(pos(105), 0.5), nis(400.0), false, 105_000, 1);
        assert!(v.failed.is_empty(), "{v:?}");
        let v = m.on_frame(&y(pos(106), 0.6), nis(400.0), false, 106_000, 1);
        assert_eq!(v.tripped, Some(Check::Innovation));
        assert!(m.statistics().0 > 50.0);
    }

    #[test]
    fn saturation_trips_only_when_sustained() {
        let mut m = PlausibilityMonitor::new(settings());
        clean(&mut m, 0, 20);
        for k in 20..69u64 {
            let v = m.on_frame(
                &y(pos(k), 1e-3 * (k % 3) as f64),
                nis(1.0),
                true,
                k * 1000,
                1,
            );
            assert!(v.failed.is_empty(), "{k}");
        }
        let v = m.on_frame(&y(pos(70), 0.0021), nis(1.0), true, 70_000, 1);
        assert_eq!(v.tripped, Some(Check::SaturationSustained));
    }

    #[test]
    fn non_finite_innovation_fails_without_poisoning_the_average() {
        let mut m = PlausibilityMonitor::new(settings());
        clean(&mut m, 0, 20);
        let v = m.on_frame(&y(pos(20), 0.1), nis(f64::NAN), false, 20_000, 1);
        assert_eq!(v.tripped, Some(Check::Innovation));
        assert!(m.statistics().0.is_finite());
    }

    #[test]
    fn disabled_monitor_never_fails() {
        let mut m = PlausibilityMonitor::new(MonitorSettings {
            enabled: false,
            ..settings()
        });
        for k in 0..100u64 {
            assert_eq!(
                m.on_frame(&y(k as f64, 0.0), nis(1e9), true, k * 1000, 1),
                MonitorVerdict::default()
            );
        }
    }
}
