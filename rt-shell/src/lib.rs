//! The real-time shell of the suspension nodes: one control thread, blocking CAN I/O, and
//! everything else on other threads.
//!
//! - [`run`] is the control loop: wait for a frame or the node's next due instant (one
//!   `ppoll` with that deadline, [`BlockingRx`]), run the node, send what it answers, in one
//!   wake-up. No allocation, no lock, no wait without a deadline: telemetry leaves through a
//!   lock-free ring ([`telemetry`]), the latest latency summary comes back through a triple
//!   buffer, a full transmit queue is counted and reported to the node.
//! - [`thread`]: SCHED_FIFO, affinity, a pre-faulted stack, `mlockall`.
//! - [`virtual_bus`]: a virtual-time bus for tests of nodes on the loop.
//! - [`watchdog`]: systemd's `READY=1` and `WATCHDOG=1`, the pings driven by the loop's own
//!   progress.
//!
//! A node is anything that implements [`RtNode`]: frames and time in, frames out (the ECU
//! event-driven on sensor frames, a plant time-triggered on its sampling clock).
#![deny(missing_docs)]

pub mod telemetry;
pub mod thread;
pub mod virtual_bus;
pub mod watchdog;

use can_protocol::{BusErrorReport, CanFrame, RxFrame};
use can_transport::{BlockingRx, CanTx, RxError, TxError};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use telemetry::{Event, LatencySummary, Stages, TelemetryLink};
use watchdog::Notifier;

/// A node the control loop runs. Every call is pure (time passed in, frames out).
pub trait RtNode {
    /// The frames of one call.
    type Out: AsRef<[CanFrame]>;
    /// What the telemetry thread logs when it changes (mode, state).
    type Status: Copy + PartialEq + Send + 'static;

    /// A received frame at `now_us` (the read time; `rx.t_us` is the kernel's stamp).
    fn on_frame(&mut self, rx: &RxFrame, now_us: u64) -> Self::Out;
    /// A bus error report received at `t_us`.
    fn on_bus_error(&mut self, report: &BusErrorReport, t_us: u64) -> Self::Out;
    /// The next instant \[us\] the node must run without a frame.
    fn next_due_us(&self) -> u64;
    /// Runs what is due at `now_us` (called once `now_us >= next_due_us()`).
    fn on_due(&mut self, now_us: u64) -> Self::Out;
    /// Whether sending `frame` answers the frame just received (it closes a reaction).
    fn is_reaction(&self, frame: &CanFrame) -> bool;
    /// A frame was dropped on a full transmit queue.
    fn on_tx_dropped(&mut self);
    /// A frame's handling took longer than a period.
    fn on_overrun(&mut self);
    /// `out`, the frames of the last call, has been sent (`now_us` as that call's): the place
    /// for the work that must not delay them (telemetry, services' hand-overs).
    fn after_send(&mut self, _out: &Self::Out, _now_us: u64) {}
    /// The latest latency summary, before every due call.
    fn set_latency(&mut self, _summary: LatencySummary) {}
    /// The node's status for the log.
    fn status(&self) -> Self::Status;
    /// The node is done (a plant's run ended); the loop stops as on `stop`.
    fn finished(&self) -> bool {
        false
    }
    /// The last frames before the loop ends (SAFE command, final status).
    fn shutdown(&mut self) -> Self::Out;
}

/// The loop's settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LoopConfig {
    /// The node's period \[us\] (overrun and late-wake thresholds).
    pub period_us: u64,
}

/// What the loop counted (its durations are in the telemetry sink's histograms).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct LoopReport {
    /// Loop iterations (wake-ups).
    pub wakeups: u64,
    /// Frames received.
    pub frames_in: u64,
    /// Frames sent.
    pub frames_out: u64,
    /// Frames dropped on a full transmit queue.
    pub tx_dropped: u64,
    /// Frames whose handling (node and sends) took longer than a period.
    pub overruns: u64,
    /// Timed wake-ups (for a deadline still ahead when the wait began) later than a quarter
    /// period after their deadline.
    pub late_wakes: u64,
    /// Telemetry events dropped on a full ring.
    pub events_dropped: u64,
    /// systemd watchdog pings sent.
    pub watchdog_pings: u64,
}

