//! Passive reproduction (v = 0): the paper's passive rows beside ours.
//!
//! Table 2 (road 1, 15 s) and Table 3 (road 2) passive rows, and Table 5 (rig, road 3).

use crate::actuator::ActuatorConfig;
use crate::metrics::{RideExtras, RideRow};
use crate::paper;
use crate::params::QuarterCarParams;
use crate::road::{RoadError, RoadSpec};
use crate::sensors::SensorConfig;
use crate::sim::{QuarterCarSim, SimError};
use serde::Serialize;

/// Table 2, passive row (road 1). Peak/RMS v are not applicable (NaN).
pub const TABLE2_PASSIVE: RideRow = paper::TABLE2[0].ride_row();

/// Table 3, passive row (road 2).
pub const TABLE3_PASSIVE: RideRow = paper::TABLE3[0].ride_row();

/// Table 5, passive row (rig, road 3; no WRMS column in the paper).
pub const TABLE5_PASSIVE: RideRow = paper::TABLE5[0].ride_row();

/// Duration of the paper's road-1 record (paper-notes) \[s\]; also used for roads 2 and 3.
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

/// One printed comparison line.
#[derive(Debug, Clone, Serialize)]
pub struct TableLine {
    /// What was run.
    pub label: String,
    /// Our row (mean over seeds for random roads).
    pub ours: RideRow,
    /// Spread (standard deviation over seeds), if random.
    pub spread: Option<RideRow>,
}

/// One block of the passive comparison: a paper row and our runs beside it.
#[derive(Debug, Clone, Serialize)]
pub struct TableBlock {
    /// Title (which table).
    pub title: String,
    /// The paper's passive row.
    pub paper: RideRow,
    /// Our lines.
    pub lines: Vec<TableLine>,
    /// Why columns differ by more than 10 %.
    pub notes: Vec<String>,
}

fn seeds_line(
    label: &str,
    params: QuarterCarParams,
    spec: impl Fn(u64) -> RoadSpec,
    seeds: u64,
    substeps: u32,
) -> Result<TableLine, PassiveError> {
    let mut rows = Vec::new();
    for s in 0..seeds {
        rows.push(passive_row(params, &spec(s), PAPER_RECORD_S, substeps)?.0);
    }
    let st = row_stats(&rows);
    Ok(TableLine {
        label: format!("{label} ({seeds} seeds)"),
        ours: st.mean,
        spread: Some(st.std),
    })
}

