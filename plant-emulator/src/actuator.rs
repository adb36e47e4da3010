//! Actuator models behind one trait, eq (15): `N(v) = k v + d(v)`.
//!
//! * [`Ideal`]: `N = k v`.
//! * [`DeadZone`]: eqs (11)-(12).
//! * [`Hysteresis`]: eq (13) with the Bouc-Wen auxiliary variable of eq (14) in the corrected
//!   form of paper-notes: `d_h' = v' - gamma |v'| |d_h|^(n-1) d_h - alpha v' |d_h|^n`, d_h(0) = 0.
//! * [`DeadZoneHysteresis`]: `N = DZ(v) + mu2 d_h`, i.e. eq (15) with k = m and
//!   `d(v) = d_d + mu2 d_h` (the form the paper says stays unchanged).
//!
//! [`Actuator`] wraps any model with an optional first-order lag on the input and an optional
//! force saturation: `v_cmd -> lag -> model -> saturation -> N`.
//!
//! # How the hysteresis gets dv/dt
//! Bouc-Wen is *rate independent*: dividing eq (14) by v' gives
//! `dd_h/dv = 1 - gamma sgn(v') |d_h|^(n-1) d_h - alpha |d_h|^n`, so d_h depends only on the path
//! of v, not on its speed. We therefore integrate eq (14) *in v* ([`ActuatorModel::advance`]):
//! - a zero-order-held command jumps once per bus cycle; the jump's Dirac v' is integrated exactly
//!   over the jump (closed form for n = 1, fine RK4 in v otherwise), then d_h is held;
//! - with the first-order lag, the lag state is continuous and d_h is advanced by its increment
//!   over each integrator sub-step;
//! - on the continuous-time ("ideal") path the controller's output is continuous and d_h is
//!   advanced by its increment between sub-steps (operator splitting, error O(h) in a term that
//!   is bounded by mu2/(gamma + alpha) = 0.33 N).

use config_check::{Checker, Range};
use serde::{Deserialize, Serialize};

/// The common interface of every actuator non-linearity, eq (15).
pub trait ActuatorModel {
    /// Force N(v) \[N\] for input `v` at the current internal (hysteresis) state.
    fn force_n(&self, v: f64) -> f64;
    /// Advance the rate-independent internal state along an input path from `v_from` to `v_to`.
    fn advance(&mut self, v_from: f64, v_to: f64);
    /// The nominal gain k of eq (15) (m for dead-zone, mu1 for hysteresis).
    fn gain(&self) -> f64;
    /// Bouc-Wen auxiliary variable d_h (0 for models without hysteresis).
    fn hysteresis_state(&self) -> f64 {
        0.0
    }
    /// Return the internal state to its initial value (d_h = 0).
    fn reset(&mut self);
}

/// Ideal actuator `N = k v`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ideal {
    /// Gain k \[-\] (force units per input unit).
    pub k: f64,
}

impl ActuatorModel for Ideal {
    fn force_n(&self, v: f64) -> f64 {
        self.k * v
    }
    fn advance(&mut self, _v_from: f64, _v_to: f64) {}
    fn gain(&self) -> f64 {
        self.k
    }
    fn reset(&mut self) {}
}

/// Dead-zone, eqs (11)-(12): `N = m v + d_d` (0 inside \[b_l, b_r\], slope m outside).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeadZone {
    /// Pseudo slope m \[-\].
    pub m: f64,
    /// Left bound b_l < 0 \[input units\].
    pub b_l: f64,
    /// Right bound b_r > 0 \[input units\].
    pub b_r: f64,
}

impl DeadZone {
    /// The dead-zone term d_d of eq (12).
    pub fn d_d(&self, v: f64) -> f64 {
        if v >= self.b_r {
            -self.m * self.b_r
        } else if v <= self.b_l {
            -self.m * self.b_l
        } else {
            -self.m * v
        }
    }
}

impl ActuatorModel for DeadZone {
    fn force_n(&self, v: f64) -> f64 {
        self.m * v + self.d_d(v) // eq (11)
    }
    fn advance(&mut self, _v_from: f64, _v_to: f64) {}
    fn gain(&self) -> f64 {
        self.m
    }
    fn reset(&mut self) {}
}

