//! Per-cycle trace (CSV with a header, loadable by pandas) and the run summary (JSON).

use crate::metrics::{RideExtras, RideRow};
use crate::sim::StepOutput;
use serde::Serialize;
use std::io::{self, Write};

/// CSV header, one column per [`TraceWriter::write`] field; units in the names.
pub const TRACE_HEADER: &str = "t_s,x1_m,x2_mps,x3_m,x4_mps,z_r_m,dz_r_mps,command_v,actuator_force_n,actuator_enabled,sprung_accel_mps2,tyre_force_n,tyre_lifted,rsd,rtf,hysteresis_d_h,sensor_position_m,sensor_accel_mps2,plant_state";

/// Writes one CSV line per bus cycle.
pub struct TraceWriter<W: Write> {
    out: W,
}

impl<W: Write> TraceWriter<W> {
    /// Write the header and return the writer.
    pub fn new(mut out: W) -> io::Result<Self> {
        writeln!(out, "{TRACE_HEADER}")?;
        Ok(Self { out })
    }

    /// One cycle's row. `plant_state` is the PlantStatus state as a number (0..5).
    pub fn write(&mut self, o: &StepOutput, enabled: bool, plant_state: u8) -> io::Result<()> {
        writeln!(
            self.out,
            "{:.6},{:.9e},{:.9e},{:.9e},{:.9e},{:.9e},{:.9e},{:.6},{:.6},{},{:.9e},{:.6},{},{:.9e},{:.9e},{:.6e},{:.9e},{:.6e},{}",
            o.t_s,
            o.state[0],
            o.state[1],
            o.state[2],
            o.state[3],
            o.road.z_m,
            o.road.dz_mps,
            o.command_v,
            o.actuator_force_n,
            u8::from(enabled),
            o.sprung_accel_mps2,
            o.tyre_force_n,
            u8::from(o.tyre_lifted),
            o.rsd,
            o.rtf,
            o.hysteresis_d_h,
            o.sensors.position_m,
            o.sensors.accel_mps2,
            plant_state
        )
    }

    /// Flush and return the inner writer.
    pub fn finish(mut self) -> io::Result<W> {
        self.out.flush()?;
        Ok(self.out)
    }
}

/// Metrics of a run, written as JSON beside the trace.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    /// Scenario file.
    pub scenario: String,
    /// The paper's table row.
    pub row: RideRow,
    /// Extra statistics.
    pub extras: RideExtras,
    /// Node counters (commands, timeouts, deadline misses).
    pub node: crate::node::PlantNodeStats,
}

impl RunSummary {
    /// Pretty JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trace_has_header_and_matching_columns() {
        let mut sim = crate::sim::test_car_sim();
        let mut w = TraceWriter::new(Vec::new()).unwrap();
        for _ in 0..3 {
            let o = sim.step(1.0, 1e-3);
            w.write(&o, true, 1).unwrap();
        }
        let text = String::from_utf8(w.finish().unwrap()).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 4);
        let n = TRACE_HEADER.split(',').count();
        for l in &lines[1..] {
            assert_eq!(l.split(',').count(), n);
            for f in l.split(',') {
                f.parse::<f64>().unwrap();
            }
        }
    }
}
