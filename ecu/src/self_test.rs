//! The actuator self-test (the UDS routine `actuator_self_test` of `dbc/diagnostics.toml`):
//! in SAFE, with the car standing still, the command steps from 0 to a small known value and
//! the sprung acceleration's step says whether the actuator pushes as the model expects.
//!
//! Pure: fed one good sensor frame at a time by the node, which sends the command it returns
//! (through its limits) and ramps the force back to zero when it ends. The measured gain ratio
//! is `(mean accel in the window - mean accel at rest) / (k0 * command / m_s0)` (eq. (23)'s
//! input term), taken a few frames after the step, before the suspension's spring and damper
//! answer; the test passes inside the controller's stability band
//! `gain_ratio_min..=gain_ratio_max`, the actuator gains the law was validated for.

use std::collections::BTreeMap;

use crate::config::EcuConfig;

/// The routine's parameters, validated against the configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SelfTestParams {
    /// The command of the step (v).
    pub command: f64,
    /// Frames at zero command before the step.
    pub baseline_frames: u32,
    /// Frames at `command`.
    pub pulse_frames: u32,
    /// Frames after the step whose acceleration is averaged, `[start, end)`.
    pub window: (u32, u32),
    /// An |acceleration| above this aborts [m/s^2].
    pub max_accel_mps2: f64,
    /// The nominal acceleration step k0 * command / m_s0 [m/s^2].
    pub expected_step_mps2: f64,
    /// Passing gain ratios.
    pub ratio_band: (f64, f64),
}

impl SelfTestParams {
    /// From the routine's `parameters` (`command_share`, `baseline_ms`, `pulse_ms`,
    /// `window_start_ms`, `window_end_ms`, `max_accel_mps2`) and the running configuration; an
    /// error names the parameter and what is allowed.
    pub fn new(parameters: &BTreeMap<String, f64>, cfg: &EcuConfig) -> Result<Self, String> {
        let get = |k: &str| {
            parameters
                .get(k)
                .copied()
                .ok_or_else(|| format!("routine actuator_self_test: parameter `{k}` missing"))
        };
        let frames = |k: &str| -> Result<u32, String> {
            let ms = get(k)?;
            let n = (ms * 1000.0 / cfg.period_us as f64).round();
            if (0.0..=10_000.0).contains(&n) {
                Ok(n as u32)
            } else {
                Err(format!(
                    "routine actuator_self_test: {k} = {ms}: 0..=10000 periods"
                ))
            }
        };
        // A share of the configuration's command limit, so one description fits the car and
        // the rig.
        let share = get("command_share")?;
        if !(share > 0.0 && share <= 1.0) {
            return Err(format!(
                "routine actuator_self_test: command_share = {share}: in (0, 1], a share of limits.v_max = {}",
                cfg.limits.v_max
            ));
        }
        let command = share * cfg.limits.v_max;
        let (baseline_frames, pulse_frames) = (frames("baseline_ms")?, frames("pulse_ms")?);
        let window = (frames("window_start_ms")?, frames("window_end_ms")?);
        if baseline_frames == 0 || window.0 >= window.1 || window.1 > pulse_frames {
            return Err(format!(
                "routine actuator_self_test: baseline {baseline_frames}, window {window:?}, pulse {pulse_frames} frames: a baseline, and a window inside the pulse"
            ));
        }
        let max_accel_mps2 = get("max_accel_mps2")?;
        if max_accel_mps2.is_nan() || max_accel_mps2 <= 0.0 {
            return Err(format!(
                "routine actuator_self_test: max_accel_mps2 = {max_accel_mps2}: > 0"
            ));
        }
        let c = &cfg.controller;
        Ok(Self {
            command,
            baseline_frames,
            pulse_frames,
            window,
            max_accel_mps2,
            expected_step_mps2: c.k0 * command / c.m_s0,
            ratio_band: (c.gain_ratio_min, c.gain_ratio_max),
        })
    }
}

/// Where a self-test stands (the first byte of the routine's result record).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[repr(u8)]
pub enum SelfTestStatus {
    /// Never run since start.
    #[default]
    NeverRun = 0,
    /// Running.
    Running = 1,
    /// The gain ratio is inside the band.
    Passed = 2,
    /// The gain ratio is outside the band.
    Failed = 3,
    /// Stopped before its end (a stop request, SAFE left, a lost frame, too much acceleration).
    Aborted = 4,
}

/// The last self-test's outcome.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SelfTestReport {
    /// Runs started since start (tells a tester's run from an older one).
    pub run: u32,
    /// Status.
    pub status: SelfTestStatus,
    /// Measured gain ratio (0 unless passed or failed).
    pub gain_ratio: f64,
    /// Measured acceleration step [m/s^2] (0 unless passed or failed).
    pub accel_step_mps2: f64,
}

impl SelfTestReport {
    /// The routine's result record: status, gain ratio (u16, 0.001), step (i16, 0.001 m/s^2).
    pub fn record(&self) -> [u8; 5] {
        let ratio = (self.gain_ratio * 1000.0).round().clamp(0.0, 65535.0) as u16;
        let step = (self.accel_step_mps2 * 1000.0)
            .round()
            .clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16;
        let (r, s) = (ratio.to_be_bytes(), step.to_be_bytes());
        [self.status as u8, r[0], r[1], s[0], s[1]]
    }
}

/// What the node does with the next frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SelfTestStep {
    /// Send this command.
    Command(f64),
    /// The test ended with this report: ramp the last command to zero.
    Done(SelfTestReport),
}

/// A running self-test.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SelfTest {
    p: SelfTestParams,
    run: u32,
    frame: u32,
    baseline: (f64, u32),
    window: (f64, u32),
}