/// Hysteresis, eq (13) `N = mu1 v + mu2 d_h`, d_h from the Bouc-Wen form of eq (14).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hysteresis {
    /// Stiffness ratio mu1 > 0.
    pub mu1: f64,
    /// Stiffness ratio mu2 > 0 \[N per unit d_h\].
    pub mu2: f64,
    /// Shape constant gamma > 0.
    pub gamma: f64,
    /// Shape constant alpha > 0.
    pub alpha: f64,
    /// Exponent n >= 1.
    pub n: f64,
    /// Auxiliary variable d_h (state), d_h(0) = 0.
    pub d_h: f64,
}

impl Hysteresis {
    /// Bouc-Wen bound on |d_h| for gamma + alpha > 0: `(1 / (gamma + alpha))^(1/n)`.
    pub fn d_h_bound(&self) -> f64 {
        (1.0 / (self.gamma + self.alpha)).powf(1.0 / self.n)
    }

    /// dd_h/dv of eq (14) divided by v', for the direction `s = sgn(v')`.
    fn slope(&self, d: f64, s: f64) -> f64 {
        let a = d.abs();
        1.0 - self.gamma * s * a.powf(self.n - 1.0) * d - self.alpha * a.powf(self.n)
    }

    /// Exact solution of `dd/dv = 1 - c d` over `dv >= 0` from `d0`.
    fn linear_piece(d0: f64, c: f64, dv: f64) -> f64 {
        if c.abs() < 1e-12 {
            d0 + dv
        } else {
            1.0 / c + (d0 - 1.0 / c) * (-c * dv).exp()
        }
    }

    /// Closed-form integration of the n = 1 case over an input change `dv` (either sign).
    fn advance_n1(&mut self, dv: f64) {
        // Work in u = s v (u increasing); with e = s d the equation is the same for both signs:
        // de/du = 1 - gamma e - alpha |e|, i.e. c = gamma + alpha for e >= 0, gamma - alpha below.
        let s = dv.signum();
        let mut e = s * self.d_h;
        let mut remaining = dv.abs();
        if e < 0.0 {
            let c = self.gamma - self.alpha;
            // distance in u until e reaches 0 (de/du = 1 at e = 0, so it always crosses)
            let to_zero = if c.abs() < 1e-12 {
                -e
            } else if 1.0 - c * e <= 0.0 {
                f64::INFINITY // de/du <= 0: e cannot reach 0 (outside the Bouc-Wen bound)
            } else {
                (1.0 - c * e).ln() / c
            };
            if remaining < to_zero {
                e = Self::linear_piece(e, c, remaining);
                remaining = 0.0;
            } else {
                e = 0.0;
                remaining -= to_zero;
            }
        }
        if remaining > 0.0 {
            e = Self::linear_piece(e, self.gamma + self.alpha, remaining);
        }
        self.d_h = s * e;
    }
}

impl ActuatorModel for Hysteresis {
    fn force_n(&self, v: f64) -> f64 {
        self.mu1 * v + self.mu2 * self.d_h // eq (13)
    }
    fn advance(&mut self, v_from: f64, v_to: f64) {
        let dv = v_to - v_from;
        if dv == 0.0 || !dv.is_finite() {
            return;
        }
        if (self.n - 1.0).abs() < 1e-12 {
            self.advance_n1(dv);
            return;
        }
        // General n: RK4 in v with steps of at most 0.002 (|dd/dv| <= a few for |d| <= 1).
        // Beyond 20000 steps (|dv| > 40) d_h is at its asymptote long before the end.
        let s = dv.signum();
        let steps = ((dv.abs() / 0.002).ceil() as usize).clamp(1, 20_000);
        let h = dv.abs() / steps as f64;
        let h = h.min(0.05);
        let mut d = self.d_h;
        for _ in 0..steps {
            let f = |d: f64| s * self.slope(d, s);
            let k1 = f(d);
            let k2 = f(d + 0.5 * h * k1);
            let k3 = f(d + 0.5 * h * k2);
            let k4 = f(d + h * k3);
            d += h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4);
        }
        let bound = self.d_h_bound();
        self.d_h = d.clamp(-bound, bound);
    }
    fn gain(&self) -> f64 {
        self.mu1
    }
    fn hysteresis_state(&self) -> f64 {
        self.d_h
    }
    fn reset(&mut self) {
        self.d_h = 0.0;
    }
}

