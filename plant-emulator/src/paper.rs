//! The paper's published figures (Tables 2, 3 and 5), the one place they are written, used
//! only as reference values to print and test beside ours. Nothing in the stack reads them to
//! compute a result.

use crate::metrics::RideRow;

/// One row of the paper's summary tables; `None` where the paper prints a dash
/// or does not report the column.
#[derive(Debug, Clone, Copy)]
pub struct PaperRow {
    /// Row label as in the paper.
    pub label: &'static str,
    /// Peak |sprung acceleration| [m/s^2].
    pub peak_accel: f64,
    /// RMS sprung acceleration [m/s^2].
    pub rms_accel: f64,
    /// ISO 2631 weighted RMS acceleration [m/s^2].
    pub wrms_accel: Option<f64>,
    /// Largest signed control input v.
    pub peak_v: Option<f64>,
    /// RMS control input v.
    pub rms_v: Option<f64>,
    /// Largest signed RSD, eq. (16).
    pub peak_rsd: f64,
    /// Largest signed RTF, eq. (17).
    pub peak_rtf: f64,
    /// RMS RTF.
    pub rms_rtf: f64,
}

const fn row(
    label: &'static str,
    a: [f64; 3],
    v: Option<[f64; 2]>,
    s: [f64; 3],
    wrms: bool,
) -> PaperRow {
    let (peak_v, rms_v) = match v {
        Some([p, r]) => (Some(p), Some(r)),
        None => (None, None),
    };
    PaperRow {
        label,
        peak_accel: a[0],
        rms_accel: a[1],
        wrms_accel: if wrms { Some(a[2]) } else { None },
        peak_v,
        rms_v,
        peak_rsd: s[0],
        peak_rtf: s[1],
        rms_rtf: s[2],
    }
}

/// Table 2: road profile 1 (bump and dip), car parameters.
pub const TABLE2: [PaperRow; 5] = [
    row(
        "Passive",
        [0.5829, 0.2233, 0.1542],
        None,
        [0.0685, 0.0528, 0.0220],
        true,
    ),
    row(
        "Dead-zone ATC",
        [0.0564, 0.0141, 0.0122],
        Some([958.6982, 339.4417]),
        [0.6854, 0.0662, 0.0147],
        true,
    ),
    row(
        "Dead-zone LDO-SMC",
        [0.0148, 0.0027, 0.0024],
        Some([938.7522, 340.4234]),
        [0.6749, 0.0655, 0.0143],
        true,
    ),
    row(
        "Hysteresis ATC",
        [0.0169, 0.0025, 0.0024],
        Some([937.0714, 338.0650]),
        [0.6749, 0.0641, 0.0140],
        true,
    ),
    row(
        "Hysteresis LDO-SMC",
        [0.0100, 0.0026, 0.0023],
        Some([936.5675, 338.9795]),
        [0.6749, 0.0654, 0.0143],
        true,
    ),
];

/// Table 3: road profile 2 (ISO 8608 class C, V = 30 m/s), car parameters.
pub const TABLE3: [PaperRow; 5] = [
    row(
        "Passive",
        [0.2582, 0.0800, 0.0716],
        None,
        [0.0147, 0.0656, 0.0168],
        true,
    ),
    row(
        "Dead-zone ATC",
        [0.0609, 0.0149, 0.0142],
        Some([208.3286, 58.7691]),
        [0.0348, 0.1565, 0.0521],
        true,
    ),
    row(
        "Dead-zone LDO-SMC",
        [0.0358, 0.0090, 0.008],
        Some([161.5140, 48.5716]),
        [0.0293, 0.1347, 0.0494],
        true,
    ),
    row(
        "Hysteresis ATC",
        [0.0137, 0.0033, 0.0033],
        Some([65.0185, 17.6453]),
        [0.0116, 0.0639, 0.0168],
        true,
    ),
    row(
        "Hysteresis LDO-SMC",
        [0.0112, 0.0030, 0.0030],
        Some([55.5283, 16.2148]),
        [0.0112, 0.0552, 0.0157],
        true,
    ),
];

/// Table 5: road profile 3 on the laboratory rig (no WRMS column in the paper).
pub const TABLE5: [PaperRow; 3] = [
    row(
        "Passive",
        [0.2610, 0.1264, 0.0],
        None,
        [0.1977, 0.0656, 0.0437],
        false,
    ),
    row(
        "Dead-zone LDO-SMC",
        [0.0025, 0.0014, 0.0],
        Some([8.8204, 4.2591]),
        [0.6746, 0.1352, 0.0146],
        false,
    ),
    row(
        "Hysteresis LDO-SMC",
        [0.0048, 0.0016, 0.0],
        Some([6.6845, 2.5092]),
        [0.6746, 0.1354, 0.0146],
        false,
    ),
];

impl PaperRow {
    /// The row in the metrics' layout, NaN where the paper has no value.
    pub const fn ride_row(&self) -> RideRow {
        RideRow {
            peak_accel_mps2: self.peak_accel,
            rms_accel_mps2: self.rms_accel,
            wrms_accel_mps2: match self.wrms_accel {
                Some(v) => v,
                None => f64::NAN,
            },
            peak_v: match self.peak_v {
                Some(v) => v,
                None => f64::NAN,
            },
            rms_v: match self.rms_v {
                Some(v) => v,
                None => f64::NAN,
            },
            peak_rsd: self.peak_rsd,
            peak_rtf: self.peak_rtf,
            rms_rtf: self.rms_rtf,
        }
    }
}

/// Looks a row up by its label.
pub fn find(table: &[PaperRow], label: &str) -> Option<PaperRow> {
    table.iter().copied().find(|r| r.label == label)
}
