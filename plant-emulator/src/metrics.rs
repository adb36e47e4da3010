//! Ride metrics (pure): the columns of Tables 2, 3 and 5.
//!
//! * peak |x2'|, RMS x2', ISO 2631 weighted RMS (the filter W(s) of eq (18), discretised with the
//!   bilinear (trapezoidal) rule at the integrator sub-step rate, starting at rest);
//! * peak and RMS of the control input v;
//! * peak RSD xi (16) and peak / RMS RTF psi (17).
//!
//! "Peak" is the largest *signed* value for v, xi and psi and the largest magnitude for the
//! acceleration (paper-notes). RMS values are time-weighted over the whole record from t = 0.

use nalgebra::{SMatrix, SVector};
use serde::Serialize;

/// Numerator of W(s), eq (18), highest power first (s^4 .. s^0).
pub const ISO_W_NUM: [f64; 5] = [87.72, 1138.0, 11336.0, 5453.0, 5509.0];
/// Denominator of W(s), eq (18), highest power first (s^5 .. s^0).
pub const ISO_W_DEN: [f64; 6] = [1.0, 92.6854, 2549.83, 25969.0, 81057.0, 79783.0];

/// |W(j 2 pi f)| of eq (18), evaluated exactly.
pub fn iso_w_magnitude(f_hz: f64) -> f64 {
    let w = 2.0 * std::f64::consts::PI * f_hz;
    let poly = |c: &[f64]| {
        // Horner with s = j w
        let (mut re, mut im) = (0.0f64, 0.0f64);
        for &a in c {
            let (r, i) = (re * 0.0 - im * w, re * w + im * 0.0);
            re = r + a;
            im = i;
        }
        (re, im)
    };
    let (nr, ni) = poly(&ISO_W_NUM);
    let (dr, di) = poly(&ISO_W_DEN);
    ((nr * nr + ni * ni) / (dr * dr + di * di)).sqrt()
}

/// The ISO 2631 weighting filter of eq (18) in controllable canonical form, integrated with the
/// trapezoidal rule (= bilinear transform) at a fixed step.
#[derive(Debug, Clone)]
pub struct IsoWeightingFilter {
    p: SMatrix<f64, 5, 5>,
    q: SVector<f64, 5>,
    c: SVector<f64, 5>,
    x: SVector<f64, 5>,
    u_prev: f64,
    /// Step \[s\].
    pub h_s: f64,
}

impl IsoWeightingFilter {
    /// Filter for a fixed step `h_s` \[s\], at rest.
    pub fn new(h_s: f64) -> Self {
        // x' = A x + B u, y = C x; A companion of the monic denominator
        let mut a = SMatrix::<f64, 5, 5>::zeros();
        for i in 0..4 {
            a[(i, i + 1)] = 1.0;
        }
        for j in 0..5 {
            // last row: -a0 .. -a4 (den is s^5 + a4 s^4 + ... + a0)
            a[(4, j)] = -ISO_W_DEN[5 - j];
        }
        let mut b = SVector::<f64, 5>::zeros();
        b[4] = 1.0;
        let mut c = SVector::<f64, 5>::zeros();
        for j in 0..5 {
            c[j] = ISO_W_NUM[4 - j];
        }
        let half = 0.5 * h_s;
        let i5 = SMatrix::<f64, 5, 5>::identity();
        let m_inv = (i5 - a * half)
            .try_inverse()
            .expect("I - A h/2 is invertible for a stable A");
        Self {
            p: m_inv * (i5 + a * half),
            q: m_inv * b * half,
            c,
            x: SVector::zeros(),
            u_prev: 0.0,
            h_s,
        }
    }

    /// Feed the next input sample u_k (sampled every `h_s`) and return y_k.
    #[inline]
    pub fn step(&mut self, u: f64) -> f64 {
        // trapezoid: x_k = P x_{k-1} + Q (u_{k-1} + u_k)
        self.x = self.p * self.x + self.q * (self.u_prev + u);
        self.u_prev = u;
        self.c.dot(&self.x)
    }