/// Dead-zone plus hysteresis: `N = m v + d_d(v) + mu2 d_h(v)` (eq 15 with k = m).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeadZoneHysteresis {
    /// Dead-zone part, eqs (11)-(12).
    pub dead_zone: DeadZone,
    /// Hysteresis part; only its mu2 d_h term is used (mu1 is ignored, the slope is m).
    pub hysteresis: Hysteresis,
}

impl ActuatorModel for DeadZoneHysteresis {
    fn force_n(&self, v: f64) -> f64 {
        self.dead_zone.force_n(v) + self.hysteresis.mu2 * self.hysteresis.d_h
    }
    fn advance(&mut self, v_from: f64, v_to: f64) {
        self.hysteresis.advance(v_from, v_to);
    }
    fn gain(&self) -> f64 {
        self.dead_zone.m
    }
    fn hysteresis_state(&self) -> f64 {
        self.hysteresis.d_h
    }
    fn reset(&mut self) {
        self.hysteresis.reset();
    }
}

/// One of the models (enum dispatch keeps the integrator loop free of virtual calls).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ActuatorKind {
    /// [`Ideal`].
    Ideal(Ideal),
    /// [`DeadZone`].
    DeadZone(DeadZone),
    /// [`Hysteresis`].
    Hysteresis(Hysteresis),
    /// [`DeadZoneHysteresis`].
    DeadZoneHysteresis(DeadZoneHysteresis),
}

impl ActuatorModel for ActuatorKind {
    fn force_n(&self, v: f64) -> f64 {
        match self {
            Self::Ideal(a) => a.force_n(v),
            Self::DeadZone(a) => a.force_n(v),
            Self::Hysteresis(a) => a.force_n(v),
            Self::DeadZoneHysteresis(a) => a.force_n(v),
        }
    }
    fn advance(&mut self, v_from: f64, v_to: f64) {
        match self {
            Self::Ideal(a) => a.advance(v_from, v_to),
            Self::DeadZone(a) => a.advance(v_from, v_to),
            Self::Hysteresis(a) => a.advance(v_from, v_to),
            Self::DeadZoneHysteresis(a) => a.advance(v_from, v_to),
        }
    }
    fn gain(&self) -> f64 {
        match self {
            Self::Ideal(a) => a.gain(),
            Self::DeadZone(a) => a.gain(),
            Self::Hysteresis(a) => a.gain(),
            Self::DeadZoneHysteresis(a) => a.gain(),
        }
    }
    fn hysteresis_state(&self) -> f64 {
        match self {
            Self::Ideal(a) => a.hysteresis_state(),
            Self::DeadZone(a) => a.hysteresis_state(),
            Self::Hysteresis(a) => a.hysteresis_state(),
            Self::DeadZoneHysteresis(a) => a.hysteresis_state(),
        }
    }
    fn reset(&mut self) {
        match self {
            Self::Ideal(a) => a.reset(),
            Self::DeadZone(a) => a.reset(),
            Self::Hysteresis(a) => a.reset(),
            Self::DeadZoneHysteresis(a) => a.reset(),
        }
    }
}

