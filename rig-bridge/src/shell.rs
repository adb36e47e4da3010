//! Shells that run a [`BridgeNode`] on a bench and a CAN transport (SocketCAN or the in-process
//! bus). They own time, I/O and signals; the node stays pure.
//!
//! * Real time (a physical bench, or the simulated bench on a machine fast enough to hold
//!   1 kHz) is [`crate::rt::RigRt`] on rt-shell's control thread, the ECU's and the plant's
//!   shell; [`ShellOptions`] are its options.
//! * [`run_lockstep`] (simulated bench only; plant-emulator's lockstep timing): deterministic
//!   virtual time `k T`. After sending sensor frame k it waits for the valid command whose
//!   SensorCounterEcho answers it ([`BridgeNode::answered`]), at most `timeout` of wall time,
//!   then advances anyway (counted), so it never hangs. Received frames are stamped with the
//!   cycle's virtual time, as the in-process lockstep bus of [`crate::table5`] stamps them, so
//!   a run over SocketCAN in lockstep matches the in-process Table 5 run. For a slow machine
//!   (the emulated VM of the vcan tier), where real time cannot hold 1 kHz. With a
//!   `start_wait`, cycle 0 waits up to that long for its first answer, re-sending its sensor
//!   frame every `timeout`, before the bench moves: the run starts when the ECU is there (an
//!   ECU started first would see no sensor frame for T_safe and begin in SAFE).

use crate::bench::{Bench, BenchDrive};
use crate::node::{Actuation, BridgeNode};
use can_protocol::CanFrame;
use can_transport::{CanRx, CanTx, TxStats};

/// Feeds every waiting bus error report to the node (at `now_us`, or at the report's receive
/// time on the shell's clock when `None`) and logs controller state changes; returns whether
/// there was one. `recv_until` returns early for them: that is not a deadline.
fn take_bus_errors<T: CanRx>(node: &mut BridgeNode, io: &mut T, now_us: Option<u64>) -> bool {
    let mut any = false;
    while let Some((report, t_us)) = io.take_bus_error() {
        any = true;
        let before = node.bus_health().state();
        node.on_bus_error(&report, now_us.unwrap_or(t_us));
        let after = node.bus_health().state();
        if after != before {
            tracing::warn!(from = ?before, to = ?after, class = report.class, "CAN controller state");
        }
    }
    any
}
use std::future::Future;
use std::time::Duration;
use std::time::Instant;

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
    /// Lockstep: cycles advanced without an answering command.
    pub lockstep_timeouts: u64,
    /// Lockstep: sensor frames re-sent for a cycle whose answer had not come (`max_resends`,
    /// and cycle 0's `start_wait`).
    pub resends: u64,
}

impl RunSummary {
    pub(crate) fn new() -> RunSummary {
        RunSummary {
            reason: StopReason::Cycles,
            cycles: 0,
            deadline_misses: 0,
            bench_errors: 0,
            tx: TxStats::default(),
            final_status_sent: false,
            lockstep_timeouts: 0,
            resends: 0,
        }
    }
}

/// Called once per cycle after the drive is written and before the bench's
/// [`Bench::end_cycle`] (e.g. to tell the simulated bench which v was applied, for its metrics).
pub type OnCycle<'a, B> = &'a mut dyn FnMut(&mut B, &Actuation);

/// Options of the real-time cycle ([`crate::rt::RigRt`]).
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

/// Step 1 of a cycle: sample the bench and send the sensor frame (a read error latches FAULT).
fn sense_and_send<B: Bench, T: CanTx>(
    node: &mut BridgeNode,
    bench: &mut B,
    transport: &mut T,
    s: &mut RunSummary,
    now_us: u64,
) {
    match bench.sample() {
        Ok(sample) => {
            for f in node.sense(now_us, &sample).iter() {
                send(transport, &mut s.tx, f);
            }
        }
        Err(e) => {
            tracing::error!("bench read failed, motor off (FAULT latched): {e}");
            s.bench_errors += 1;
            node.fault();
        }
    }
}

/// Step 3: actuate, write the drive, the hook, send the status frames, end the bench cycle.
fn actuate_and_apply<B: Bench, T: CanTx>(
    node: &mut BridgeNode,
    bench: &mut B,
    transport: &mut T,
    s: &mut RunSummary,
    now_us: u64,
    on_cycle: &mut dyn FnMut(&mut B, &Actuation),
) {
    let (act, frames) = node.actuate(now_us);
    if let Err(e) = bench.apply(&act.drive) {
        tracing::error!("bench write failed, motor off (FAULT latched): {e}");
        s.bench_errors += 1;
        node.fault();
        let _ = bench.motor_off();
    }
    on_cycle(bench, &act);
    for f in frames.iter() {
        send(transport, &mut s.tx, f);
    }
    bench.end_cycle();
    s.cycles += 1;
}

