//! Real-time shell: runs an [`EcuNode`] on any transport (SocketCAN, in-process bus, fake).
//!
//! Event-driven: the command is computed and sent in the same wake-up as the sensor frame
//! that triggered it, with a 1 ms watchdog tick between frames.
//! - The receive-to-send latency is measured by this shell ([`ShellReport`], `tests/shell.rs`)
//!   and the node cycle by the crate's criterion bench.
//! - A time-triggered 1 kHz loop would free-run against the plant's sampling clock, so the
//!   command would reach the actuator 0 to 1 ms after its sample, drifting. That delay costs
//!   ride quality (`examples/study.rs delay=` measures it), and the paper's printed observer
//!   diverges with a one-sample delay unless eq (32) is fed the applied command.
//!
//! So the ECU follows the plant's sampling clock, and the tick only supervises. The shell
//! wakes at [`EcuNode::next_due_us`] (a missed cycle, the SAFE deadline, a status frame) or at
//! the next 1 ms tick, whichever is first: on SocketCAN that wait is a timerfd
//! (`can_transport::precise_timer`), so SAFE comes at T_safe after the last good frame, not up
//! to two tokio timer ticks later.
//! Mode changes and CAN controller state changes are logged here (the node itself is pure).
//! Bus error reports ([`CanRx::take_bus_error`]) go to [`EcuNode::on_bus_error`] in the wake-up
//! that received them.

use crate::node::EcuNode;
use can_protocol::{AppMessage, CanFrame, Command, SensorSample};
use can_transport::{CanRx, CanTx, RxError, TxError};
use std::future::Future;
use std::time::Duration;

/// What the shell measured.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ShellReport {
    /// Frames received.
    pub frames_in: u64,
    /// Frames sent.
    pub frames_out: u64,
    /// Frames dropped on a full queue.
    pub tx_dropped: u64,
    /// Largest receive-to-send latency of a command [us] (receive timestamp to `try_send`).
    pub max_latency_us: u64,
    /// Mean of that latency [us].
    pub mean_latency_us: f64,
    /// Node calls that took longer than one period.
    pub overruns: u64,
    /// Largest lateness of a timed wake-up [us]: time read after a receive deadline passed
    /// without a frame, minus that deadline (timer precision plus scheduling delay).
    pub max_wake_late_us: u64,
    /// Timed wake-ups later than a quarter period.
    pub late_wakes: u64,
}

