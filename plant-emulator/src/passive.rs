//! Passive reproduction (v = 0): the paper's passive rows beside ours.
//!
//! Table 2 (road 1, 15 s) and Table 3 (road 2) passive rows, and Table 5 (rig, road 3).

use crate::actuator::ActuatorConfig;
use crate::metrics::{RideExtras, RideRow};
use crate::params::QuarterCarParams;
use crate::road::{RoadError, RoadSpec};
use crate::sensors::SensorConfig;
use crate::sim::{QuarterCarSim, SimError};
use serde::Serialize;

/// Table 2, passive row (road 1). Peak/RMS v are not applicable (NaN).
pub const TABLE2_PASSIVE: RideRow = RideRow {
    peak_accel_mps2: 0.5829,
    rms_accel_mps2: 0.2233,
    wrms_accel_mps2: 0.1542,
    peak_v: f64::NAN,
    rms_v: f64::NAN,
    peak_rsd: 0.0685,
    peak_rtf: 0.0528,
    rms_rtf: 0.0220,
};

/// Table 3, passive row (road 2).
pub const TABLE3_PASSIVE: RideRow = RideRow {
    peak_accel_mps2: 0.2582,
    rms_accel_mps2: 0.0800,
    wrms_accel_mps2: 0.0716,
    peak_v: f64::NAN,
    rms_v: f64::NAN,
    peak_rsd: 0.0147,
    peak_rtf: 0.0656,
    rms_rtf: 0.0168,
};

/// Table 5, passive row (rig, road 3; no WRMS column in the paper).
pub const TABLE5_PASSIVE: RideRow = RideRow {
    peak_accel_mps2: 0.2610,
    rms_accel_mps2: 0.1264,
    wrms_accel_mps2: f64::NAN,
    peak_v: f64::NAN,
    rms_v: f64::NAN,
    peak_rsd: 0.1977,
    peak_rtf: 0.0656,
    rms_rtf: 0.0437,
};

/// Duration of the paper's road-1 record (paper-notes) [s]; also used for roads 2 and 3.
pub const PAPER_RECORD_S: f64 = 15.0;

/// A failed passive run.
#[derive(Debug, thiserror::Error)]
pub enum PassiveError {
    /// Road could not be built.
    #[error(transparent)]
    Road(#[from] RoadError),
    /// Simulation could not be built.
    #[error(transparent)]
    Sim(#[from] SimError),
}

/// Run the passive car (v = 0, ideal actuator) on `road` for `duration_s` with `substeps` RK4
/// sub-steps per 1 ms cycle and return the table row and extras.
pub fn passive_row(
    params: QuarterCarParams,
    road: &RoadSpec,
    duration_s: f64,
    substeps: u32,
) -> Result<(RideRow, RideExtras), PassiveError> {
    let cycle = 1e-3;
    let mut sim = QuarterCarSim::new(
        params,
        ActuatorConfig::ideal(1.0)
            .build()
            .expect("ideal actuator is valid"),
        road.build(None)?,
        SensorConfig::ideal(),
        cycle / substeps.max(1) as f64,
    )?;
    let n = (duration_s / cycle).round() as u64;
    for _ in 0..n {
        sim.step(0.0, cycle);
    }
    Ok((sim.metrics().row(), sim.metrics().extras()))
}

/// Mean and (sample) standard deviation of each column over several rows.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct RowStats {
    /// Column means.
    pub mean: RideRow,
    /// Column standard deviations.
    pub std: RideRow,
    /// Number of rows.
    pub n: usize,
}

/// Column-wise mean and standard deviation.
pub fn row_stats(rows: &[RideRow]) -> RowStats {
    let n = rows.len().max(1) as f64;
    let mut mean = [0.0; 8];
    for r in rows {
        for (m, v) in mean.iter_mut().zip(r.as_array()) {
            *m += v / n;
        }
    }
    let mut var = [0.0; 8];
    for r in rows {
        for ((s, v), m) in var.iter_mut().zip(r.as_array()).zip(mean) {
            *s += (v - m).powi(2) / (n - 1.0).max(1.0);
        }
    }
    let from = |a: [f64; 8]| RideRow {
        peak_accel_mps2: a[0],
        rms_accel_mps2: a[1],
        wrms_accel_mps2: a[2],
        peak_v: a[3],
        rms_v: a[4],
        peak_rsd: a[5],
        peak_rtf: a[6],
        rms_rtf: a[7],
    };
    RowStats {
        mean: from(mean),
        std: from(var.map(f64::sqrt)),
        n: rows.len(),
    }
}