/// Motor off and the final PlantStatus (state STOPPED).
fn stop<B: Bench, T: CanTx>(
    node: &mut BridgeNode,
    bench: &mut B,
    transport: &mut T,
    s: &mut RunSummary,
    now_us: u64,
) {
    let (drive, frame) = node.shutdown(now_us);
    debug_assert_eq!(drive, BenchDrive::OFF);
    if let Err(e) = bench.apply(&drive).and_then(|_| bench.motor_off()) {
        tracing::error!("motor off at shutdown failed: {e}");
    }
    if let Some(f) = frame {
        s.final_status_sent = send(transport, &mut s.tx, &f);
    }
}

/// Options of [`run_lockstep`].
#[derive(Debug, Clone, Copy)]
pub struct LockstepOptions {
    /// Virtual bus period [us].
    pub cycle_us: u64,
    /// Wall time to wait for the command answering a sensor frame before advancing anyway.
    pub timeout: Duration,
    /// Stop after this many cycles (None: until the shutdown future completes).
    pub max_cycles: Option<u64>,
    /// Cycle 0 only: wait up to this long for the first answer, re-sending the sensor frame
    /// every `timeout` (zero: cycle 0 is like every other cycle).
    pub start_wait: Duration,
    /// After a `timeout` without an answer, re-send the cycle's sensor frame (same value, bench
    /// not advanced) up to this many times before advancing anyway (0: plant-emulator's
    /// lockstep; at most [`MAX_RESENDS`], so the counters of one cycle stay distinct).
    pub max_resends: u32,
}

/// Largest [`LockstepOptions::max_resends`]: 15 frames of one cycle with distinct 4-bit alive
/// counters.
pub const MAX_RESENDS: u32 = 14;

impl Default for LockstepOptions {
    fn default() -> Self {
        LockstepOptions {
            cycle_us: 1000,
            timeout: Duration::from_millis(100),
            max_cycles: None,
            start_wait: Duration::ZERO,
            max_resends: 0,
        }
    }
}

/// Lockstep shell (virtual time; see the module docs). Stops after `max_cycles`, when
/// `shutdown` completes or when the transport fails, then turns the motor off and sends the
/// final PlantStatus (state STOPPED).
pub async fn run_lockstep<B, T, S>(
    node: &mut BridgeNode,
    bench: &mut B,
    transport: &mut T,
    shutdown: S,
    mut reset_estop: impl FnMut() -> bool,
    opts: LockstepOptions,
    on_cycle: OnCycle<'_, B>,
) -> RunSummary
where
    B: Bench,
    T: CanTx + CanRx,
    S: Future<Output = ()>,
{
    tokio::pin!(shutdown);
    let mut s = RunSummary::new();
    let start_deadline = Instant::now() + opts.start_wait;
    'run: loop {
        if opts.max_cycles.is_some_and(|m| s.cycles >= m) {
            break;
        }
        let now_us = s.cycles * opts.cycle_us;
        if reset_estop() {
            node.reset_estop();
        }
        sense_and_send(node, bench, transport, &mut s, now_us);
        let mut wall_deadline = Instant::now() + opts.timeout;
        let mut resent = 0;
        loop {
            let r = tokio::select! {
                biased;
                _ = &mut shutdown => { s.reason = StopReason::Signal; break 'run; }
                r = transport.recv_until(wall_deadline) => r,
            };
            match r {
                Ok(Some(mut rx)) => {
                    // Virtual receive time: the cycle the command is applied in.
                    rx.t_us = now_us;
                    node.on_frame(&rx);
                    if node.answered() {
                        break;
                    }
                }
                Ok(None) if take_bus_errors(node, transport, Some(now_us)) => {}
                Ok(None)
                    if (s.cycles == 0 && Instant::now() < start_deadline)
                        || resent < opts.max_resends.min(MAX_RESENDS) =>
                {
                    // No answer yet: the bench holds still, the cycle's sensor frame goes again.
                    if s.cycles > 0 {
                        resent += 1;
                    }
                    s.resends += 1;
                    for f in node.resend_sensor().iter() {
                        send(transport, &mut s.tx, f);
                    }
                    wall_deadline = Instant::now() + opts.timeout;
                }
                Ok(None) => {
                    s.lockstep_timeouts += 1;
                    break;
                }
                Err(e) => {
                    tracing::error!("CAN receive failed: {e}");
                    s.reason = StopReason::TransportClosed;
                    break 'run;
                }
            }
        }
        actuate_and_apply(node, bench, transport, &mut s, now_us, on_cycle);
    }
    let end_us = s.cycles * opts.cycle_us;
    stop(node, bench, transport, &mut s, end_us);
    s
}
