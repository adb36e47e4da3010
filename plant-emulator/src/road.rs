//! Road profiles z_r(t) with a consistent road velocity dz_r(t) (the tyre damper of eq (9)
//! needs both).
//!
//! * `bump-dip`: road 1, eq (45), with its analytic derivative.
//! * `iso-a` .. `iso-h`: ISO 8608 classes through the shaping filter (46),
//!   `dz_r = -delta V z_r + w(t)`, w white with intensity `q = pi Phi0 V` (m^2/s^3), which gives
//!   z_r the one-sided spatial PSD `Phi0 / (Omega^2 + delta^2)` (Omega in rad/m, ISO 8608 with
//!   Omega0 = 1 rad/m; class C Phi0 = 16e-6 m^3, x4 per class). Road 2 of the paper: class C,
//!   delta = 0.127, V = 30 m/s: about 14 mm RMS.
//! * `paper-road-2`: the same filter with the intensity divided by [`PAPER_ROAD2_INTENSITY_DIVISOR`]
//!   (calibrated to Table 3's passive row, paper-notes).
//! * `rig-3`: road 1 scaled by [`RIG_ROAD3_SCALE`] (road 3 of the rig, Fig. 12).
//! * `sine`: a linear sine sweep. `csv:FILE`: (t, z_r) samples, linearly interpolated.
//!
//! The random roads are sampled exactly (the discretised Ornstein-Uhlenbeck transition) at knots
//! `knot_dt_s` apart (default 1 ms) and linearly interpolated; dz_r is the slope between knots,
//! so z_r is exactly the integral of dz_r. (dz_r of a white-noise-driven filter has no finite
//! variance; its size depends on the knot spacing, which is stated with the road.)

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Road 3 (rig) = road 1 x this scale. Table 5: the LDO-SMC rows hold the sprung mass nearly
/// still, so peak RSD ~ peak road / x_r: 0.6746 x 0.038 m = 25.6 mm, against road 1's peak of
/// 0.1012 m (0.6749 x 0.15 m) -> 0.253; we use 0.25.
pub const RIG_ROAD3_SCALE: f64 = 0.25;

/// `paper-road-2` divides the standard white-noise intensity q = pi Phi0 V by this factor
/// (noise amplitude x 1/sqrt(219) = 0.0676). Calibrated so that the mean passive RMS sprung
/// acceleration over seeds 0..20 (15 s, `car` preset) equals Table 3's 0.0800 m/s^2 (divisor
/// 200 gave 0.0837; RMS scales with sqrt(intensity)); see `plant-emulator passive-table`.
pub const PAPER_ROAD2_INTENSITY_DIVISOR: f64 = 219.0;

/// The road under the tyre at one instant.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct RoadSample {
    /// Road height z_r \[m\].
    pub z_m: f64,
    /// Road velocity dz_r/dt \[m/s\].
    pub dz_mps: f64,
}

/// Road velocity below which the road counts as still [m/s].
pub const STILL_MPS: f64 = 1e-6;
/// How long the road must be still before the plant reports itself stationary [us].
pub const STILL_FOR_US: u64 = 1_000_000;

/// Whether the road input has been still (|dz_r| < [`STILL_MPS`]) for [`STILL_FOR_US`]: the
/// car stands, or rolls on a flat stretch, so only the actuator moves the body
/// (PlantStatus.FlagStationary).
#[derive(Debug, Clone, Copy, Default)]
pub struct Stillness {
    still_since_us: Option<u64>,
}

impl Stillness {
    /// One road sample at `now_us`; returns whether the plant is stationary.
    pub fn on_sample(&mut self, dz_mps: f64, now_us: u64) -> bool {
        if dz_mps.abs() < STILL_MPS {
            let since = *self.still_since_us.get_or_insert(now_us);
            now_us.saturating_sub(since) >= STILL_FOR_US
        } else {
            self.still_since_us = None;
            false
        }
    }
}

/// A road profile. `sample` may be called with times that go back by at most one integrator
/// step (RK4 stages), otherwise with non-decreasing time.
pub trait Road: Send {
    /// Road height and velocity at time `t_s` \[s\].
    fn sample(&mut self, t_s: f64) -> RoadSample;
}

