//! The bridge on the real-time shell (`rt-shell`, the ECU's and the plant's control thread).
//!
//! A cycle has two phases on absolute deadlines `k T` from the bus's epoch:
//! 1. at `k T`: sample the bench, send the sensor frame;
//! 2. the command that answers it (or `command_wait` after `k T`, without one): actuate, write
//!    the drive, send the status frames, end the bench cycle.
//!
//! A cycle that ends after `(k + 1) T` is a deadline miss; the missed slots are skipped (absolute
//! deadlines, never a burst to catch up). Bench I/O errors latch FAULT (motor off) and are
//! counted in the status the telemetry thread logs; the control thread does not log.

use crate::bench::{Bench, BenchDrive};
use crate::node::{Actuation, BridgeNode, Frames};
use crate::shell::{RunSummary, StopReason};
use can_protocol::{AppMessage as _, BusErrorReport, CanFrame, Command, RxFrame};
use rt_shell::RtNode;
use std::sync::atomic::{AtomicBool, Ordering};

/// What the telemetry thread logs when it changes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RigRtStatus {
    /// Bench I/O errors so far.
    pub bench_errors: u64,
    /// Deadline misses so far.
    pub deadline_misses: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    Sense,
    AwaitCommand,
}

/// A [`BridgeNode`] and its bench as the control loop runs them.
pub struct RigRt<'a, B: Bench> {
    node: BridgeNode,
    bench: &'a mut B,
    on_cycle: &'a mut (dyn FnMut(&mut B, &Actuation) + Send),
    reset_estop: &'a AtomicBool,
    period_us: u64,
    command_wait_us: u64,
    max_cycles: Option<u64>,
    phase: Phase,
    next_us: u64,
    last_now_us: u64,
    summary: RunSummary,
    last_error: Option<String>,
}

impl<B: Bench> std::fmt::Debug for RigRt<'_, B> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RigRt")
            .field("summary", &self.summary)
            .finish()
    }
}

impl<'a, B: Bench> RigRt<'a, B> {
    /// `node` on `bench`: `on_cycle` after every drive write, `reset_estop` (set by SIGUSR1)
    /// polled every cycle.
    pub fn new(
        node: BridgeNode,
        bench: &'a mut B,
        on_cycle: &'a mut (dyn FnMut(&mut B, &Actuation) + Send),
        reset_estop: &'a AtomicBool,
        opts: crate::shell::ShellOptions,
    ) -> Self {
        Self {
            node,
            bench,
            on_cycle,
            reset_estop,
            period_us: opts.period.as_micros() as u64,
            command_wait_us: opts.command_wait.as_micros() as u64,
            max_cycles: opts.max_cycles,
            phase: Phase::Sense,
            next_us: 0,
            last_now_us: 0,
            summary: RunSummary::new(),
            last_error: None,
        }
    }
    /// The node.
    pub fn node(&self) -> &BridgeNode {
        &self.node
    }
    /// What the run counted (frames sent: the loop's report).
    pub fn summary(&self) -> RunSummary {
        self.summary
    }
    /// The last bench I/O error, for the log after the run.
    pub fn last_error(&self) -> Option<&str> {
        self.last_error.as_deref()
    }

    fn bench_error(&mut self, e: crate::bench::BenchError) {
        self.summary.bench_errors += 1;
        self.last_error = Some(e.to_string()); // the error path only: FAULT is latched
        self.node.fault();
    }

    fn sense(&mut self, now_us: u64) -> Frames {
        if self.reset_estop.swap(false, Ordering::SeqCst) {
            self.node.reset_estop();
        }
        match self.bench.sample() {
            Ok(sample) => self.node.sense(now_us, &sample),
            Err(e) => {
                self.bench_error(e);
                Frames::default()
            }
        }
    }

    fn actuate(&mut self, now_us: u64) -> Frames {
        let (act, frames) = self.node.actuate(now_us);
        if let Err(e) = self.bench.apply(&act.drive) {
            self.bench_error(e);
            let _ = self.bench.motor_off();
        }
        (self.on_cycle)(self.bench, &act);
        self.bench.end_cycle();
        self.summary.cycles += 1;
        self.next_us += self.period_us;
        if now_us > self.next_us {
            self.summary.deadline_misses += 1;
            self.node.note_deadline_miss();
            while self.next_us < now_us {
                self.next_us += self.period_us;
            }
        }
        self.phase = Phase::Sense;
        frames
    }
}

impl<B: Bench + Send> RtNode for RigRt<'_, B> {
    type Out = Frames;
    type Status = RigRtStatus;

    fn on_frame(&mut self, rx: &RxFrame, now_us: u64) -> Frames {
        self.last_now_us = now_us;
        let is_cmd = rx.frame.raw_id() == Command::SPEC.id;
        self.node.on_frame(rx);
        if is_cmd && self.phase == Phase::AwaitCommand {
            self.actuate(now_us)
        } else {
            Frames::default()
        }
    }

    fn on_bus_error(&mut self, report: &BusErrorReport, t_us: u64) -> Frames {
        self.node.on_bus_error(report, t_us);
        Frames::default()
    }

    fn next_due_us(&self) -> u64 {
        match self.phase {
            Phase::Sense => self.next_us,
            Phase::AwaitCommand => self.next_us + self.command_wait_us,
        }
    }

    fn on_due(&mut self, now_us: u64) -> Frames {
        self.last_now_us = now_us;
        match self.phase {
            Phase::Sense => {
                self.phase = Phase::AwaitCommand;
                self.sense(now_us)
            }
            Phase::AwaitCommand => self.actuate(now_us), // no command in time
        }
    }

    fn is_reaction(&self, _frame: &CanFrame) -> bool {
        false // the bench cycle is time-triggered
    }

    fn on_tx_dropped(&mut self) {
        self.summary.tx.queue_full += 1;
        self.summary.final_status_sent = false; // only set by shutdown: its frame was dropped
    }

    fn on_overrun(&mut self) {}

    fn status(&self) -> RigRtStatus {
        RigRtStatus {
            bench_errors: self.summary.bench_errors,
            deadline_misses: self.summary.deadline_misses,
        }
    }

    fn finished(&self) -> bool {
        self.max_cycles.is_some_and(|m| self.summary.cycles >= m)
    }

    fn shutdown(&mut self) -> Frames {
        if !self.finished() {
            self.summary.reason = StopReason::Signal;
        }
        let (drive, frame) = self.node.shutdown(self.last_now_us);
        debug_assert_eq!(drive, BenchDrive::OFF);
        if let Err(e) = self
            .bench
            .apply(&drive)
            .and_then(|_| self.bench.motor_off())
        {
            self.bench_error(e);
        }
        let mut out = Frames::default();
        if let Some(f) = frame {
            out.push(f);
            self.summary.final_status_sent = true; // unless the send drops it (on_tx_dropped)
        }
        out
    }
}
