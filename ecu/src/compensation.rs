//! Actuator pre-compensation applied after the control law (pure functions, no state).
//!
//! [`DeadZoneInverse`]: the dead-zone inverse of Tao & Kokotovic (the paper's refs [13, 15]).
//! The actuator's dead-zone, eqs (11)-(12), is `N(u) = m (u - b_r)` for `u >= b_r`,
//! `m (u - b_l)` for `u <= b_l` and 0 in between. For a law command `v` (the force the law
//! wants, `k0 v` with `k0 = 1` on the rig) the inverse sends
//!
//! - `u = v / m + b_r` for `v >= beta`,
//! - `u = v / m + b_l` for `v <= -beta`,
//! - a straight line between `(-beta, -beta/m + b_l)` and `(beta, beta/m + b_r)` inside the
//!   blend band `|v| < beta`,
//!
//! so that `N(u) = v` outside the band (exactly, when the dead-zone is known) and the wire
//! command does not jump by `b_r - b_l` on every tiny sign change of `v` (no chattering across
//! the dead-zone: the map is continuous and strictly increasing).
//!
//! **What it assumes:** the dead-zone's slope and both bounds are known (here from the ECU
//! configuration). That is the knowledge the paper's LDO-SMC claims not to need (Section 3,
//! advantage (b)); the law and its gains are unchanged, the inverse only removes most of the
//! dead-zone before the disturbance observer has to. The observer (eq 23/32) is fed
//! [`DeadZoneInverse::modelled_force`] of the command sent, i.e. the force the ECU believes it
//! applied, in the law's units.
//!
//! [`JumpAdaptation`] (optional, `adapt_gain`): corrects the inverse's width on line from the
//! step a bound error leaves in eq (23)'s measured disturbance at each sign change of the
//! command. It corrects a width error (both bounds off the same way), not a shifted centre
//! (one bound too wide, the other too narrow). Its effect on rig-bridge's Table 5 is measured
//! by `rig-bridge`'s `table5_probe` example (see `ecu/config/rig.toml`).

/// Dead-zone inverse with a linear blend band around zero. Build with [`DeadZoneInverse::new`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeadZoneInverse {
    m: f64,
    b_l: f64,
    b_r: f64,
    blend: f64,
}

/// Why a [`DeadZoneInverse`] cannot be built: the offending parameter, its value, the rule.
#[derive(Debug, Clone, PartialEq)]
pub struct InverseParamError {
    /// Parameter name (`m`, `b_l`, `b_r`, `blend`).
    pub param: &'static str,
    /// Its value.
    pub value: f64,
    /// What is allowed.
    pub allowed: &'static str,
}

impl DeadZoneInverse {
    /// Slope `m > 0`, bounds `b_l <= 0 <= b_r`, blend half-width `blend > 0` (law units).
    pub fn new(m: f64, b_l: f64, b_r: f64, blend: f64) -> Result<Self, InverseParamError> {
        let err = |param, value, allowed| {
            Err(InverseParamError {
                param,
                value,
                allowed,
            })
        };
        if !(m.is_finite() && m > 0.0) {
            return err("m", m, "a finite number > 0");
        }
        if !(b_l.is_finite() && b_l <= 0.0) {
            return err("b_l", b_l, "a finite number <= 0");
        }
        if !(b_r.is_finite() && b_r >= 0.0) {
            return err("b_r", b_r, "a finite number >= 0");
        }
        if !(blend.is_finite() && blend > 0.0) {
            return err("blend", blend, "a finite number > 0");
        }
        Ok(Self { m, b_l, b_r, blend })
    }

    /// Slope m.
    pub fn m(&self) -> f64 {
        self.m
    }
    /// Left bound b_l.
    pub fn b_l(&self) -> f64 {
        self.b_l
    }
    /// Right bound b_r.
    pub fn b_r(&self) -> f64 {
        self.b_r
    }
    /// Blend half-width.
    pub fn blend(&self) -> f64 {
        self.blend
    }

    /// The command to send for law command `v`. Non-finite `v` gives 0 (inside the dead-zone);
    /// the result is always finite.
    #[inline]
    pub fn invert(&self, v: f64) -> f64 {
        if !v.is_finite() {
            return 0.0;
        }
        let beta = self.blend;
        let u = if v >= beta {
            v / self.m + self.b_r
        } else if v <= -beta {
            v / self.m + self.b_l
        } else {
            let lo = -beta / self.m + self.b_l;
            let hi = beta / self.m + self.b_r;
            lo + (v + beta) / (2.0 * beta) * (hi - lo)
        };
        finite(u)
    }