/// Road 1, eq (45): bump (3.5-6.5 s, 0.1 m) and dip (8.5-11.5 s) plus
/// d(t) = 0.002 sin(2 pi t) + 0.002 sin(7.5 pi t), all multiplied by `scale`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BumpDip {
    /// Scale factor on the whole profile (1 for road 1, [`RIG_ROAD3_SCALE`] for road 3).
    pub scale: f64,
}

impl BumpDip {
    /// Pure evaluation of eq (45) and its time derivative.
    pub fn eval(&self, t: f64) -> RoadSample {
        let (s1, c1) = (W1 * t).sin_cos();
        let (s2, c2) = (W2 * t).sin_cos();
        self.eval_with(t, [s1, c1, s2, c2])
    }

    /// Eq (45) with the sines and cosines of d(t) given: `[sin w1 t, cos w1 t, sin w2 t, cos w2 t]`.
    fn eval_with(&self, t: f64, sc: [f64; 4]) -> RoadSample {
        let (a, b) = (0.0592, 0.1332);
        // (z, dz) of the cubic pieces; t_i as defined under eq (45)
        let (z, dz) = if (3.5..5.0).contains(&t) {
            let u = t - 3.5;
            (-a * u.powi(3) + b * u * u, -3.0 * a * u * u + 2.0 * b * u)
        } else if (5.0..6.5).contains(&t) {
            let u = t - 6.5;
            (a * u.powi(3) + b * u * u, 3.0 * a * u * u + 2.0 * b * u)
        } else if (8.5..10.0).contains(&t) {
            let u = t - 8.5;
            (a * u.powi(3) - b * u * u, 3.0 * a * u * u - 2.0 * b * u)
        } else if (10.0..11.5).contains(&t) {
            let u = t - 11.5;
            (-a * u.powi(3) - b * u * u, -3.0 * a * u * u - 2.0 * b * u)
        } else {
            (0.0, 0.0)
        };
        let [s1, c1, s2, c2] = sc;
        let d = 0.002 * s1 + 0.002 * s2;
        let dd = 0.002 * W1 * c1 + 0.002 * W2 * c2;
        RoadSample {
            z_m: self.scale * (z + d),
            dz_mps: self.scale * (dz + dd),
        }
    }
}

/// d(t) angular frequencies of eq (45) [rad/s].
const W1: f64 = 2.0 * PI;
const W2: f64 = 7.5 * PI;

/// Road 1 as a [`Road`] with a speed-up: the integrator asks for times a constant step apart,
/// so the sines of d(t) are advanced by rotation (angle addition) instead of `sin_cos` calls,
/// re-anchored with a direct evaluation every 256 steps (difference < 1e-13 m, tested).
#[derive(Debug, Clone)]
pub struct BumpDipRoad {
    profile: BumpDip,
    last_t: f64,
    last_sc: [f64; 4],
    step: f64,
    rot: [f64; 4],
    since_anchor: u32,
}

impl BumpDipRoad {
    /// Road 1 scaled by `scale`.
    pub fn new(scale: f64) -> Self {
        Self {
            profile: BumpDip { scale },
            last_t: f64::NAN,
            last_sc: [0.0; 4],
            step: f64::NAN,
            rot: [0.0; 4],
            since_anchor: 0,
        }
    }
}

impl Road for BumpDipRoad {
    fn sample(&mut self, t: f64) -> RoadSample {
        let dt = t - self.last_t;
        let sc = if dt == 0.0 {
            self.last_sc
        } else if (dt - self.step).abs() <= 1e-12 && self.since_anchor < 256 {
            // rotate by the known step: sin(x + d) = sin x cos d + cos x sin d
            let [s1, c1, s2, c2] = self.last_sc;
            let [sd1, cd1, sd2, cd2] = self.rot;
            self.since_anchor += 1;
            [
                s1 * cd1 + c1 * sd1,
                c1 * cd1 - s1 * sd1,
                s2 * cd2 + c2 * sd2,
                c2 * cd2 - s2 * sd2,
            ]
        } else {
            if dt.is_finite() && dt > 0.0 && (dt - self.step).abs() > 1e-12 {
                let (sd1, cd1) = (W1 * dt).sin_cos();
                let (sd2, cd2) = (W2 * dt).sin_cos();
                self.step = dt;
                self.rot = [sd1, cd1, sd2, cd2];
            }
            self.since_anchor = 0;
            let (s1, c1) = (W1 * t).sin_cos();
            let (s2, c2) = (W2 * t).sin_cos();
            [s1, c1, s2, c2]
        };
        self.last_t = t;
        self.last_sc = sc;
        self.profile.eval_with(t, sc)
    }
}

