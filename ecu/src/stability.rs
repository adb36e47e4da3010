//! Discrete-time stability of the LDO-SMC gains at the ECU period.
//!
//! The check builds the closed loop of the nominal plant (eq 23 with d1 = 0 except for an
//! actuator-gain mismatch), sampled with zero-order hold at period `T`, and the discretised
//! controller of [`crate::controller::LdoSmc`] itself (the very code the ECU runs, evaluated on
//! basis vectors: the loop is linear), and requires a spectral radius below 1 for every
//! actuator-gain ratio `gamma = (k/m_s)/(k0/m_s0)` in the configured range. The car's
//! dead-zone slope gives `gamma = 1.8 * 350/390 = 1.62`, so the default range is [0.5, 2].

use crate::controller::{Controller, ControllerInput, LdoSmc, LdoSmcParams, ObserverForm};
use nalgebra::{DMatrix, Matrix3};

/// Result of a stability check.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StabilityReport {
    /// Largest spectral radius over the gain range.
    pub spectral_radius: f64,
    /// Actuator-gain ratio at which it occurs.
    pub worst_gamma: f64,
}

/// Zero-order-hold discretisation of the nominal sprung-mass model (eq 23) with input gain
/// `gamma k0 / m_s0`: returns (Phi, Gamma).
fn zoh(p: &LdoSmcParams, gamma: f64, dt: f64) -> ([[f64; 2]; 2], [f64; 2]) {
    let mut m = Matrix3::<f64>::zeros();
    m[(0, 1)] = 1.0;
    m[(1, 0)] = -p.k_s0 / p.m_s0;
    m[(1, 1)] = -p.b_s0 / p.m_s0;
    m[(1, 2)] = gamma * p.k0 / p.m_s0;
    let e = (m * dt).exp();
    (
        [[e[(0, 0)], e[(0, 1)]], [e[(1, 0)], e[(1, 1)]]],
        [e[(0, 2)], e[(1, 2)]],
    )
}

/// One closed-loop step on the state vector (form-dependent layout, see `dim`).
fn step(proto: &LdoSmc, gamma: f64, plant: &([[f64; 2]; 2], [f64; 2]), z: &[f64]) -> Vec<f64> {
    let (x1, x2) = (z[0], z[1]);
    let p = proto.params();
    let form = proto.form();
    let mut c = proto.clone();
    let v_prev = match form {
        ObserverForm::Paper => {
            c.set_internal(z[2], 0.0, 0.0);
            0.0
        }
        ObserverForm::MeasuredAccel => {
            c.set_internal(0.0, z[2], z[3]);
            z[3]
        }
        ObserverForm::MeasuredAccel2 => {
            c.set_internal(0.0, z[2], z[3]);
            c.set_rate(z[4]);
            z[3]
        }
        ObserverForm::InternalModel => {
            c.set_internal(0.0, 0.0, z[6]);
            c.set_im_state([z[2], z[3], z[4], z[5]]);
            z[6]
        }
    };
    let a = (-p.k_s0 * x1 - p.b_s0 * x2 + gamma * p.k0 * v_prev) / p.m_s0;
    let out = c.compute(&ControllerInput {
        x1,
        x2,
        accel: Some(a),
        road: None,
    });
    c.commit(out.v);
    let (phi, g) = plant;
    let nx1 = phi[0][0] * x1 + phi[0][1] * x2 + g[0] * out.v;
    let nx2 = phi[1][0] * x1 + phi[1][1] * x2 + g[1] * out.v;
    match form {
        ObserverForm::Paper => vec![nx1, nx2, c.p()],
        ObserverForm::MeasuredAccel => vec![nx1, nx2, out.d1_hat, out.v],
        ObserverForm::MeasuredAccel2 => vec![nx1, nx2, out.d1_hat, out.v, c.rate()],
        ObserverForm::InternalModel => {
            let x = c.im_state();
            vec![nx1, nx2, x[0], x[1], x[2], x[3], out.v]
        }
    }
}

/// Spectral radius of the discrete closed loop at one gain ratio.
pub fn spectral_radius(p: &LdoSmcParams, form: ObserverForm, dt: f64, gamma: f64) -> f64 {
    spectral_radius_lead(p, form, dt, gamma, 0.0, 1.0)
}

/// As [`spectral_radius`] with the type-2 observer's disturbance lead `lead` [s] and pole
/// damping `zeta`.
pub fn spectral_radius_lead(
    p: &LdoSmcParams,
    form: ObserverForm,
    dt: f64,
    gamma: f64,
    lead: f64,
    zeta: f64,
) -> f64 {
    spectral_radius_of(
        &LdoSmc::new(*p, form, dt).with_lead(lead).with_damping(zeta),
        gamma,
    )
}

/// Spectral radius of the discrete closed loop of the controller `proto` (as configured:
/// form, lead, damping, internal model) at actuator-gain ratio `gamma`.
pub fn spectral_radius_of(proto: &LdoSmc, gamma: f64) -> f64 {
    let (p, dt) = (proto.params(), proto.dt());
    let n = match proto.form() {
        ObserverForm::Paper => 3,
        ObserverForm::MeasuredAccel => 4,
        ObserverForm::MeasuredAccel2 => 5,
        ObserverForm::InternalModel => 7,
    };
    let plant = zoh(p, gamma, dt);
    let mut a = DMatrix::<f64>::zeros(n, n);
    for j in 0..n {
        let mut z = vec![0.0; n];
        z[j] = 1.0;
        let col = step(proto, gamma, &plant, &z);
        for i in 0..n {
            a[(i, j)] = col[i];
        }
    }
    if a.iter().any(|v| !v.is_finite()) {
        return f64::INFINITY;
    }
    a.complex_eigenvalues()
        .iter()
        .map(|l| l.norm())
        .fold(0.0, f64::max)
}

