//! Plain-text tables and JSON for run results.
use plant_emulator::prelude::RideRow;

use crate::closed_loop::{RunResult, RunSpec};
use crate::paper::PaperRow;

/// Column headers of the paper's tables, in order.
pub const HEADERS: [&str; 8] = [
    "Peak x2'", "RMS x2'", "WRMS x2'", "Peak v", "RMS v", "Peak xi", "Peak psi", "RMS psi",
];

fn cell(v: Option<f64>) -> String {
    match v {
        Some(x) if x.abs() >= 100.0 => format!("{x:>10.2}"),
        Some(x) => format!("{x:>10.4}"),
        None => format!("{:>10}", "-"),
    }
}

/// Our row as table cells.
pub fn ours_cells(r: &RideRow, with_v: bool) -> [Option<f64>; 8] {
    let a = r.as_array();
    [
        Some(a[0]),
        Some(a[1]),
        Some(a[2]),
        with_v.then_some(a[3]),
        with_v.then_some(a[4]),
        Some(a[5]),
        Some(a[6]),
        Some(a[7]),
    ]
}

/// The paper's row as table cells.
pub fn paper_cells(p: &PaperRow) -> [Option<f64>; 8] {
    [
        Some(p.peak_accel),
        Some(p.rms_accel),
        p.wrms_accel,
        p.peak_v,
        p.rms_v,
        Some(p.peak_rsd),
        Some(p.peak_rtf),
        Some(p.rms_rtf),
    ]
}

/// One formatted line: label then the eight cells.
pub fn line(label: &str, cells: &[Option<f64>; 8]) -> String {
    let mut s = format!("{label:<34}");
    for c in cells {
        s.push_str(&cell(*c));
    }
    s
}

/// The header line.
pub fn header() -> String {
    let mut s = format!("{:<34}", "");
    for h in HEADERS {
        s.push_str(&format!("{h:>10}"));
    }
    s
}

/// Ratio cells ours / paper (None where either is missing or the paper's is 0).
pub fn ratio_cells(ours: &[Option<f64>; 8], paper: &[Option<f64>; 8]) -> [Option<f64>; 8] {
    let mut out = [None; 8];
    for i in 0..8 {
        if let (Some(a), Some(b)) = (ours[i], paper[i]) {
            if b != 0.0 {
                out[i] = Some(a / b);
            }
        }
    }
    out
}

/// A readable report of one run.
pub fn run_text(spec: &RunSpec, r: &RunResult) -> String {
    let mut s = String::new();
    s.push_str(&format!(
        "road {}, actuator {}, controller {}, params {}, path {:?}, {} s, seed {}\n",
        spec.road_name,
        actuator_name(&spec.actuator),
        spec.controller.label(),
        spec.params_name,
        spec.path,
        spec.duration_s,
        spec.seed
    ));
    s.push_str(&header());
    s.push('\n');
    s.push_str(&line("ours", &ours_cells(&r.metrics, true)));
    s.push('\n');
    if let Some(e) = &r.ecu {
        s.push_str(&format!(
            "ECU: final {}, {} transitions, {} good / {} rejected sensor frames, {} commands, {} missed cycles, {} saturated, {} tx dropped\n",
            e.final_mode, e.state_transitions, e.good_frames, e.rejected_frames, e.commands, e.missed_cycles, e.saturated, e.tx_dropped
        ));
    }
    if let Some(p) = &r.plant {
        s.push_str(&format!(
            "plant: {} commands accepted, {} rejected, {} watchdog cycles, {} frames on the bus\n",
            p.commands_accepted, p.commands_rejected, p.timeout_cycles, p.wire_frames
        ));
    }
    if let Some(rt) = &r.realtime {
        s.push_str(&format!(
            "real time: plant deadline misses {}, ECU receive-to-send latency mean {:.1} us, max {} us\n",
            rt.plant_deadline_misses, rt.ecu_mean_latency_us, rt.ecu_max_latency_us
        ));
    }
    s.push_str(&format!(
        "max |RSD| {:.4}, min RTF {:.4}, tyre lift-offs {}; {:.3} s simulated in {:.3} s wall ({:.0}x real time)\n",
        r.extras.max_abs_rsd,
        r.extras.min_rtf,
        r.extras.lift_off_events,
        r.sim_s,
        r.wall_s,
        r.speedup()
    ));
    s
}

/// Short name of an actuator model.
pub fn actuator_name(a: &plant_emulator::prelude::ActuatorConfig) -> &'static str {
    use plant_emulator::prelude::ActuatorConfig::*;
    match a {
        Ideal { .. } => "ideal",
        DeadZone { .. } => "dead-zone",
        Hysteresis { .. } => "hysteresis",
        DeadZoneHysteresis { .. } => "dead-zone+hysteresis",
    }
}

/// The `--json` object of one run.
pub fn run_json(spec: &RunSpec, r: &RunResult) -> serde_json::Value {
    let m = &r.metrics;
    serde_json::json!({
        "scenario": spec,
        "metrics": {
            "peak_accel": m.peak_accel_mps2,
            "rms_accel": m.rms_accel_mps2,
            "wrms_accel": m.wrms_accel_mps2,
            "peak_v": m.peak_v,
            "rms_v": m.rms_v,
            "peak_rsd": m.peak_rsd,
            "peak_rtf": m.peak_rtf,
            "rms_rtf": m.rms_rtf,
        },
        "extras": r.extras,
        "ecu": r.ecu,
        "plant": r.plant,
        "realtime": r.realtime,
        "timing": {"sim_s": r.sim_s, "wall_s": r.wall_s, "speedup": r.speedup()},
    })
}