impl Road for BumpDip {
    fn sample(&mut self, t_s: f64) -> RoadSample {
        self.eval(t_s)
    }
}

/// ISO 8608 shaping-filter road, eq (46), sampled exactly at knots and linearly interpolated.
#[derive(Debug, Clone)]
pub struct IsoShapingRoad {
    a_per_s: f64,
    knot_dt_s: f64,
    phi: f64,
    noise_std_m: f64,
    rng: ChaCha8Rng,
    /// knot index of `z0`
    k: u64,
    z0: f64,
    z1: f64,
}

/// Parameters of the shaping filter (46).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IsoParams {
    /// Phi0 \[m^3\] (PSD at Omega0 = 1 rad/m; class C = 16e-6).
    pub phi0_m3: f64,
    /// delta \[rad/m\] (paper: 0.127).
    pub delta_per_m: f64,
    /// Vehicle speed V \[m/s\] (paper: 30).
    pub speed_mps: f64,
    /// White-noise intensity = pi Phi0 V / this divisor (1 = standard ISO).
    pub intensity_divisor: f64,
    /// Knot spacing of the sampled road \[s\].
    pub knot_dt_s: f64,
    /// RNG seed.
    pub seed: u64,
}

impl IsoParams {
    /// ISO 8608 class ('A'..='H') with the paper's delta = 0.127, V = 30 m/s, standard intensity.
    pub fn class(class: char, seed: u64) -> Option<Self> {
        let idx = "ABCDEFGH".find(class.to_ascii_uppercase())? as i32;
        Some(Self {
            phi0_m3: 16e-6 * 4f64.powi(idx - 2),
            delta_per_m: 0.127,
            speed_mps: 30.0,
            intensity_divisor: 1.0,
            knot_dt_s: 1e-3,
            seed,
        })
    }
    /// Paper road 2: class C with the intensity divided by [`PAPER_ROAD2_INTENSITY_DIVISOR`].
    pub fn paper_road_2(seed: u64) -> Self {
        Self {
            intensity_divisor: PAPER_ROAD2_INTENSITY_DIVISOR,
            ..Self::class('C', seed).expect("class C exists")
        }
    }
    /// White-noise intensity q \[m^2/s^3\].
    pub fn intensity_m2_per_s3(&self) -> f64 {
        PI * self.phi0_m3 * self.speed_mps / self.intensity_divisor
    }
    /// Stationary RMS road height \[m\]: sqrt(q / (2 delta V)).
    pub fn stationary_rms_m(&self) -> f64 {
        (self.intensity_m2_per_s3() / (2.0 * self.delta_per_m * self.speed_mps)).sqrt()
    }
}

impl IsoShapingRoad {
    /// Build the road (z_r(0) = 0, the filter starting at rest). Parameters must be validated by
    /// [`RoadSpec::build`] (positive, finite).
    pub fn new(p: &IsoParams) -> Self {
        let a = p.delta_per_m * p.speed_mps;
        let q = p.intensity_m2_per_s3();
        let phi = (-a * p.knot_dt_s).exp();
        // exact OU transition variance over one knot
        let var = q * (1.0 - phi * phi) / (2.0 * a);
        let mut rng = ChaCha8Rng::seed_from_u64(p.seed);
        let n: f64 = StandardNormal.sample(&mut rng);
        let z1 = var.sqrt() * n;
        Self {
            a_per_s: a,
            knot_dt_s: p.knot_dt_s,
            phi,
            noise_std_m: var.sqrt(),
            rng,
            k: 0,
            z0: 0.0,
            z1,
        }
    }
    /// Filter pole delta V \[1/s\].
    pub fn pole_per_s(&self) -> f64 {
        self.a_per_s
    }
    fn advance_knot(&mut self) {
        let n: f64 = StandardNormal.sample(&mut self.rng);
        self.z0 = self.z1;
        self.z1 = self.phi * self.z1 + self.noise_std_m * n;
        self.k += 1;
    }
}