/// Run every passive comparison (Tables 2, 3, 5) with `seeds` seeds for the random roads.
pub fn passive_tables(seeds: u64, substeps: u32) -> Result<Vec<TableBlock>, PassiveError> {
    use crate::road::IsoParams;
    let road1 = RoadSpec::from_name("bump-dip", 0)?;
    let one = |label: &str, p: QuarterCarParams, r: &RoadSpec| -> Result<TableLine, PassiveError> {
        Ok(TableLine {
            label: label.to_string(),
            ours: passive_row(p, r, PAPER_RECORD_S, substeps)?.0,
            spread: None,
        })
    };
    Ok(vec![
        TableBlock {
            title: "Table 2 passive, road 1 (bump-dip, 15 s)".into(),
            paper: TABLE2_PASSIVE,
            lines: vec![
                one("car (paper-fit)", QuarterCarParams::car(), &road1)?,
                one("car-as-printed", QuarterCarParams::car_as_printed(), &road1)?,
            ],
            notes: vec![
                "car-as-printed, peak RSD ~10x: Table 1 prints x_r = 0.015 m; the RSD values need 0.15 m (paper-notes).".into(),
                "car-as-printed, accelerations 7-13 % low: b_t = 14500 N s/m lets the road velocity at t = 0 (0.06 m/s) kick the wheel through a stiff tyre damper; b_t ~ 145 reproduces the row (paper-notes).".into(),
            ],
        },
        TableBlock {
            title: "Table 3 passive, road 2 (ISO 8608 class C, V = 30 m/s, 15 s)".into(),
            paper: TABLE3_PASSIVE,
            lines: vec![
                seeds_line("paper-road-2 (intensity / 219)", QuarterCarParams::car(), |s| RoadSpec::Iso(IsoParams::paper_road_2(s)), seeds, substeps)?,
                seeds_line("iso-c standard (q = pi Phi0 V)", QuarterCarParams::car(), |s| RoadSpec::Iso(IsoParams::class('C', s).expect("class C")), seeds, substeps)?,
            ],
            notes: vec![
                "paper-road-2 is calibrated on RMS accel only; peak values of a 15 s random record vary by 10-15 % between seeds (see spread), and the paper shows one unknown realisation.".into(),
                "paper-road-2, peak RSD ~20 % high: one realisation's peak; the paper's own dead-zone and hysteresis rows evidently used different random roads (paper-notes).".into(),
                "iso-c standard: the standard intensity gives ~14 mm RMS road height, the tyre lifts off and accelerations are ~14x the paper's; the paper's road is far smoother than its stated class C (paper-notes).".into(),
            ],
        },
        TableBlock {
            title: "Table 5 passive, road 3 (rig, road 1 x 0.25, 15 s) [experimental row]".into(),
            paper: TABLE5_PASSIVE,
            lines: vec![one("rig (Table 4)", QuarterCarParams::rig(), &RoadSpec::from_name("rig-3", 0)?)?],
            notes: vec![
                "Table 5 is measured on hardware (friction, encoder-derived signals, unknown road timing); the Table 4 model is linear and frictionless. The scale 0.25 comes from the active rows' peak RSD (0.6746 x 0.038 m vs road 1's 0.1012 m), not from the passive row, which no single scale matches (RMS accel wants ~0.14, peak RSD ~1.8).".into(),
            ],
        },
    ])
}

/// Render the blocks as a plain-text table (paper row, our rows, relative deviation).
pub fn render_tables(blocks: &[TableBlock]) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let cols = [
        "peak_a", "rms_a", "wrms_a", "peak_xi", "peak_psi", "rms_psi",
    ];
    let idx = [0usize, 1, 2, 5, 6, 7];
    for b in blocks {
        let _ = writeln!(s, "\n== {} ==", b.title);
        let _ = write!(s, "{:<44}", "");
        for c in cols {
            let _ = write!(s, "{c:>16}");
        }
        let _ = writeln!(s);
        let pa = b.paper.as_array();
        let _ = write!(s, "{:<44}", "paper");
        for i in idx {
            let _ = write!(
                s,
                "{:>16}",
                if pa[i].is_nan() {
                    "-".to_string()
                } else {
                    format!("{:.4}", pa[i])
                }
            );
        }
        let _ = writeln!(s);
        for l in &b.lines {
            let o = l.ours.as_array();
            let _ = write!(s, "{:<44}", l.label);
            for i in idx {
                let cell = match &l.spread {
                    Some(sp) => format!("{:.4}+-{:.4}", o[i], sp.as_array()[i]),
                    None => format!("{:.4}", o[i]),
                };
                let _ = write!(s, "{cell:>16}");
            }
            let _ = writeln!(s);
            let _ = write!(s, "{:<44}", "  deviation from paper");
            let mut big = false;
            for i in idx {
                let cell = if pa[i].is_nan() {
                    "-".to_string()
                } else {
                    let d = 100.0 * (o[i] / pa[i] - 1.0);
                    big |= d.abs() > 10.0;
                    format!("{d:+.1} %{}", if d.abs() > 10.0 { "*" } else { "" })
                };
                let _ = write!(s, "{cell:>16}");
            }
            let _ = writeln!(s);
            let _ = big;
        }
        let _ = writeln!(s, "  (* > 10 %) why:");
        for n in &b.notes {
            let _ = writeln!(s, "  - {n}");
        }
    }
    s
}