    /// The force the modelled dead-zone gives for sent command `u`, eqs (11)-(12), in the
    /// law's units (`modelled_force(invert(v)) = v` for `|v| >= blend`). Non-finite `u`: 0;
    /// the result is always finite.
    #[inline]
    pub fn modelled_force(&self, u: f64) -> f64 {
        if !u.is_finite() {
            0.0
        } else if u >= self.b_r {
            finite(self.m * (u - self.b_r))
        } else if u <= self.b_l {
            finite(self.m * (u - self.b_l))
        } else {
            0.0
        }
    }
}

/// Most samples on each side of a branch change used by [`JumpAdaptation`].
pub const JUMP_WINDOW: usize = 6;
/// Fewest samples before a change for the trend fit.
const MIN_BEFORE: usize = 3;

/// Optional on-line correction of a [`DeadZoneInverse`]'s bounds from the step its error
/// leaves in eq (23)'s measured disturbance when the command changes branch. With the bounds
/// off, the force on a branch is off by `e = m (b_hat - b)`; d1 itself is continuous, so at a
/// change from branch A to B the measured d1 steps by about `(e_B - e_A) / m_s0`. The step is
/// the mean, over the samples after the change (up to `JUMP_WINDOW`, until the next change), of
/// the measured d1 minus the straight line fitted to the samples before it (3 to
/// `JUMP_WINDOW` on branch A; samples inside the blend band are skipped). Each event moves
/// `b_B` by `-gain m_s0 step / (2 m)` and `b_A` by the opposite, projected onto
/// `[0, 2 b_configured]` (sign kept). [`JumpAdaptation::push`] is the whole update.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JumpAdaptation {
    /// Fraction of each measured step corrected per event (0 < gain <= 1).
    pub gain: f64,
    /// Nominal sprung mass m_s0 of the law [kg].
    pub m_s0: f64,
    b_l0: f64,
    b_r0: f64,
    /// Samples on the current branch (the newest last), at most `JUMP_WINDOW`.
    cur: [f64; JUMP_WINDOW],
    n_cur: usize,
    branch: i8,
    /// The run before the last change (its length, 0 = none usable).
    before: [f64; JUMP_WINDOW],
    n_before: usize,
    events: u64,
}

impl JumpAdaptation {
    /// Adaptation around the configured bounds of `inv`.
    pub fn new(inv: &DeadZoneInverse, gain: f64, m_s0: f64) -> Self {
        Self {
            gain,
            m_s0,
            b_l0: inv.b_l,
            b_r0: inv.b_r,
            cur: [0.0; JUMP_WINDOW],
            n_cur: 0,
            branch: 0,
            before: [0.0; JUMP_WINDOW],
            n_before: 0,
            events: 0,
        }
    }

    /// Corrections made so far.
    pub fn events(&self) -> u64 {
        self.events
    }

    /// One sample: `d1` measured (eq 23) with the command whose modelled force was `v_prev`.
    /// Returns the corrected inverse (`inv` unchanged between events or on non-finite input).
    pub fn push(&mut self, inv: &DeadZoneInverse, v_prev: f64, d1: f64) -> DeadZoneInverse {
        if !(d1.is_finite() && v_prev.is_finite()) {
            self.n_cur = 0;
            self.n_before = 0;
            self.branch = 0;
            return *inv;
        }
        let b: i8 = if v_prev >= inv.blend {
            1
        } else if v_prev <= -inv.blend {
            -1
        } else {
            return *inv; // inside the blend band: skipped
        };
        let mut out = *inv;
        if b != self.branch {
            // A change ends the run after the previous change: correct with it first.
            if self.n_before >= MIN_BEFORE && self.n_cur > 0 {
                out = self.correct(&out, self.branch);
            }
            self.before = self.cur;
            self.n_before = if self.branch == -b { self.n_cur } else { 0 };
            self.n_cur = 0;
            self.branch = b;
        }
        if self.n_cur == JUMP_WINDOW {
            self.cur.rotate_left(1);
            self.cur[JUMP_WINDOW - 1] = d1;
        } else {
            self.cur[self.n_cur] = d1;
            self.n_cur += 1;
        }
        if self.n_cur == JUMP_WINDOW && self.n_before >= MIN_BEFORE {
            // The run after a change is complete: correct once; it is history from now on.
            out = self.correct(&out, b);
        }
        out
    }

