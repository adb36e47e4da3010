//! The plant on the real-time shell (`rt-shell`, the ECU's control thread): time-triggered,
//! cycle k at `k * cycle_us` from the bus's epoch, frames taken in between.
//!
//! - A cycle that starts a whole period (or more) late is a deadline miss (reported in
//!   PlantStatus); its lateness is tracked either way. A late cycle still runs (physics time
//!   never skips).
//! - With a hold, the car first stands still ([`PlantNode::hold_cycle`]) until the ECU's
//!   commands say ACTIVE, at most `hold_max` cycles ([`PlantRt::hold_timed_out`]).
//! - Each cycle's output leaves as the loop's status ([`PlantRtStatus`]), so the trace is
//!   written by the telemetry thread, never by the control thread.

use crate::node::{Outgoing, PlantNode};
use crate::shell::ShellReport;
use crate::sim::StepOutput;
use can_protocol::{BusErrorReport, CanFrame, PlantState, RxFrame};
use rt_shell::RtNode;

/// One cycle's record for the trace.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantRtStatus {
    /// Road cycles run.
    pub cycles: u64,
    /// The last cycle's output.
    pub output: Option<StepOutput>,
    /// Actuator enabled.
    pub actuator_enabled: bool,
    /// Node state.
    pub state: PlantState,
}

/// A [`PlantNode`] as the control loop runs it.
pub struct PlantRt {
    node: PlantNode,
    cycle_us: u64,
    cycles: u64,
    hold_max: u64,
    holding: bool,
    hold_timed_out: bool,
    k: u64,
    report: ShellReport,
}

impl std::fmt::Debug for PlantRt {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PlantRt")
            .field("k", &self.k)
            .field("report", &self.report)
            .finish()
    }
}

impl PlantRt {
    /// `cycles` road cycles of `node`, after a hold of at most `hold_max_cycles` if given.
    pub fn new(node: PlantNode, cycles: u64, hold_max_cycles: Option<u64>) -> Self {
        let cycle_us = node.config().cycle_us;
        Self {
            node,
            cycle_us,
            cycles,
            hold_max: hold_max_cycles.unwrap_or(0),
            holding: hold_max_cycles.is_some(),
            hold_timed_out: false,
            k: 0,
            report: ShellReport::default(),
        }
    }
    /// The node.
    pub fn node(&self) -> &PlantNode {
        &self.node
    }
    /// The node, to read its results.
    pub fn into_node(self) -> PlantNode {
        self.node
    }
    /// What the run counted (frames sent are the loop's).
    pub fn report(&self) -> ShellReport {
        self.report
    }
    /// The hold ended without an ACTIVE command from the ECU.
    pub fn hold_timed_out(&self) -> bool {
        self.hold_timed_out
    }
    /// Cycles run in all (hold and road).
    pub fn total_cycles(&self) -> u64 {
        self.k
    }
}

impl RtNode for PlantRt {
    type Out = Outgoing;
    type Status = PlantRtStatus;

    fn on_frame(&mut self, rx: &RxFrame, _now_us: u64) -> Outgoing {
        self.node.on_frame(rx);
        Outgoing::new()
    }

    fn on_bus_error(&mut self, report: &BusErrorReport, t_us: u64) -> Outgoing {
        self.node.on_bus_error(report, t_us);
        Outgoing::new()
    }

    fn next_due_us(&self) -> u64 {
        self.k * self.cycle_us
    }

    fn on_due(&mut self, now_us: u64) -> Outgoing {
        let k = self.k;
        if self.holding {
            if self.node.ecu_active() {
                self.holding = false;
                self.report.hold_cycles = k;
            } else if k >= self.hold_max {
                self.hold_timed_out = true;
                return Outgoing::new();
            } else {
                self.k += 1;
                return self.node.hold_cycle();
            }
        }
        let late_us = now_us.saturating_sub(k * self.cycle_us);
        let n = self.report.cycles + 1;
        self.report.max_lateness_us = self.report.max_lateness_us.max(late_us);
        self.report.mean_lateness_us += (late_us as f64 - self.report.mean_lateness_us) / n as f64;
        if late_us >= self.cycle_us {
            self.report.deadline_misses += 1;
            self.node.note_deadline_misses(1);
        }
        let out = self.node.cycle(k * self.cycle_us);
        self.report.cycles += 1;
        self.k += 1;
        out
    }

    fn is_reaction(&self, _frame: &CanFrame) -> bool {
        false // time-triggered: nothing answers a received frame
    }

    fn on_tx_dropped(&mut self) {
        self.report.tx_queue_full += 1;
    }

    fn on_overrun(&mut self) {}

    fn status(&self) -> PlantRtStatus {
        PlantRtStatus {
            cycles: self.report.cycles,
            output: self.node.last_output().copied(),
            actuator_enabled: self.node.sim().actuator_enabled(),
            state: self.node.state(),
        }
    }

    fn finished(&self) -> bool {
        self.hold_timed_out || (!self.holding && self.report.cycles >= self.cycles)
    }

    fn shutdown(&mut self) -> Outgoing {
        let mut out = Outgoing::new();
        if let Some(f) = self.node.stop_frame() {
            out.push(f);
        }
        out
    }
}