impl SelfTest {
    /// Run number `run` of `p`.
    pub fn new(p: SelfTestParams, run: u32) -> Self {
        Self {
            p,
            run,
            frame: 0,
            baseline: (0.0, 0),
            window: (0.0, 0),
        }
    }

    /// The report of this run in progress.
    pub fn running(&self) -> SelfTestReport {
        SelfTestReport {
            run: self.run,
            status: SelfTestStatus::Running,
            ..SelfTestReport::default()
        }
    }

    /// This run, aborted.
    pub fn aborted(&self) -> SelfTestReport {
        SelfTestReport {
            status: SelfTestStatus::Aborted,
            ..self.running()
        }
    }

    /// The command in force now (0 before the step).
    pub fn command(&self) -> f64 {
        if self.frame >= self.p.baseline_frames {
            self.p.command
        } else {
            0.0
        }
    }

    /// One good sensor frame with sprung acceleration `accel_mps2`.
    pub fn on_frame(&mut self, accel_mps2: f64) -> SelfTestStep {
        if accel_mps2.is_nan() || accel_mps2.abs() > self.p.max_accel_mps2 {
            return SelfTestStep::Done(self.aborted());
        }
        let k = self.frame;
        self.frame += 1;
        let b = self.p.baseline_frames;
        if k < b {
            self.baseline.0 += accel_mps2;
            self.baseline.1 += 1;
            return SelfTestStep::Command(if k + 1 == b { self.p.command } else { 0.0 });
        }
        // Frame k answers the command sent with frame k - 1: the step's first frame is b.
        let after = k - b;
        if (self.p.window.0..self.p.window.1).contains(&after) {
            self.window.0 += accel_mps2;
            self.window.1 += 1;
        }
        if after + 1 < self.p.pulse_frames {
            return SelfTestStep::Command(self.p.command);
        }
        let mean = |(s, n): (f64, u32)| s / f64::from(n.max(1));
        let step = mean(self.window) - mean(self.baseline);
        let ratio = step / self.p.expected_step_mps2;
        let (lo, hi) = self.p.ratio_band;
        SelfTestStep::Done(SelfTestReport {
            run: self.run,
            status: if (lo..=hi).contains(&ratio) {
                SelfTestStatus::Passed
            } else {
                SelfTestStatus::Failed
            },
            gain_ratio: ratio,
            accel_step_mps2: step,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> SelfTestParams {
        let d = diag_parameters();
        SelfTestParams::new(&d, &EcuConfig::car()).unwrap()
    }

    /// The shipped description's parameters of the routine.
    fn diag_parameters() -> BTreeMap<String, f64> {
        let d = diag::Description::shipped().unwrap();
        let r = d.routines.iter().find(|r| r.name == "actuator_self_test");
        r.unwrap().parameters.clone()
    }

    /// Runs a test against an actuator of gain `gain` times nominal (the step's acceleration
    /// arrives one frame after the command), returning the report and the commands sent.
    fn run(gain: f64) -> (SelfTestReport, Vec<f64>) {
        let p = params();
        let mut t = SelfTest::new(p, 1);
        let (mut v, mut sent) = (0.0, vec![]);
        loop {
            let accel = 0.01 + gain * p.expected_step_mps2 * v / p.command;
            match t.on_frame(accel) {
                SelfTestStep::Command(c) => {
                    v = c;
                    sent.push(c);
                }
                SelfTestStep::Done(r) => return (r, sent),
            }
        }
    }

    #[test]
    fn a_nominal_actuator_passes_with_ratio_one_after_baseline_and_pulse() {
        let (r, sent) = run(1.0);
        assert_eq!(r.status, SelfTestStatus::Passed);
        assert!((r.gain_ratio - 1.0).abs() < 1e-9, "{}", r.gain_ratio);
        assert_eq!(sent.len(), 100 + 39);
        assert!(sent[..99].iter().all(|&v| v == 0.0) && sent[99..].iter().all(|&v| v == 200.0));
        assert_eq!(r.record()[..3], [2, 0x03, 0xE8]);
    }

    #[test]
    fn a_weak_or_reversed_actuator_fails() {
        assert_eq!(run(0.3).0.status, SelfTestStatus::Failed);
        let (r, _) = run(-1.0);
        assert_eq!(r.status, SelfTestStatus::Failed);
        assert!(r.gain_ratio < 0.0);
    }

    #[test]
    fn too_much_acceleration_or_a_non_finite_one_aborts() {
        let mut t = SelfTest::new(params(), 1);
        assert!(matches!(t.on_frame(0.0), SelfTestStep::Command(_)));
        assert_eq!(t.on_frame(9.0), SelfTestStep::Done(t.aborted()));
        assert_eq!(t.on_frame(f64::NAN), SelfTestStep::Done(t.aborted()));
    }

    #[test]
    fn bad_parameters_name_what_is_allowed() {
        let mut d = diag_parameters();
        d.insert("command_share".into(), 1.5);
        let e = SelfTestParams::new(&d, &EcuConfig::car()).unwrap_err();
        assert!(
            e.contains("command_share = 1.5") && e.contains("v_max"),
            "{e}"
        );
        let mut d = diag_parameters();
        d.insert("window_end_ms".into(), 80.0);
        let e = SelfTestParams::new(&d, &EcuConfig::car()).unwrap_err();
        assert!(e.contains("inside the pulse"), "{e}");
        d.remove("pulse_ms");
        let e = SelfTestParams::new(&d, &EcuConfig::car()).unwrap_err();
        assert!(e.contains("`pulse_ms` missing"), "{e}");
    }
}