/// Serializable description of an actuator (scenario files, CLI). Defaults are Table 1's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "model", rename_all = "kebab-case", deny_unknown_fields)]
pub enum ActuatorConfig {
    /// Ideal `N = k v`.
    Ideal {
        /// Gain k (Table 1: 1.8).
        #[serde(default = "default_k")]
        k: f64,
        /// Optional first-order lag time constant \[s\].
        #[serde(default)]
        lag_s: Option<f64>,
        /// Optional force saturation |N| <= limit \[N\].
        #[serde(default)]
        saturation_n: Option<f64>,
    },
    /// Dead-zone, eqs (11)-(12).
    DeadZone {
        /// Slope m (Table 1: 1.8).
        #[serde(default = "default_k")]
        m: f64,
        /// Left bound b_l (Table 1: -3).
        #[serde(default = "default_b_l")]
        b_l: f64,
        /// Right bound b_r (Table 1: 2).
        #[serde(default = "default_b_r")]
        b_r: f64,
        /// Optional first-order lag time constant \[s\].
        #[serde(default)]
        lag_s: Option<f64>,
        /// Optional force saturation |N| <= limit \[N\].
        #[serde(default)]
        saturation_n: Option<f64>,
    },
    /// Hysteresis, eqs (13)-(14).
    Hysteresis {
        /// mu1 (paper: 1.8).
        #[serde(default = "default_k")]
        mu1: f64,
        /// mu2 (Table 1: 1).
        #[serde(default = "one")]
        mu2: f64,
        /// gamma (Table 1: 2).
        #[serde(default = "two")]
        gamma: f64,
        /// alpha (Table 1: 1).
        #[serde(default = "one")]
        alpha: f64,
        /// n (Table 1: 1).
        #[serde(default = "one")]
        n: f64,
        /// Optional first-order lag time constant \[s\].
        #[serde(default)]
        lag_s: Option<f64>,
        /// Optional force saturation |N| <= limit \[N\].
        #[serde(default)]
        saturation_n: Option<f64>,
    },
    /// Dead-zone plus hysteresis.
    DeadZoneHysteresis {
        /// Slope m.
        #[serde(default = "default_k")]
        m: f64,
        /// Left bound b_l.
        #[serde(default = "default_b_l")]
        b_l: f64,
        /// Right bound b_r.
        #[serde(default = "default_b_r")]
        b_r: f64,
        /// mu2.
        #[serde(default = "one")]
        mu2: f64,
        /// gamma.
        #[serde(default = "two")]
        gamma: f64,
        /// alpha.
        #[serde(default = "one")]
        alpha: f64,
        /// n.
        #[serde(default = "one")]
        n: f64,
        /// Optional first-order lag time constant \[s\].
        #[serde(default)]
        lag_s: Option<f64>,
        /// Optional force saturation |N| <= limit \[N\].
        #[serde(default)]
        saturation_n: Option<f64>,
    },
}

fn default_k() -> f64 {
    1.8
}
fn default_b_l() -> f64 {
    -3.0
}
fn default_b_r() -> f64 {
    2.0
}
fn one() -> f64 {
    1.0
}
fn two() -> f64 {
    2.0
}

/// An actuator configuration that cannot be built (names the key, the value and the range).
pub type ActuatorError = config_check::Invalid;

impl ActuatorConfig {
    /// Table 1 dead-zone (m = 1.8, b_l = -3, b_r = 2), no lag, no saturation.
    pub fn paper_dead_zone() -> Self {
        Self::DeadZone {
            m: 1.8,
            b_l: -3.0,
            b_r: 2.0,
            lag_s: None,
            saturation_n: None,
        }
    }
    /// Table 1 hysteresis (mu1 = 1.8, mu2 = 1, gamma = 2, alpha = 1, n = 1).
    pub fn paper_hysteresis() -> Self {
        Self::Hysteresis {
            mu1: 1.8,
            mu2: 1.0,
            gamma: 2.0,
            alpha: 1.0,
            n: 1.0,
            lag_s: None,
            saturation_n: None,
        }
    }
    /// Ideal actuator with gain k.
    pub fn ideal(k: f64) -> Self {
        Self::Ideal {
            k,
            lag_s: None,
            saturation_n: None,
        }
    }

    /// Validate and build the actuator.
    pub fn build(&self) -> Result<Actuator, ActuatorError> {
        self.build_in(&Checker::new("ActuatorConfig"))
    }