impl Road for IsoShapingRoad {
    fn sample(&mut self, t_s: f64) -> RoadSample {
        let t = t_s.max(0.0);
        // segment index; the small epsilon keeps a knot time inside the segment it ends
        let seg = ((t / self.knot_dt_s) - 1e-9).floor().max(0.0) as u64;
        while self.k < seg {
            self.advance_knot();
        }
        let t0 = self.k as f64 * self.knot_dt_s;
        let slope = (self.z1 - self.z0) / self.knot_dt_s;
        RoadSample {
            z_m: self.z0 + slope * (t - t0),
            dz_mps: slope,
        }
    }
}

/// Linear sine sweep z = A sin(2 pi (f0 t + (f1 - f0) t^2 / (2 T))).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SineSweep {
    /// Amplitude A \[m\].
    pub amplitude_m: f64,
    /// Start frequency f0 \[Hz\].
    pub f0_hz: f64,
    /// End frequency f1 \[Hz\], reached at `sweep_s`.
    pub f1_hz: f64,
    /// Sweep duration T \[s\]; after T the frequency stays at f1.
    pub sweep_s: f64,
}

impl Default for SineSweep {
    fn default() -> Self {
        Self {
            amplitude_m: 0.005,
            f0_hz: 0.5,
            f1_hz: 20.0,
            sweep_s: 15.0,
        }
    }
}

impl Road for SineSweep {
    fn sample(&mut self, t_s: f64) -> RoadSample {
        let k = (self.f1_hz - self.f0_hz) / self.sweep_s;
        let (phase, f) = if t_s <= self.sweep_s {
            (
                2.0 * PI * (self.f0_hz * t_s + 0.5 * k * t_s * t_s),
                self.f0_hz + k * t_s,
            )
        } else {
            let p_end = 2.0 * PI * (self.f0_hz * self.sweep_s + 0.5 * k * self.sweep_s.powi(2));
            (
                p_end + 2.0 * PI * self.f1_hz * (t_s - self.sweep_s),
                self.f1_hz,
            )
        };
        let (s, c) = phase.sin_cos();
        RoadSample {
            z_m: self.amplitude_m * s,
            dz_mps: self.amplitude_m * 2.0 * PI * f * c,
        }
    }
}

/// A road read from a CSV file of (t \[s\], z_r \[m\]), linearly interpolated; before the first
/// sample it holds the first height, after the last the last height (dz_r = 0 there).
#[derive(Debug, Clone)]
pub struct CsvRoad {
    t: Vec<f64>,
    z: Vec<f64>,
    idx: usize,
}

/// A road that cannot be built.
#[derive(Debug, Error)]
pub enum RoadError {
    /// Unknown road name.
    #[error("unknown road `{0}`: allowed are bump-dip, paper-road-2, iso-a .. iso-h, rig-3, sine, csv:FILE")]
    UnknownName(String),
    /// CSV file could not be read.
    #[error("road file {path}: {source}")]
    Io {
        /// File.
        path: PathBuf,
        /// Cause.
        source: std::io::Error,
    },
    /// CSV content is invalid.
    #[error("road file {path}, line {line}: {what}")]
    Csv {
        /// File.
        path: PathBuf,
        /// 1-based line number (0 = whole file).
        line: usize,
        /// What is wrong.
        what: String,
    },
    /// A numeric road parameter is invalid.
    #[error("road parameter `{name}` = {value} is invalid: {allowed}")]
    Invalid {
        /// Parameter name.
        name: &'static str,
        /// Offending value.
        value: f64,
        /// What is allowed.
        allowed: &'static str,
    },
}