    /// The step at the change into branch `to`: the samples after (`cur`, `n_cur`) against
    /// the line through the samples before (`before`, `n_before`).
    fn correct(&mut self, inv: &DeadZoneInverse, to: i8) -> DeadZoneInverse {
        let nb = self.n_before;
        let before = &self.before[..nb];
        let n = nb as f64;
        let tm = (n - 1.0) / 2.0;
        let ym = before.iter().sum::<f64>() / n;
        let (mut sxy, mut sxx) = (0.0, 0.0);
        for (i, y) in before.iter().enumerate() {
            let t = i as f64 - tm;
            sxy += t * (y - ym);
            sxx += t * t;
        }
        let slope = sxy / sxx;
        let after = &self.cur[..self.n_cur];
        let mut r = 0.0;
        for (j, y) in after.iter().enumerate() {
            let t = n + j as f64 - tm;
            r += y - (ym + slope * t);
        }
        let step = r / after.len() as f64;
        self.n_before = 0;
        let d = self.gain * self.m_s0 * step / (2.0 * inv.m);
        if !d.is_finite() {
            return *inv;
        }
        self.events += 1;
        let mut out = *inv;
        // Branch B (`to`) moves by -d, branch A by +d.
        let (dr, dl) = if to > 0 { (-d, d) } else { (d, -d) };
        out.b_r = (out.b_r + dr).clamp(0.0, 2.0 * self.b_r0);
        out.b_l = (out.b_l + dl).clamp(2.0 * self.b_l0, 0.0);
        out
    }
}