    /// [`Self::build`], errors named by `c` (file and table).
    pub fn build_in(&self, c: &Checker<'_>) -> Result<Actuator, ActuatorError> {
        let hyst = |mu1: f64,
                    mu2: f64,
                    gamma: f64,
                    alpha: f64,
                    n: f64|
         -> Result<Hysteresis, ActuatorError> {
            c.f64("mu1", mu1, Range::above(0.0))?;
            c.f64("mu2", mu2, Range::at_least(0.0))?;
            c.f64("gamma", gamma, Range::above(0.0))?;
            c.f64("alpha", alpha, Range::above(0.0))?;
            c.f64("n", n, Range::at_least(1.0))?;
            Ok(Hysteresis {
                mu1,
                mu2,
                gamma,
                alpha,
                n,
                d_h: 0.0,
            })
        };
        let dz = |m: f64, b_l: f64, b_r: f64| -> Result<DeadZone, ActuatorError> {
            c.f64("m", m, Range::above(0.0))?;
            c.f64("b_l", b_l, Range::below(0.0))?;
            c.f64("b_r", b_r, Range::above(0.0))?;
            Ok(DeadZone { m, b_l, b_r })
        };
        let (kind, lag_s, saturation_n) = match *self {
            Self::Ideal {
                k,
                lag_s,
                saturation_n,
            } => {
                c.f64("k", k, Range::above(0.0))?;
                (ActuatorKind::Ideal(Ideal { k }), lag_s, saturation_n)
            }
            Self::DeadZone {
                m,
                b_l,
                b_r,
                lag_s,
                saturation_n,
            } => (
                ActuatorKind::DeadZone(dz(m, b_l, b_r)?),
                lag_s,
                saturation_n,
            ),
            Self::Hysteresis {
                mu1,
                mu2,
                gamma,
                alpha,
                n,
                lag_s,
                saturation_n,
            } => (
                ActuatorKind::Hysteresis(hyst(mu1, mu2, gamma, alpha, n)?),
                lag_s,
                saturation_n,
            ),
            Self::DeadZoneHysteresis {
                m,
                b_l,
                b_r,
                mu2,
                gamma,
                alpha,
                n,
                lag_s,
                saturation_n,
            } => (
                ActuatorKind::DeadZoneHysteresis(DeadZoneHysteresis {
                    dead_zone: dz(m, b_l, b_r)?,
                    hysteresis: hyst(m, mu2, gamma, alpha, n)?,
                }),
                lag_s,
                saturation_n,
            ),
        };
        // Absent: no lag, no saturation.
        c.optional("lag_s", lag_s, Range::above(0.0))?;
        c.optional("saturation_n", saturation_n, Range::above(0.0))?;
        Ok(Actuator {
            kind,
            lag_s,
            saturation_n,
        })
    }
}

/// The full actuator chain: `v_cmd -> optional lag -> model -> optional saturation -> N`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Actuator {
    /// The non-linearity.
    pub kind: ActuatorKind,
    /// First-order lag time constant \[s\]: `tau u' = v_cmd - u`, the model sees u.
    pub lag_s: Option<f64>,
    /// Force saturation |N| <= limit \[N\].
    pub saturation_n: Option<f64>,
}