impl CsvRoad {
    /// Parse CSV text: optional header line, then `t,z` rows with strictly increasing t.
    pub fn parse(text: &str, path: &Path) -> Result<Self, RoadError> {
        let err = |line: usize, what: String| RoadError::Csv {
            path: path.to_path_buf(),
            line,
            what,
        };
        let (mut t, mut z) = (Vec::new(), Vec::new());
        for (i, raw) in text.lines().enumerate() {
            let line = raw.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let fields: Vec<&str> = line.split(',').map(str::trim).collect();
            if fields.len() != 2 {
                return Err(err(
                    i + 1,
                    format!("expected 2 columns `t,z_r`, found {}", fields.len()),
                ));
            }
            let parsed = (fields[0].parse::<f64>(), fields[1].parse::<f64>());
            let (ti, zi) = match parsed {
                (Ok(a), Ok(b)) => (a, b),
                _ if t.is_empty() && i == 0 => continue, // header
                _ => {
                    return Err(err(
                        i + 1,
                        format!("`{line}` is not two numbers (t [s], z_r [m])"),
                    ))
                }
            };
            if !ti.is_finite() || !zi.is_finite() {
                return Err(err(i + 1, format!("non-finite value in `{line}`")));
            }
            if let Some(&last) = t.last() {
                if ti <= last {
                    return Err(err(
                        i + 1,
                        format!("time {ti} s is not after the previous {last} s"),
                    ));
                }
            }
            t.push(ti);
            z.push(zi);
        }
        if t.len() < 2 {
            return Err(err(
                0,
                format!("need at least 2 samples, found {}", t.len()),
            ));
        }
        Ok(Self { t, z, idx: 0 })
    }

    /// Read and parse a CSV file.
    pub fn from_file(path: &Path) -> Result<Self, RoadError> {
        let text = std::fs::read_to_string(path).map_err(|source| RoadError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(&text, path)
    }
}

impl Road for CsvRoad {
    fn sample(&mut self, t_s: f64) -> RoadSample {
        let n = self.t.len();
        if t_s <= self.t[0] {
            return RoadSample {
                z_m: self.z[0],
                dz_mps: 0.0,
            };
        }
        if t_s >= self.t[n - 1] {
            return RoadSample {
                z_m: self.z[n - 1],
                dz_mps: 0.0,
            };
        }
        while self.idx > 0 && self.t[self.idx] > t_s {
            self.idx -= 1;
        }
        while self.t[self.idx + 1] < t_s {
            self.idx += 1;
        }
        let i = self.idx;
        let slope = (self.z[i + 1] - self.z[i]) / (self.t[i + 1] - self.t[i]);
        RoadSample {
            z_m: self.z[i] + slope * (t_s - self.t[i]),
            dz_mps: slope,
        }
    }
}

/// A road as named on the CLI or in a scenario file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum RoadSpec {
    /// Road 1, eq (45).
    BumpDip {
        /// Scale on the whole profile (1 = road 1).
        #[serde(default = "one")]
        scale: f64,
    },
    /// ISO 8608 shaping filter (46) with explicit parameters.
    Iso(IsoParams),
    /// Linear sine sweep.
    Sine(SineSweep),
    /// (t, z_r) samples from a CSV file.
    Csv {
        /// Path of the file.
        path: PathBuf,
    },
}

fn one() -> f64 {
    1.0
}

impl RoadSpec {
    /// Parse a CLI name: `bump-dip`, `paper-road-2`, `iso-a`..`iso-h`, `rig-3`, `sine`,
    /// `csv:FILE`. `seed` is used by the random roads.
    pub fn from_name(name: &str, seed: u64) -> Result<Self, RoadError> {
        let lower = name.to_ascii_lowercase();
        if let Some(path) = name.strip_prefix("csv:") {
            return Ok(Self::Csv {
                path: PathBuf::from(path),
            });
        }
        match lower.as_str() {
            "bump-dip" | "road1" | "road-1" => Ok(Self::BumpDip { scale: 1.0 }),
            "rig-3" | "road3" | "road-3" => Ok(Self::BumpDip {
                scale: RIG_ROAD3_SCALE,
            }),
            "paper-road-2" => Ok(Self::Iso(IsoParams::paper_road_2(seed))),
            "sine" => Ok(Self::Sine(SineSweep::default())),
            s if s.len() == 5 && s.starts_with("iso-") => {
                let c = s.chars().nth(4).unwrap_or('?');
                IsoParams::class(c, seed)
                    .map(Self::Iso)
                    .ok_or_else(|| RoadError::UnknownName(name.to_string()))
            }
            _ => Err(RoadError::UnknownName(name.to_string())),
        }
    }

