//! Real-time shell: runs a [`BridgeNode`] on a bench and a CAN transport (SocketCAN or the
//! in-process bus) with absolute 1 ms deadlines on tokio's clock. Owns time, I/O and signals;
//! the node stays pure.

use crate::bench::{Bench, BenchDrive};
use crate::node::BridgeNode;
use can_protocol::AppMessage as _;
use can_protocol::{CanFrame, CanRx, CanTx, Command, TxStats};
use std::future::Future;
use std::time::Duration;
use tokio::time::Instant;

/// Why the shell stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// The shutdown future completed (SIGTERM / SIGINT).
    Signal,
    /// The transport closed.
    TransportClosed,
    /// The requested number of cycles ran.
    Cycles,
}

/// Summary of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunSummary {
    /// Why it stopped.
    pub reason: StopReason,
    /// Cycles run.
    pub cycles: u64,
    /// Deadline misses.
    pub deadline_misses: u64,
    /// Bench I/O errors (each latches FAULT: motor off).
    pub bench_errors: u64,
    /// Transmit counters.
    pub tx: TxStats,
    /// The final status frame was sent.
    pub final_status_sent: bool,
}

/// Options of [`run_realtime`].
#[derive(Debug, Clone, Copy)]
pub struct ShellOptions {
    /// Bus period.
    pub period: Duration,
    /// How long after the sensor frame to wait for the answering command.
    pub command_wait: Duration,
    /// Stop after this many cycles (None: until the shutdown future completes).
    pub max_cycles: Option<u64>,
}

impl Default for ShellOptions {
    fn default() -> Self {
        ShellOptions {
            period: Duration::from_millis(1),
            command_wait: Duration::from_micros(700),
            max_cycles: None,
        }
    }
}

fn send<T: CanTx>(t: &mut T, stats: &mut TxStats, f: &CanFrame) -> bool {
    match stats.send(t, f) {
        Ok(sent) => sent,
        Err(e) => {
            tracing::warn!("CAN send failed: {e}");
            false
        }
    }
}

/// Runs the node until `shutdown` completes (or `max_cycles`), then turns the motor off and
/// sends the final PlantStatus (state STOPPED). `reset_estop` is polled each cycle: when it
/// returns true the node's e-stop latch is reset (if the input is released).
pub async fn run_realtime<B, T, S>(
    node: &mut BridgeNode,
    bench: &mut B,
    transport: &mut T,
    shutdown: S,
    mut reset_estop: impl FnMut() -> bool,
    opts: ShellOptions,
) -> RunSummary
where
    B: Bench,
    T: CanTx + CanRx,
    S: Future<Output = ()>,
{
    tokio::pin!(shutdown);
    let epoch = Instant::now();
    let mut next = epoch;
    let mut s = RunSummary {
        reason: StopReason::Cycles,
        cycles: 0,
        deadline_misses: 0,
        bench_errors: 0,
        tx: TxStats::default(),
        final_status_sent: false,
    };
    let now_us = |t: Instant| t.saturating_duration_since(epoch).as_micros() as u64;
    'run: loop {
        if opts.max_cycles.is_some_and(|m| s.cycles >= m) {
            break;
        }
        tokio::select! {
            biased;
            _ = &mut shutdown => { s.reason = StopReason::Signal; break 'run; }
            _ = tokio::time::sleep_until(next) => {}
        }
        let t = now_us(Instant::now());
        if reset_estop() {
            node.reset_estop();
        }
        match bench.sample() {
            Ok(sample) => {
                for f in node.sense(t, &sample).iter() {
                    send(transport, &mut s.tx, f);
                }
            }
            Err(e) => {
                tracing::error!("bench read failed, motor off (FAULT latched): {e}");
                s.bench_errors += 1;
                node.fault();
            }
        }
        let deadline = next + opts.command_wait;
        loop {
            match transport.recv_until(deadline).await {
                Ok(Some(rx)) => {
                    let is_cmd = rx.frame.raw_id() == Command::SPEC.id;
                    node.on_frame(&rx);
                    if is_cmd {
                        break;
                    }
                }
                Ok(None) => break,
                Err(e) => {
                    tracing::error!("CAN receive failed: {e}");
                    s.reason = StopReason::TransportClosed;
                    break 'run;
                }
            }
        }
        let (act, frames) = node.actuate(now_us(Instant::now()));
        if let Err(e) = bench.apply(&act.drive) {
            tracing::error!("bench write failed, motor off (FAULT latched): {e}");
            s.bench_errors += 1;
            node.fault();
            let _ = bench.motor_off();
        }
        for f in frames.iter() {
            send(transport, &mut s.tx, f);
        }
        bench.end_cycle();
        s.cycles += 1;
        next += opts.period;
        let late = Instant::now();
        if late > next {
            s.deadline_misses += 1;
            node.note_deadline_miss();
            // Skip the missed slots: keep absolute deadlines, never burst to catch up.
            while next < late {
                next += opts.period;
            }
        }
    }
    let (drive, frame) = node.shutdown(now_us(Instant::now()));
    debug_assert_eq!(drive, BenchDrive::OFF);
    if let Err(e) = bench.apply(&drive).and_then(|_| bench.motor_off()) {
        tracing::error!("motor off at shutdown failed: {e}");
    }
    if let Some(f) = frame {
        s.final_status_sent = send(transport, &mut s.tx, &f);
    }
    s
}