/// Why the loop stopped with an error (the node's shutdown frames were still attempted).
#[derive(Debug, thiserror::Error)]
pub enum LoopError {
    /// Receive failed.
    #[error(transparent)]
    Rx(#[from] RxError),
    /// Transmit failed (other than a full queue).
    #[error(transparent)]
    Tx(#[from] TxError),
}

fn send<N: RtNode, B: CanTx>(
    bus: &mut B,
    node: &mut N,
    frames: &[CanFrame],
    rep: &mut LoopReport,
) -> Result<bool, LoopError> {
    let mut reaction = false;
    for f in frames {
        match bus.try_send(f) {
            Ok(()) => {
                rep.frames_out += 1;
                reaction |= node.is_reaction(f);
            }
            Err(TxError::QueueFull) => {
                rep.tx_dropped += 1;
                node.on_tx_dropped();
            }
            Err(e) => return Err(e.into()),
        }
    }
    Ok(reaction)
}

/// The control loop: runs `node` on `bus` until `stop` (or [`RtNode::finished`]), then sends
/// its shutdown frames. `epoch` is the bus's time base (`BlockingRx::now_ns` counts from it).
pub fn run<N: RtNode, B: BlockingRx + CanTx>(
    node: &mut N,
    bus: &mut B,
    epoch: Instant,
    cfg: LoopConfig,
    telemetry: &mut TelemetryLink<N::Status>,
    mut notifier: Option<&mut Notifier>,
    stop: &AtomicBool,
) -> Result<LoopReport, LoopError> {
    let mut rep = LoopReport::default();
    let result = control_loop(
        node,
        bus,
        epoch,
        cfg,
        telemetry,
        notifier.as_deref_mut(),
        stop,
        &mut rep,
    );
    let out = node.shutdown();
    let sent = send(bus, node, out.as_ref(), &mut rep);
    if let Some(n) = notifier {
        n.stopping();
        rep.watchdog_pings = n.pings();
    }
    rep.events_dropped = telemetry.dropped();
    result?;
    sent?;
    Ok(rep)
}

#[allow(clippy::too_many_arguments)]
fn control_loop<N: RtNode, B: BlockingRx + CanTx>(
    node: &mut N,
    bus: &mut B,
    epoch: Instant,
    cfg: LoopConfig,
    telemetry: &mut TelemetryLink<N::Status>,
    mut notifier: Option<&mut Notifier>,
    stop: &AtomicBool,
    rep: &mut LoopReport,
) -> Result<(), LoopError> {
    let period_ns = cfg.period_us * 1000;
    let mut status = node.status();
    telemetry.push(Event::Status(status));
    if let Some(n) = notifier.as_deref_mut() {
        n.ready();
    }
    // When the last iteration ended [us]: a deadline already past then was not waited for,
    // and its lateness is the loop's, not a wake-up's (the first tick, due at the epoch).
    let mut ended_us = 0;
    while !stop.load(Ordering::Relaxed) && !node.finished() {
        let due_us = node.next_due_us();
        let deadline = epoch + Duration::from_micros(due_us);
        let got = bus.recv_deadline(deadline)?;
        rep.wakeups += 1;
        let mut bus_error = false;
        while let Some((report, t_us)) = bus.take_bus_error() {
            bus_error = true;
            let out = node.on_bus_error(&report, t_us);
            send(bus, node, out.as_ref(), rep)?;
            node.after_send(&out, t_us);
        }
        match got {
            Some(r) => {
                rep.frames_in += 1;
                let now_us = r.read_ns / 1000;
                let out = node.on_frame(&r.rx, now_us);
                let t_node = bus.now_ns();
                let reaction = send(bus, node, out.as_ref(), rep)?;
                let t_sent = bus.now_ns();
                node.after_send(&out, now_us);
                if reaction {
                    telemetry.push(Event::Reaction(Stages {
                        wake_ns: r.woke_ns.saturating_sub(r.kernel_ns),
                        recv_ns: r.read_ns.saturating_sub(r.woke_ns),
                        node_ns: t_node.saturating_sub(r.read_ns),
                        send_ns: t_sent.saturating_sub(t_node),
                    }));
                }
                if t_sent.saturating_sub(r.read_ns) > period_ns {
                    rep.overruns += 1;
                    node.on_overrun();
                }
            }
            None if !bus_error && due_us > ended_us => {
                let late = bus.now_ns().saturating_sub(due_us * 1000);
                telemetry.push(Event::WakeLate(late));
                if late > period_ns / 4 {
                    rep.late_wakes += 1;
                }
            }
            None => {}
        }
        let now_us = bus.now_ns() / 1000;
        if now_us >= node.next_due_us() {
            node.set_latency(telemetry.summary());
            let out = node.on_due(now_us);
            send(bus, node, out.as_ref(), rep)?;
            node.after_send(&out, now_us);
        }
        let st = node.status();
        if st != status {
            status = st;
            telemetry.push(Event::Status(st));
        }
        if let Some(n) = notifier.as_deref_mut() {
            n.progress(now_us);
        }
        ended_us = now_us;
    }
    Ok(())
}

/// What a threaded run returns: the node and bus back, and what was measured.
#[derive(Debug)]
pub struct Finished<N, B> {
    /// The node, after its shutdown frames.
    pub node: N,
    /// The bus.
    pub bus: B,
    /// The loop's counters (`Err`: the I/O error that ended it).
    pub result: Result<LoopReport, LoopError>,
    /// The telemetry side's histograms.
    pub latency: telemetry::LatencyReport,
    /// How the control thread ran (SCHED_FIFO, pinned, what was refused).
    pub thread: thread::RtThreadState,
}

/// How often the telemetry thread drains the ring.
const TELEMETRY_PERIOD: Duration = Duration::from_millis(5);
/// How often it publishes the latency summary to the control thread.
const SUMMARY_PERIOD: Duration = Duration::from_millis(100);
/// Ring capacity: seconds of events at 1 kHz, if the telemetry thread is starved.
const RING_EVENTS: usize = 8192;

/// Runs `node` on `bus` in a control thread set up by `rt`, with a telemetry thread (normal
/// priority) that hands the node's status changes to `on_status` (logging) and keeps the
/// histograms. Returns once `stop` is set or the node is finished, and both threads joined
/// (scoped threads: the node may borrow, e.g. a bench). The caller's thread only waits: the
/// shells of the ECU, the plant and the rig are this.
#[allow(clippy::too_many_arguments)]
pub fn run_threaded<N, B, F>(
    mut node: N,
    mut bus: B,
    epoch: Instant,
    cfg: LoopConfig,
    rt: thread::RtThreadConfig,
    notifier: Option<Notifier>,
    mut on_status: F,
    stop: std::sync::Arc<AtomicBool>,
) -> std::io::Result<Finished<N, B>>
where
    N: RtNode + Send,
    B: BlockingRx + CanTx + Send,
    F: FnMut(N::Status) + Send,
{
    let (mut link, mut sink) = telemetry::channel::<N::Status>(RING_EVENTS);
    let done = AtomicBool::new(false);
    std::thread::scope(|scope| {
        let telemetry_thread = std::thread::Builder::new()
            .name("telemetry".into())
            .spawn_scoped(scope, || {
                let _ = thread::leave(); // never real-time, whatever the spawning thread was
                let mut published = Instant::now();
                loop {
                    let last = done.load(Ordering::Acquire);
                    sink.drain(&mut on_status);
                    if last || published.elapsed() >= SUMMARY_PERIOD {
                        sink.publish();
                        published = Instant::now();
                    }
                    if last {
                        return sink;
                    }
                    std::thread::sleep(TELEMETRY_PERIOD);
                }
            })?;
        let control = std::thread::Builder::new()
            .name("control".into())
            .stack_size(thread::STACK_BYTES)
            .spawn_scoped(scope, || {
                let mut state = thread::enter(&rt);
                let mut notifier = notifier;
                let result = run(
                    &mut node,
                    &mut bus,
                    epoch,
                    cfg,
                    &mut link,
                    notifier.as_mut(),
                    &stop,
                );
                if state.sched_fifo {
                    state.warnings.extend(thread::leave());
                }
                (result, state, link.dropped())
            });
        let control = match control {
            Ok(h) => h,
            Err(e) => {
                done.store(true, Ordering::Release);
                let _ = telemetry_thread.join();
                return Err(e);
            }
        };
        let joined = control.join();
        done.store(true, Ordering::Release);
        let sink = telemetry_thread
            .join()
            .map_err(|_| std::io::Error::other("telemetry thread panicked"))?;
        let (result, thread, dropped) =
            joined.map_err(|_| std::io::Error::other("control thread panicked"))?;
        Ok((result, sink.report(dropped), thread))
    })
    .map(|(result, latency, thread)| Finished {
        node,
        bus,
        result,
        latency,
        thread,
    })
}