    /// Validate and build the road. CSV paths are resolved against `base_dir` when relative.
    pub fn build(&self, base_dir: Option<&Path>) -> Result<Box<dyn Road>, RoadError> {
        let pos = |name: &'static str, value: f64| -> Result<(), RoadError> {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(RoadError::Invalid {
                    name,
                    value,
                    allowed: "a finite number > 0",
                })
            }
        };
        Ok(match self {
            Self::BumpDip { scale } => {
                if !scale.is_finite() {
                    return Err(RoadError::Invalid {
                        name: "scale",
                        value: *scale,
                        allowed: "a finite number",
                    });
                }
                Box::new(BumpDipRoad::new(*scale))
            }
            Self::Iso(p) => {
                pos("phi0_m3", p.phi0_m3)?;
                pos("delta_per_m", p.delta_per_m)?;
                pos("speed_mps", p.speed_mps)?;
                pos("intensity_divisor", p.intensity_divisor)?;
                pos("knot_dt_s", p.knot_dt_s)?;
                Box::new(IsoShapingRoad::new(p))
            }
            Self::Sine(s) => {
                if !(s.amplitude_m.is_finite() && s.amplitude_m >= 0.0) {
                    return Err(RoadError::Invalid {
                        name: "amplitude_m",
                        value: s.amplitude_m,
                        allowed: "a finite number >= 0",
                    });
                }
                pos("f0_hz", s.f0_hz)?;
                pos("f1_hz", s.f1_hz)?;
                pos("sweep_s", s.sweep_s)?;
                Box::new(*s)
            }
            Self::Csv { path } => {
                let full = match base_dir {
                    Some(dir) if path.is_relative() => dir.join(path),
                    _ => path.clone(),
                };
                Box::new(CsvRoad::from_file(&full)?)
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn check_velocity_consistency(road: &mut dyn Road, t_end: f64, n: usize, tol: f64) {
        // z(t_end) - z(0) == integral of dz (trapezoid on a fine grid)
        let h = t_end / n as f64;
        let mut integral = 0.0;
        let z0 = road.sample(0.0).z_m;
        // midpoint rule: exact for the piecewise-constant dz of the sampled random roads
        for i in 0..n {
            integral += road.sample((i as f64 + 0.5) * h).dz_mps * h;
        }
        let prev = road.sample(t_end);
        let dz_total = prev.z_m - z0;
        assert!(
            (integral - dz_total).abs() < tol,
            "integral {integral} vs {dz_total}"
        );
    }

    #[test]
    fn bump_dip_matches_eq45_and_velocity() {
        let r = BumpDip { scale: 1.0 };
        // bump top at t = 5 s: 0.0999 m + d(5) (= 0 + 0.002 sin(37.5 pi))
        let z5 = r.eval(5.0).z_m;
        let expect = -0.0592 * 1.5f64.powi(3) + 0.1332 * 2.25 + 0.002 * (37.5 * PI).sin();
        assert!((z5 - expect).abs() < 1e-12);
        // continuity at the piece boundaries
        for tb in [3.5, 5.0, 6.5, 8.5, 10.0, 11.5] {
            let a = r.eval(tb - 1e-9).z_m;
            let b = r.eval(tb + 1e-9).z_m;
            assert!((a - b).abs() < 1e-7, "jump at {tb}");
        }
        // initial road velocity 0.002 (2 pi + 7.5 pi) = 0.0597 m/s (paper-notes)
        assert!((r.eval(0.0).dz_mps - 0.002 * 9.5 * PI).abs() < 1e-12);
        check_velocity_consistency(&mut BumpDip { scale: 1.0 }, 15.0, 200_000, 1e-6);
    }

    #[test]
    fn iso_road_velocity_consistent_and_rms_as_theory() {
        let p = IsoParams::class('C', 7).unwrap();
        assert!((p.intensity_m2_per_s3() - 1.508e-3).abs() < 1e-5);
        assert!((p.stationary_rms_m() - 0.01407).abs() < 1e-4);
        check_velocity_consistency(&mut IsoShapingRoad::new(&p), 3.0, 300_000, 1e-9);
        // long-run RMS within 10 % of theory (correlation time 1/(delta V) = 0.26 s; 400 s run)
        let mut r = IsoShapingRoad::new(&p);
        let n = 400_000;
        let mut sum = 0.0;
        for i in 0..n {
            sum += r.sample(i as f64 * 1e-3).z_m.powi(2);
        }
        let rms = (sum / n as f64).sqrt();
        assert!((rms / p.stationary_rms_m() - 1.0).abs() < 0.1, "rms {rms}");
        // same seed, same road; other seed, other road
        let mut a = IsoShapingRoad::new(&p);
        let mut b = IsoShapingRoad::new(&p);
        let mut c = IsoShapingRoad::new(&IsoParams { seed: 8, ..p });
        assert_eq!(a.sample(1.234), b.sample(1.234));
        assert_ne!(a.sample(2.0), c.sample(2.0));
    }

    #[test]
    fn rotating_road1_equals_direct_evaluation() {
        let direct = BumpDip { scale: 1.0 };
        let mut fast = BumpDipRoad::new(1.0);
        let h = 2.5e-4;
        let mut worst: f64 = 0.0;
        for n in 0..60_000u64 {
            // the integrator's pattern: t0, t0 + h/2, t0 + h
            for t in [n as f64 * h, n as f64 * h + 0.5 * h] {
                let a = direct.eval(t);
                let b = fast.sample(t);
                worst = worst
                    .max((a.z_m - b.z_m).abs())
                    .max((a.dz_mps - b.dz_mps).abs() * 1e-2);
            }
        }
        assert!(worst < 1e-13, "worst difference {worst}");
        // arbitrary times fall back to direct evaluation
        assert_eq!(fast.sample(3.3).z_m, direct.eval(3.3).z_m);
    }

    #[test]
    fn classes_scale_by_four() {
        let a = IsoParams::class('A', 0).unwrap().phi0_m3;
        let c = IsoParams::class('c', 0).unwrap().phi0_m3;
        let h = IsoParams::class('H', 0).unwrap().phi0_m3;
        assert!((c - 16e-6).abs() < 1e-18 && (c / a - 16.0).abs() < 1e-9);
        assert!((h / c - 1024.0).abs() < 1e-9);
        assert!(IsoParams::class('I', 0).is_none());
    }

    #[test]
    fn names_parse() {
        for n in [
            "bump-dip",
            "paper-road-2",
            "iso-a",
            "iso-h",
            "rig-3",
            "sine",
            "csv:x.csv",
        ] {
            RoadSpec::from_name(n, 1).unwrap();
        }
        assert!(RoadSpec::from_name("iso-z", 1).is_err());
        assert!(RoadSpec::from_name("gravel", 1).is_err());
    }

    #[test]
    fn csv_road_interpolates_and_reports_errors() {
        let p = Path::new("r.csv");
        let mut r = CsvRoad::parse("t,z_r\n0,0\n1,0.1\n2,0\n", p).unwrap();
        let s = r.sample(0.5);
        assert!((s.z_m - 0.05).abs() < 1e-12 && (s.dz_mps - 0.1).abs() < 1e-12);
        let s = r.sample(1.5);
        assert!((s.z_m - 0.05).abs() < 1e-12 && (s.dz_mps + 0.1).abs() < 1e-12);
        assert_eq!(r.sample(5.0).z_m, 0.0);
        let e = CsvRoad::parse("0,0\n1,x\n", p).unwrap_err().to_string();
        assert!(e.contains("line 2"), "{e}");
        let e = CsvRoad::parse("0,0\n0,1\n", p).unwrap_err().to_string();
        assert!(e.contains("not after"), "{e}");
        assert!(CsvRoad::parse("0,0\n", p).is_err());
        assert!(CsvRoad::from_file(Path::new("/nonexistent/road.csv")).is_err());
    }

    #[test]
    fn sine_velocity_consistent() {
        check_velocity_consistency(&mut SineSweep::default(), 20.0, 2_000_000, 1e-5);
    }
}