    /// Magnitude of the discrete frequency response at `f_hz`:
    /// H(z) = C (z I - P)^-1 Q (1 + z^-1) z ... evaluated with z = e^{j w h}.
    pub fn discrete_magnitude(&self, f_hz: f64) -> f64 {
        use nalgebra::Complex;
        let w = 2.0 * std::f64::consts::PI * f_hz * self.h_s;
        let z = Complex::new(w.cos(), w.sin());
        let pc = self.p.map(|v| Complex::new(v, 0.0));
        let m = SMatrix::<Complex<f64>, 5, 5>::identity() * z - pc;
        let inv = m.try_inverse().expect("z not a pole");
        let qc = self.q.map(|v| Complex::new(v, 0.0));
        let cc = self.c.map(|v| Complex::new(v, 0.0));
        // X z = P X + Q (1 + z) U  =>  X = (zI - P)^-1 Q (1 + z) U
        let h = (cc.transpose() * inv * qc)[(0, 0)] * (Complex::new(1.0, 0.0) + z);
        h.norm()
    }
}

/// One row of Tables 2/3/5 (the paper's columns; SI units).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct RideRow {
    /// Peak |x2'| \[m/s^2\].
    pub peak_accel_mps2: f64,
    /// RMS x2' \[m/s^2\].
    pub rms_accel_mps2: f64,
    /// ISO 2631 weighted RMS x2' (eq 18) \[m/s^2\].
    pub wrms_accel_mps2: f64,
    /// Largest signed control input v \[input units, N for the car\].
    pub peak_v: f64,
    /// RMS v.
    pub rms_v: f64,
    /// Largest signed RSD xi, eq (16) \[-\].
    pub peak_rsd: f64,
    /// Largest signed RTF psi, eq (17) \[-\].
    pub peak_rtf: f64,
    /// RMS RTF psi \[-\].
    pub rms_rtf: f64,
}

impl RideRow {
    /// Column names in table order.
    pub const COLUMNS: [&'static str; 8] = [
        "peak_accel",
        "rms_accel",
        "wrms_accel",
        "peak_v",
        "rms_v",
        "peak_rsd",
        "peak_rtf",
        "rms_rtf",
    ];
    /// The row as an array in [`Self::COLUMNS`] order.
    pub fn as_array(&self) -> [f64; 8] {
        [
            self.peak_accel_mps2,
            self.rms_accel_mps2,
            self.wrms_accel_mps2,
            self.peak_v,
            self.rms_v,
            self.peak_rsd,
            self.peak_rtf,
            self.rms_rtf,
        ]
    }
}

/// Extra statistics beyond the paper's columns.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct RideExtras {
    /// Largest |xi| \[-\] (1 = rattle-space limit reached).
    pub max_abs_rsd: f64,
    /// Smallest signed psi \[-\].
    pub min_rtf: f64,
    /// Number of tyre lift-off events (transitions into the lifted state).
    pub lift_off_events: u64,
    /// Time the tyre was lifted \[s\].
    pub lifted_s: f64,
    /// Peak |N| actuator force \[N\].
    pub peak_abs_force_n: f64,
    /// Recorded duration \[s\].
    pub duration_s: f64,
}

/// Running accumulator of [`RideRow`], fed once per integrator sub-step.
#[derive(Debug, Clone)]
pub struct RideMetrics {
    iso: IsoWeightingFilter,
    h_s: f64,
    t_s: f64,
    sum_a2: f64,
    sum_aw2: f64,
    sum_v2: f64,
    sum_psi2: f64,
    row: RideRow,
    extras: RideExtras,
    lifted: bool,
    started: bool,
}

/// One sub-step sample for the metrics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MetricSample {
    /// Sprung acceleration x2' \[m/s^2\].
    pub accel_mps2: f64,
    /// Control input v.
    pub v: f64,
    /// RSD xi \[-\].
    pub rsd: f64,
    /// RTF psi \[-\].
    pub rtf: f64,
    /// Actuator force N \[N\].
    pub force_n: f64,
    /// Tyre lifted off.
    pub lifted: bool,
}

impl RideMetrics {
    /// Accumulator for samples `h_s` \[s\] apart.
    pub fn new(h_s: f64) -> Self {
        Self {
            iso: IsoWeightingFilter::new(h_s),
            h_s,
            t_s: 0.0,
            sum_a2: 0.0,
            sum_aw2: 0.0,
            sum_v2: 0.0,
            sum_psi2: 0.0,
            row: RideRow::default(),
            extras: RideExtras::default(),
            lifted: false,
            started: false,
        }
    }

    /// Sample spacing \[s\].
    pub fn h_s(&self) -> f64 {
        self.h_s
    }