/// Overflow saturates at the largest finite value (an `m` below 1 can overflow `v / m`).
#[inline]
fn finite(x: f64) -> f64 {
    x.clamp(-f64::MAX, f64::MAX)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> DeadZoneInverse {
        // Section 6: m = 1.8, b_l = -3, b_r = 2; blend 0.05.
        DeadZoneInverse::new(1.8, -3.0, 2.0, 0.05).unwrap()
    }

    #[test]
    fn known_answers() {
        let d = paper();
        assert!((d.invert(3.6) - 4.0).abs() < 1e-12); // 3.6/1.8 + 2
        assert!((d.invert(-1.8) - (-4.0)).abs() < 1e-12); // -1.8/1.8 - 3
        assert!((d.invert(0.05) - (0.05 / 1.8 + 2.0)).abs() < 1e-12);
        assert!((d.invert(-0.05) - (-0.05 / 1.8 - 3.0)).abs() < 1e-12);
        // Band midpoint: halfway between the bounds, inside the dead-zone.
        assert!((d.invert(0.0) - (-0.5)).abs() < 1e-12);
        assert_eq!(d.modelled_force(d.invert(0.0)), 0.0);
        assert!((d.modelled_force(4.0) - 3.6).abs() < 1e-12);
        assert!((d.modelled_force(-4.0) - (-1.8)).abs() < 1e-12);
        assert_eq!(d.modelled_force(1.0), 0.0);
    }

    #[test]
    fn inverse_then_dead_zone_is_identity_outside_the_band() {
        let d = paper();
        for i in -2000..=2000 {
            let v = f64::from(i) * 0.01;
            let f = d.modelled_force(d.invert(v));
            if v.abs() >= d.blend() {
                assert!((f - v).abs() < 1e-12, "{v} -> {f}");
            } else {
                assert!(f.abs() <= d.blend() + 1e-12, "{v} -> {f}");
            }
        }
    }

    #[test]
    fn continuous_and_strictly_increasing() {
        let d = paper();
        let mut prev = d.invert(-30.0);
        let h = 1e-4;
        for i in 1..=600_000 {
            let v = -30.0 + f64::from(i) * h;
            let u = d.invert(v);
            assert!(u > prev, "not increasing at {v}");
            // Largest slope is inside the band: (b_r - b_l + 2 beta/m) / (2 beta).
            assert!(u - prev <= h * 51.0 + 1e-9, "jump at {v}: {prev} -> {u}");
            prev = u;
        }
    }

    #[test]
    fn nan_never_comes_out() {
        let d = paper();
        for v in [
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::MAX,
            f64::MIN,
            f64::MIN_POSITIVE,
            -0.0,
            1e300,
        ] {
            assert!(d.invert(v).is_finite(), "invert({v})");
            assert!(d.modelled_force(v).is_finite(), "modelled_force({v})");
            assert!(d.modelled_force(d.invert(v)).is_finite(), "{v}");
        }
        assert_eq!(d.invert(f64::NAN), 0.0);
        assert_eq!(d.modelled_force(f64::NAN), 0.0);
    }

    /// Feeds `n` samples of d1 = `f(k)` on branch `v` (a modelled force) through `a`.
    fn feed(
        a: &mut JumpAdaptation,
        inv: DeadZoneInverse,
        k0: usize,
        n: usize,
        v: f64,
        f: impl Fn(usize) -> f64,
    ) -> DeadZoneInverse {
        let mut inv = inv;
        for k in k0..k0 + n {
            inv = a.push(&inv, v, f(k));
        }
        inv
    }

    #[test]
    fn a_step_at_a_branch_change_corrects_the_width() {
        let ramp = |k: usize| 0.1 * k as f64 - 3.0;
        // A pure ramp across changes: no step, nothing moves.
        let mut a = JumpAdaptation::new(&paper(), 1.0, 2.0);
        let inv = feed(&mut a, paper(), 0, 8, 5.0, ramp);
        let inv = feed(&mut a, inv, 8, 8, -5.0, ramp);
        let inv = feed(&mut a, inv, 16, 8, 5.0, ramp);
        assert_eq!(a.events(), 2);
        assert!((inv.b_r() - 2.0).abs() < 1e-12 && (inv.b_l() + 3.0).abs() < 1e-12);
        // + to -: d1 steps up by 0.9 m/s^2 (the left branch gives more force than modelled
        // relative to the right): step 0.9, d = gain m_s0 step / (2 m) = 0.5; b_l moves down
        // by 0.5, b_r up by 0.5. Samples inside the blend band are skipped.
        let mut a = JumpAdaptation::new(&paper(), 1.0, 2.0);
        let inv = feed(&mut a, paper(), 0, 8, 5.0, ramp);
        let inv = feed(&mut a, inv, 8, 2, 0.01, |_| 100.0);
        let inv = feed(&mut a, inv, 10, 6, -5.0, |k| ramp(k - 2) + 0.9);
        assert_eq!(a.events(), 1);
        assert!((inv.b_l() + 3.5).abs() < 1e-9, "{inv:?}");
        assert!((inv.b_r() - 2.5).abs() < 1e-9, "{inv:?}");
        // Projection onto [2 b_l0, 0] and [0, 2 b_r0].
        let mut a = JumpAdaptation::new(&paper(), 1.0, 2.0);
        let inv = feed(&mut a, paper(), 0, 8, 5.0, |_| 0.0);
        let inv = feed(&mut a, inv, 8, 6, -5.0, |_| 1e6);
        assert_eq!((inv.b_l(), inv.b_r()), (-6.0, 4.0));
    }

    #[test]
    fn adaptation_never_lets_nan_in() {
        let mut a = JumpAdaptation::new(&paper(), 0.5, 2.0);
        let mut inv = paper();
        for k in 0..400 {
            let v = if (k / 7) % 2 == 0 { 4.0 } else { -4.0 };
            let d1 = match k % 13 {
                0 => f64::NAN,
                5 => f64::INFINITY,
                _ => (k as f64 * 0.37).sin(),
            };
            let vp = if k % 17 == 0 { f64::NAN } else { v };
            inv = a.push(&inv, vp, d1);
            assert!(inv.b_l().is_finite() && inv.b_r().is_finite(), "{k}");
            assert!(inv.b_l() <= 0.0 && inv.b_r() >= 0.0);
            assert!(inv.invert(v).is_finite());
        }
    }

    #[test]
    fn bad_parameters_are_named() {
        let cases = [
            (0.0, -3.0, 2.0, 0.05, "m"),
            (f64::NAN, -3.0, 2.0, 0.05, "m"),
            (1.8, 1.0, 2.0, 0.05, "b_l"),
            (1.8, -3.0, -1.0, 0.05, "b_r"),
            (1.8, -3.0, f64::INFINITY, 0.05, "b_r"),
            (1.8, -3.0, 2.0, 0.0, "blend"),
        ];
        for (m, l, r, b, name) in cases {
            let e = DeadZoneInverse::new(m, l, r, b).unwrap_err();
            assert_eq!(e.param, name);
        }
    }
}