/// Why the shell stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ShellError {
    /// Receive failed.
    #[error(transparent)]
    Rx(#[from] RxError),
    /// Transmit failed (other than a full queue).
    #[error(transparent)]
    Tx(#[from] TxError),
}

fn send<T: CanTx>(
    tx: &mut T,
    node: &mut EcuNode,
    frames: &[CanFrame],
    rep: &mut ShellReport,
) -> Result<(), ShellError> {
    for f in frames {
        match tx.try_send(f) {
            Ok(()) => rep.frames_out += 1,
            Err(TxError::QueueFull) => {
                rep.tx_dropped += 1;
                node.record_tx_dropped();
            }
            Err(e) => return Err(e.into()),
        }
    }
    Ok(())
}

/// Feeds every waiting bus error report to the node (at `now_us`, or at the report's receive
/// time when `None`) and sends what it answers; returns whether there was one.
fn take_bus_errors<T: CanTx + CanRx>(
    transport: &mut T,
    node: &mut EcuNode,
    now_us: Option<u64>,
    rep: &mut ShellReport,
) -> Result<bool, ShellError> {
    let mut any = false;
    while let Some((report, t_us)) = transport.take_bus_error() {
        any = true;
        let before = node.bus_health().state();
        let out = node.on_bus_error(&report, now_us.unwrap_or(t_us));
        let after = node.bus_health().state();
        if after != before {
            tracing::warn!(from = ?before, to = ?after, class = report.class, error_frames = node.bus_health().error_frames(), "CAN controller state");
        }
        send(transport, node, out.as_slice(), rep)?;
    }
    Ok(any)
}

/// Runs `node` on `transport` until `shutdown` resolves, then sends the SAFE command and the
/// final status. `now_us` is the transport's time base (the one its receive stamps use).
pub async fn run_realtime<T, C, S>(
    node: &mut EcuNode,
    transport: &mut T,
    now_us: C,
    period_us: u64,
    shutdown: S,
) -> Result<ShellReport, ShellError>
where
    T: CanTx + CanRx,
    C: Fn() -> u64,
    S: Future<Output = ()>,
{
    let mut rep = ShellReport::default();
    let mut lat_sum = 0u64;
    let mut lat_n = 0u64;
    tokio::pin!(shutdown);
    let mut next_tick = now_us();
    let mut mode = node.mode();
    loop {
        if node.mode() != mode {
            tracing::info!(from = ?mode, to = ?node.mode(), transitions = node.supervisor().transitions(), "supervisor transition");
            mode = node.mode();
        }
        let now = now_us();
        let wake = node.next_due_us().map_or(next_tick, |d| d.min(next_tick));
        let wait = Duration::from_micros(wake.saturating_sub(now));
        let deadline = std::time::Instant::now() + wait;
        let rx = tokio::select! {
            biased;
            _ = &mut shutdown => break,
            r = transport.recv_until(deadline) => r?,
        };
        let bus_error = take_bus_errors(transport, node, None, &mut rep)?;
        if rx.is_none() && !bus_error {
            let late = now_us().saturating_sub(wake);
            rep.max_wake_late_us = rep.max_wake_late_us.max(late);
            if late > period_us / 4 {
                rep.late_wakes += 1;
            }
        }
        if let Some(rx) = rx {
            rep.frames_in += 1;
            let t0 = now_us();
            let out = node.on_frame_at(&rx, t0);
            send(transport, node, out.as_slice(), &mut rep)?;
            let t1 = now_us();
            if out
                .as_slice()
                .iter()
                .any(|f| f.raw_id() == Command::SPEC.id)
            {
                let lat = t1.saturating_sub(rx.t_us);
                rep.max_latency_us = rep.max_latency_us.max(lat);
                lat_sum += lat;
                lat_n += 1;
            }
            if t1 - t0 > period_us {
                rep.overruns += 1;
                node.record_overrun();
            }
        }
        let now = now_us();
        if now >= next_tick || node.next_due_us().is_some_and(|d| now >= d) {
            let out = node.on_tick(now);
            send(transport, node, out.as_slice(), &mut rep)?;
        }
        if now >= next_tick {
            next_tick += period_us;
            if next_tick <= now {
                next_tick = now + period_us; // fell behind: do not burst
            }
        }
    }
    let out = node.shutdown();
    send(transport, node, out.as_slice(), &mut rep)?;
    rep.mean_latency_us = if lat_n > 0 {
        lat_sum as f64 / lat_n as f64
    } else {
        0.0
    };
    Ok(rep)
}

/// Runs `node` in lockstep with a lockstep plant (plant-emulator `--timing lockstep`) until
/// `shutdown`: the node's clock is the plant's, one `period_us` per received sensor frame, so
/// the supervisor judges the plant's virtual time, not the wall clock of a slow host. Each
/// frame is processed at its virtual arrival time and the watchdog ticked then, as the
/// in-process lockstep driver of the root package does. Never for a car: without a wall
/// clock a silent bus is never a timeout (there is no next virtual instant).
pub async fn run_lockstep<T, S>(
    node: &mut EcuNode,
    transport: &mut T,
    period_us: u64,
    shutdown: S,
) -> Result<ShellReport, ShellError>
where
    T: CanTx + CanRx,
    S: Future<Output = ()>,
{
    let mut rep = ShellReport::default();
    tokio::pin!(shutdown);
    let mut virtual_us = 0u64;
    loop {
        let deadline = std::time::Instant::now() + Duration::from_secs(1);
        let rx = tokio::select! {
            biased;
            _ = &mut shutdown => break,
            r = transport.recv_until(deadline) => r?,
        };
        take_bus_errors(transport, node, Some(virtual_us), &mut rep)?;
        let Some(mut rx) = rx else { continue };
        rep.frames_in += 1;
        if rx.frame.raw_id() != SensorSample::SPEC.id {
            continue;
        }
        virtual_us += period_us;
        rx.t_us = virtual_us;
        let out = node.on_frame_at(&rx, virtual_us);
        send(transport, node, out.as_slice(), &mut rep)?;
        let out = node.on_tick(virtual_us);
        send(transport, node, out.as_slice(), &mut rep)?;
    }
    let out = node.shutdown();
    send(transport, node, out.as_slice(), &mut rep)?;
    Ok(rep)
}
