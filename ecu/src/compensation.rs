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
