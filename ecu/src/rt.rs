//! The ECU on the real-time shell (`rt-shell`): event-driven on SprungSensors, with a tick
//! every period between frames (the supervisor's watchdog, status frames).
//!
//! The command is computed and sent in the wake-up of the sensor frame that triggered it: a
//! time-triggered loop would free-run against the plant's sampling clock and reach the
//! actuator 0 to 1 ms after its sample, drifting (docs/DESIGN.md). The shell wakes at
//! [`EcuNode::next_due_us`] (a missed cycle, the SAFE deadline, a status frame) or at the next
//! tick, whichever is first.

use crate::node::{EcuNode, Outgoing};
use can_protocol::{
    AppMessage, BusErrorReport, BusState, CanFrame, Command, EcuLatency, EcuMode, RxFrame,
};
use rt_shell::telemetry::LatencySummary;
use rt_shell::RtNode;

/// What the telemetry thread logs when it changes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EcuRtStatus {
    /// Supervisor state.
    pub mode: EcuMode,
    /// CAN controller state as the node sees it.
    pub bus: BusState,
}

/// The live values the control thread publishes for diagnostics every [`LIVE_PERIOD_US`],
/// through a `triple_buffer` (wait-free for the writer, no allocation; the reader always
/// gets the latest).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct EcuLive {
    /// Incremented with every publication.
    pub seq: u64,
    /// The values, as the diagnostic server reads them. Fault flags bit 0 up: sensor
    /// timeout, sensor invalid, non-finite, overrun, transmit overflow, saturated, rate
    /// limited, degraded.
    pub data: diag::LiveData,
}

/// How often the live values are refreshed [us] (the EcuStatus period).
pub const LIVE_PERIOD_US: u64 = 10_000;

/// An [`EcuNode`] as the control loop runs it.
#[derive(Debug)]
pub struct EcuRt {
    node: EcuNode,
    period_us: u64,
    next_tick_us: u64,
    last_mode: EcuMode,
    safe_entries: u64,
    stall_at_us: Option<u64>,
    live_tx: Option<triple_buffer::Input<EcuLive>>,
    live_seq: u64,
    next_live_us: u64,
    reaction_p99_us: f64,
}

impl EcuRt {
    /// `node`, ticked every `period_us` from `start_us`.
    pub fn new(node: EcuNode, period_us: u64, start_us: u64) -> Self {
        let last_mode = node.mode();
        Self {
            node,
            period_us,
            next_tick_us: start_us,
            last_mode,
            safe_entries: 0,
            stall_at_us: None,
            live_tx: None,
            live_seq: 0,
            next_live_us: start_us,
            reaction_p99_us: 0.0,
        }
    }

    /// For the watchdog test only: from `at_us` on, the loop hangs in its next due call (the
    /// thread sleeps for ever, the process and its other threads live on), as a loop stuck on
    /// a bug would.
    pub fn stall_at(mut self, at_us: u64) -> Self {
        self.stall_at_us = Some(at_us);
        self
    }

    /// Publishes the live values every [`LIVE_PERIOD_US`] into `tx` (the diagnostics read
    /// the other end).
    pub fn with_live(mut self, tx: triple_buffer::Input<EcuLive>) -> Self {
        self.live_tx = Some(tx);
        self
    }

    /// The node.
    pub fn node(&self) -> &EcuNode {
        &self.node
    }

    /// Entries into SAFE since start.
    pub fn safe_entries(&self) -> u64 {
        self.safe_entries
    }

    fn track(&mut self, out: Outgoing, now_us: u64) -> Outgoing {
        if self.live_tx.is_some() && now_us >= self.next_live_us {
            self.next_live_us = now_us + LIVE_PERIOD_US;
            self.live_seq += 1;
            let st = self.node.status();
            let flags = [
                st.fault_sensor_timeout,
                st.fault_sensor_invalid,
                st.fault_non_finite,
                st.fault_overrun,
                st.fault_tx_overflow,
                st.fault_saturated,
                st.fault_rate_limited,
                st.fault_degraded,
            ];
            let c = self.node.counters();
            let live = EcuLive {
                seq: self.live_seq,
                data: diag::LiveData {
                    ecu_mode: u8::from(self.node.mode()),
                    fault_flags: flags
                        .iter()
                        .enumerate()
                        .fold(0, |acc, (i, &f)| acc | (u16::from(f) << i)),
                    d1_hat: st.d1_hat,
                    sigma: st.sigma,
                    command: self.node.v_applied(),
                    good_frames: c.good_frames,
                    rejected_frames: c.rejected_frames,
                    reaction_p99_us: self.reaction_p99_us,
                    safe_reason: u8::from(self.node.supervisor().reason()),
                },
            };
            if let Some(tx) = self.live_tx.as_mut() {
                tx.write(live);
            }
        }
        let mode = self.node.mode();
        if mode != self.last_mode && mode == EcuMode::Safe {
            self.safe_entries += 1;
        }
        self.last_mode = mode;
        out
    }
}

impl RtNode for EcuRt {
    type Out = Outgoing;
    type Status = EcuRtStatus;

    fn on_frame(&mut self, rx: &RxFrame, now_us: u64) -> Outgoing {
        let out = self.node.on_frame_at(rx, now_us);
        self.track(out, now_us)
    }

    fn on_bus_error(&mut self, report: &BusErrorReport, t_us: u64) -> Outgoing {
        let out = self.node.on_bus_error(report, t_us);
        self.track(out, t_us)
    }

    fn next_due_us(&self) -> u64 {
        self.node
            .next_due_us()
            .map_or(self.next_tick_us, |d| d.min(self.next_tick_us))
    }

    fn on_due(&mut self, now_us: u64) -> Outgoing {
        if self.stall_at_us.is_some_and(|t| now_us >= t) {
            loop {
                std::thread::park();
            }
        }
        let out = self.node.on_tick(now_us);
        if now_us >= self.next_tick_us {
            self.next_tick_us += self.period_us;
            if self.next_tick_us <= now_us {
                self.next_tick_us = now_us + self.period_us; // fell behind: do not burst
            }
        }
        self.track(out, now_us)
    }

    fn is_reaction(&self, frame: &CanFrame) -> bool {
        frame.raw_id() == Command::SPEC.id
    }

    fn on_tx_dropped(&mut self) {
        self.node.record_tx_dropped();
    }

    fn on_overrun(&mut self) {
        self.node.record_overrun();
    }

    fn set_latency(&mut self, s: LatencySummary) {
        if s.count > 0 {
            self.reaction_p99_us = s.p99_us;
            self.node.set_latency(EcuLatency {
                p50_us: s.p50_us,
                p99_us: s.p99_us,
                p999_us: s.p999_us,
                max_us: s.max_us,
            });
        }
    }

    fn status(&self) -> EcuRtStatus {
        EcuRtStatus {
            mode: self.node.mode(),
            bus: self.node.bus_health().state(),
        }
    }

    fn shutdown(&mut self) -> Outgoing {
        self.node.shutdown()
    }
}