/// Worst spectral radius over `gamma_range` (sampled at 31 points, ends included).
pub fn check(
    p: &LdoSmcParams,
    form: ObserverForm,
    dt: f64,
    gamma_range: (f64, f64),
) -> StabilityReport {
    check_lead(p, form, dt, gamma_range, 0.0, 1.0)
}

/// As [`check`] with the type-2 observer's disturbance lead `lead` [s] and damping `zeta`.
pub fn check_lead(
    p: &LdoSmcParams,
    form: ObserverForm,
    dt: f64,
    gamma_range: (f64, f64),
    lead: f64,
    zeta: f64,
) -> StabilityReport {
    check_controller(
        &LdoSmc::new(*p, form, dt).with_lead(lead).with_damping(zeta),
        gamma_range,
    )
}

/// As [`check`] for the controller `proto` exactly as configured (the only way to check
/// [`ObserverForm::InternalModel`] with a non-default [`crate::controller::InternalModel`]).
/// With a severity schedule, every scheduled gain is checked (frozen: the schedule moves
/// over its averaging time constant, slowly against these dynamics) and the worst reported.
pub fn check_controller(proto: &LdoSmc, gamma_range: (f64, f64)) -> StabilityReport {
    let schedule = proto.internal_model_schedule();
    if schedule.is_empty() {
        return check_fixed_gain(proto, gamma_range);
    }
    let mut worst = StabilityReport {
        spectral_radius: 0.0,
        worst_gamma: 1.0,
    };
    for k in schedule {
        let mut c = proto.clone();
        c.set_im_gain(*k);
        let r = check_fixed_gain(&c, gamma_range);
        if r.spectral_radius > worst.spectral_radius || !r.spectral_radius.is_finite() {
            worst = r;
        }
    }
    worst
}

fn check_fixed_gain(proto: &LdoSmc, gamma_range: (f64, f64)) -> StabilityReport {
    let mut worst = StabilityReport {
        spectral_radius: 0.0,
        worst_gamma: 1.0,
    };
    let pts = 31;
    for i in 0..pts {
        let g = gamma_range.0 + (gamma_range.1 - gamma_range.0) * i as f64 / (pts - 1) as f64;
        let r = spectral_radius_of(proto, g);
        if r > worst.spectral_radius || !r.is_finite() {
            worst = StabilityReport {
                spectral_radius: r,
                worst_gamma: g,
            };
        }
    }
    let r = spectral_radius_of(proto, 1.0);
    if r > worst.spectral_radius {
        worst = StabilityReport {
            spectral_radius: r,
            worst_gamma: 1.0,
        };
    }
    worst
}

/// Largest observer gain w (to 0.1 %) keeping the worst spectral radius below `margin`
/// (< 1), the other gains unchanged; `None` if no w in [1, 1e7] is. Scans log-spaced values
/// (stability is lost both for a too slow observer at large gain mismatch and for wT too
/// large) and refines the upper edge by bisection.
pub fn max_stable_w(
    p: &LdoSmcParams,
    form: ObserverForm,
    dt: f64,
    gamma_range: (f64, f64),
    margin: f64,
) -> Option<f64> {
    let ok =
        |w: f64| check(&LdoSmcParams { w, ..*p }, form, dt, gamma_range).spectral_radius < margin;
    let pts = 141; // 1 .. 1e7, 20 per decade
    let w_at = |i: usize| 10f64.powf(i as f64 * 7.0 / (pts - 1) as f64);
    let best = (0..pts).rev().find(|&i| ok(w_at(i)))?;
    let (mut lo, mut hi) = (w_at(best), w_at((best + 1).min(pts - 1)));
    if lo == hi {
        return Some(lo);
    }
    while (hi - lo) > 1e-3 * lo {
        let mid = 0.5 * (lo + hi);
        if ok(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Some(lo)
}

/// Largest period [us] at which `p` is stable (bisection between 0.1 us and 1 ms), `None` if
/// not even at 0.1 us.
pub fn max_stable_period_us(p: &LdoSmcParams, form: ObserverForm, gr: (f64, f64)) -> Option<f64> {
    let ok = |us: f64| check(p, form, us * 1e-6, gr).spectral_radius < 1.0;
    let (mut lo, mut hi) = (0.1f64, 1000.0f64);
    if !ok(lo) {
        return None;
    }
    for _ in 0..40 {
        let mid = (lo * hi).sqrt();
        if ok(mid) {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Some(lo)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_fit_gains_are_stable_at_1ms() {
        for form in [ObserverForm::Paper, ObserverForm::MeasuredAccel] {
            let r = check(&LdoSmcParams::car(), form, 1e-3, (0.5, 2.0));
            assert!(r.spectral_radius < 1.0, "{form:?}: {r:?}");
        }
    }

    #[test]
    fn w_as_printed_is_unstable_at_1ms_and_stable_at_2us() {
        let p = LdoSmcParams::car_as_printed();
        let r = check(&p, ObserverForm::Paper, 1e-3, (0.5, 2.0));
        assert!(r.spectral_radius > 100.0, "{r:?}");
        let r = check(&p, ObserverForm::Paper, 2e-6, (0.5, 2.0));
        assert!(r.spectral_radius < 1.0, "{r:?}");
    }

    #[test]
    fn max_stable_w_is_near_two_over_t() {
        let w = max_stable_w(
            &LdoSmcParams::car(),
            ObserverForm::Paper,
            1e-3,
            (1.0, 1.0),
            1.0,
        )
        .unwrap();
        assert!(w > 1000.0 && w < 2100.0, "{w}");
    }
}