impl Actuator {
    /// Output force \[N\] for model input `w` (the lag state if there is a lag, else v), and
    /// whether the saturation was active.
    #[inline]
    pub fn output(&self, w: f64) -> (f64, bool) {
        let f = self.kind.force_n(w);
        match self.saturation_n {
            Some(limit) if f.abs() > limit => (limit.copysign(f), true),
            _ => (f, false),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dead_zone_is_zero_inside_and_slope_m_outside() {
        let dz = DeadZone {
            m: 1.8,
            b_l: -3.0,
            b_r: 2.0,
        };
        for i in -299..199 {
            let v = i as f64 * 0.01;
            assert_eq!(dz.force_n(v), 0.0, "v = {v}");
        }
        for v in [2.0, 2.5, 10.0, 1000.0] {
            assert!((dz.force_n(v) - 1.8 * (v - 2.0)).abs() < 1e-9);
        }
        for v in [-3.0, -3.5, -10.0, -1000.0] {
            assert!((dz.force_n(v) - 1.8 * (v + 3.0)).abs() < 1e-9);
        }
        // slope m outside
        let s = (dz.force_n(11.0) - dz.force_n(10.0)) / 1.0;
        assert!((s - 1.8).abs() < 1e-12);
    }

    fn paper_hyst() -> Hysteresis {
        Hysteresis {
            mu1: 1.8,
            mu2: 1.0,
            gamma: 2.0,
            alpha: 1.0,
            n: 1.0,
            d_h: 0.0,
        }
    }

    #[test]
    fn closed_form_matches_fine_numeric_integration() {
        // n = 1 closed form vs the general RK4-in-v path with n = 1 + 1e-9 (numerically n = 1)
        let mut a = paper_hyst();
        let mut b = Hysteresis {
            n: 1.0 + 1e-9,
            ..paper_hyst()
        };
        let path = [0.0, 0.3, -0.2, 1.5, 1.2, -4.0, 0.05, 0.1];
        for w in path.windows(2) {
            a.advance(w[0], w[1]);
            b.advance(w[0], w[1]);
            // RK4 across the kink of |d_h| at 0 is O(h^2): 2e-6 at h = 0.002
            assert!((a.d_h - b.d_h).abs() < 2e-6, "{} vs {}", a.d_h, b.d_h);
        }
    }

    #[test]
    fn hysteresis_traces_closed_loop_and_stays_bounded() {
        // slow sine input, sampled finely: after the first cycle the (v, d_h) loop closes
        let mut h = paper_hyst();
        let amp = 5.0;
        let n = 4000;
        let mut prev = 0.0;
        let mut loops: Vec<Vec<(f64, f64)>> = Vec::new();
        let bound = h.d_h_bound();
        for cycle in 0..3 {
            let mut pts = Vec::new();
            for i in 0..n {
                let v = amp * (2.0 * std::f64::consts::PI * i as f64 / n as f64).sin();
                h.advance(prev, v);
                prev = v;
                assert!(
                    h.d_h.abs() <= bound + 1e-12,
                    "d_h {} beyond {}",
                    h.d_h,
                    bound
                );
                pts.push((v, h.d_h));
            }
            let _ = cycle;
            loops.push(pts);
        }
        // closed: cycle 2 equals cycle 3 point by point
        for (p, q) in loops[1].iter().zip(&loops[2]) {
            assert!((p.1 - q.1).abs() < 1e-9);
        }
        // a loop, not a line: at v = 0 rising and falling d_h differ in sign (about +-1/3)
        let rising = loops[2][0].1;
        let falling = loops[2][n / 2].1;
        assert!(
            rising > 0.3 && falling < -0.3,
            "rising {rising} falling {falling}"
        );
        // enclosed area = integral d_h dv over the loop is non-zero (dissipation)
        let area: f64 = loops[2]
            .windows(2)
            .map(|w| 0.5 * (w[0].1 + w[1].1) * (w[1].0 - w[0].0))
            .sum();
        assert!(area.abs() > 1.0, "loop area {area}");
        // bound 1/(gamma+alpha) reached, as Bouc-Wen theory says
        assert!((falling + 1.0 / 3.0).abs() < 1e-3);
    }

    #[test]
    fn hysteresis_is_rate_independent() {
        // one jump from 0 to 2 equals 1000 small steps
        let mut a = paper_hyst();
        a.advance(0.0, 2.0);
        let mut b = paper_hyst();
        for i in 0..1000 {
            b.advance(i as f64 * 0.002, (i + 1) as f64 * 0.002);
        }
        assert!((a.d_h - b.d_h).abs() < 1e-12);
    }

    #[test]
    fn general_n_stays_bounded() {
        let mut h = Hysteresis {
            n: 2.0,
            ..paper_hyst()
        };
        let mut prev = 0.0;
        for i in 0..2000 {
            let v = 3.0 * (i as f64 * 0.01).sin();
            h.advance(prev, v);
            prev = v;
            assert!(h.d_h.abs() <= h.d_h_bound() + 1e-9);
        }
    }

    #[test]
    fn config_validation_and_saturation() {
        assert!(ActuatorConfig::DeadZone {
            m: 1.8,
            b_l: 1.0,
            b_r: 2.0,
            lag_s: None,
            saturation_n: None
        }
        .build()
        .is_err());
        let a = ActuatorConfig::Ideal {
            k: 2.0,
            lag_s: None,
            saturation_n: Some(100.0),
        }
        .build()
        .unwrap();
        assert_eq!(a.output(10.0), (20.0, false));
        assert_eq!(a.output(-80.0), (-100.0, true));
        assert!(ActuatorConfig::paper_hysteresis().build().is_ok());
    }
}