    /// Add the sample at the end of one sub-step (rectangle rule over the step).
    #[inline]
    pub fn push(&mut self, s: &MetricSample) {
        let h = self.h_s;
        let aw = self.iso.step(s.accel_mps2);
        self.t_s += h;
        self.sum_a2 += s.accel_mps2 * s.accel_mps2 * h;
        self.sum_aw2 += aw * aw * h;
        self.sum_v2 += s.v * s.v * h;
        self.sum_psi2 += s.rtf * s.rtf * h;
        let r = &mut self.row;
        if !self.started {
            self.started = true;
            r.peak_v = s.v;
            r.peak_rsd = s.rsd;
            r.peak_rtf = s.rtf;
            self.extras.min_rtf = s.rtf;
        }
        r.peak_accel_mps2 = r.peak_accel_mps2.max(s.accel_mps2.abs());
        r.peak_v = r.peak_v.max(s.v);
        r.peak_rsd = r.peak_rsd.max(s.rsd);
        r.peak_rtf = r.peak_rtf.max(s.rtf);
        let e = &mut self.extras;
        e.max_abs_rsd = e.max_abs_rsd.max(s.rsd.abs());
        e.min_rtf = e.min_rtf.min(s.rtf);
        e.peak_abs_force_n = e.peak_abs_force_n.max(s.force_n.abs());
        if s.lifted {
            e.lifted_s += h;
            if !self.lifted {
                e.lift_off_events += 1;
            }
        }
        self.lifted = s.lifted;
    }

    /// The table row so far.
    pub fn row(&self) -> RideRow {
        let t = self.t_s.max(f64::MIN_POSITIVE);
        RideRow {
            rms_accel_mps2: (self.sum_a2 / t).sqrt(),
            wrms_accel_mps2: (self.sum_aw2 / t).sqrt(),
            rms_v: (self.sum_v2 / t).sqrt(),
            rms_rtf: (self.sum_psi2 / t).sqrt(),
            ..self.row
        }
    }

    /// Extra statistics so far.
    pub fn extras(&self) -> RideExtras {
        RideExtras {
            duration_s: self.t_s,
            ..self.extras
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iso_filter_matches_eq18_within_1_percent() {
        for h in [1e-3 / 4.0, 1e-3 / 10.0, 1e-3] {
            let f = IsoWeightingFilter::new(h);
            for fz in [0.5, 1.0, 2.0, 4.0, 8.0, 16.0, 32.0] {
                let exact = iso_w_magnitude(fz);
                let disc = f.discrete_magnitude(fz);
                let err = (disc / exact - 1.0).abs();
                assert!(err < 0.01, "h {h} f {fz}: {disc} vs {exact} ({err})");
            }
        }
    }

    #[test]
    fn iso_filter_time_domain_gain_matches_response() {
        // a simulated 4 Hz sine through the filter has the analytic amplitude (within 1 %)
        let h = 2.5e-4;
        let mut f = IsoWeightingFilter::new(h);
        let fz = 4.0;
        let (mut sum, mut n) = (0.0, 0);
        for k in 0..(40.0 / h) as usize {
            let t = k as f64 * h;
            let y = f.step((2.0 * std::f64::consts::PI * fz * t).sin());
            if t > 20.0 {
                sum += y * y;
                n += 1;
            }
        }
        let amp = (2.0 * sum / n as f64).sqrt();
        assert!((amp / iso_w_magnitude(fz) - 1.0).abs() < 0.01, "{amp}");
    }

    #[test]
    fn eq18_reference_values() {
        // W peaks in the 4-8 Hz band (ISO 2631 Wk), and DC gain is 5509 / 79783
        assert!((iso_w_magnitude(1e-6) - 5509.0 / 79783.0).abs() < 1e-6);
        assert!(iso_w_magnitude(6.0) > iso_w_magnitude(0.5));
        assert!(iso_w_magnitude(6.0) > iso_w_magnitude(32.0));
    }

    #[test]
    fn accumulator_peaks_and_rms() {
        let mut m = RideMetrics::new(0.5);
        for (a, v) in [(1.0, -5.0), (-3.0, -2.0), (2.0, -4.0), (0.0, -1.0)] {
            m.push(&MetricSample {
                accel_mps2: a,
                v,
                rsd: v / 10.0,
                rtf: -0.1,
                force_n: 0.0,
                lifted: false,
            });
        }
        let r = m.row();
        assert_eq!(r.peak_accel_mps2, 3.0);
        assert_eq!(r.peak_v, -1.0); // signed max, not magnitude
        assert_eq!(r.peak_rsd, -0.1);
        assert!((r.rms_accel_mps2 - (14.0f64 / 4.0).sqrt()).abs() < 1e-12);
        assert!((r.rms_rtf - 0.1).abs() < 1e-12);
    }
}
