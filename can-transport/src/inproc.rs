//! In-process virtual CAN bus with real bus semantics, for simulation and tests.
//!
//! - Every endpoint sees every other endpoint's frames in one global (wire) order.
//! - Frames queued by `try_send` are *pending* until the bus transmits them; pending frames leave
//!   in CAN arbitration order (lowest id first, `embedded_can::Id`'s `Ord`), ties in send order.
//! - An endpoint does not receive its own frames unless `set_echo(true)`.
//! - Bounded queues: a full transmit queue is `TxError::QueueFull`; a full receive queue drops
//!   the frame and counts `rx_overflow` (like a socket receive buffer).
//! - Per-endpoint, seeded fault injection on what that endpoint *receives*: drop, corrupt (one
//!   bit flipped), duplicate, delay.
//!
//! # Time
//! Two clocks, chosen at construction:
//! - [`BusConfig::lockstep`] (virtual time): the driver owns time. It calls
//!   [`InprocBus::advance_to`]`(now_us)`, which sets the bus time, releases delayed frames due
//!   by then and transmits all pending frames (stamped `t_us = now_us`). [`InprocBus::flush`]
//!   transmits pending frames without changing the time. A single-threaded driver typically does:
//!   plant sends -> `advance_to(t)` -> ECU polls (`try_recv` / `embedded_can::nb::Can::receive`)
//!   and sends -> `flush()` -> plant polls. A delay fault of `d` us releases a frame at the first
//!   `advance_to(t)` with `t >= sent + d`.
//! - [`BusConfig::realtime`]: time is microseconds since the bus was created on tokio's clock
//!   (so `tokio::time::pause()` makes it virtual too); each `try_send` transmits at once, and
//!   receivers release delayed frames when their due time passes (`recv_until` sleeps until the
//!   earlier of the deadline and the next due frame).
//!
//! Async receivers are woken through a per-endpoint `tokio::sync::Notify`.
//!
//! Bus errors: [`InprocBus::inject_bus_error`] hands an endpoint a [`BusErrorReport`] as its
//! controller would (bounded queue; `recv_until` returns `Ok(None)` at once while one waits,
//! [`CanRx::take_bus_error`] takes it), for tests of the nodes' reactions.

use crate::transport::{CanRx, CanTx, RxError, TxError};
use can_protocol::bus_error::BusErrorReport;
use can_protocol::frame::{CanFrame, RxFrame};
use embedded_can::{Frame as _, Id};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::cmp::Ordering;
use std::collections::{BinaryHeap, VecDeque};
use std::sync::{Arc, Mutex, MutexGuard};
use tokio::sync::Notify;

/// Bus configuration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BusConfig {
    /// Clock and transmission mode.
    pub clock: BusClock,
    /// Pending frames allowed per endpoint before `QueueFull`.
    pub tx_queue_capacity: usize,
    /// Received frames buffered per endpoint before overflow drops.
    pub rx_queue_capacity: usize,
}

/// How the bus keeps time (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BusClock {
    /// Virtual time driven by `advance_to`; pending frames leave on `advance_to` / `flush`.
    Lockstep,
    /// tokio clock; frames leave at `try_send`.
    Realtime,
}

impl BusConfig {
    /// Virtual-time bus for a single-threaded lockstep driver (tx queue 32, rx queue 1024).
    pub fn lockstep() -> Self {
        Self {
            clock: BusClock::Lockstep,
            tx_queue_capacity: 32,
            rx_queue_capacity: 1024,
        }
    }
    /// Real-time bus for tokio tasks (tx queue 32, rx queue 1024).
    pub fn realtime() -> Self {
        Self {
            clock: BusClock::Realtime,
            ..Self::lockstep()
        }
    }
}

/// Faults applied to the frames one endpoint receives. Probabilities are per frame, in [0, 1].
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FaultConfig {
    /// RNG seed (ChaCha8): the same seed and traffic give the same faults.
    pub seed: u64,
    /// Probability a frame is lost.
    pub drop: f64,
    /// Probability one payload bit is flipped.
    pub corrupt: f64,
    /// Probability a frame is delivered twice.
    pub duplicate: f64,
    /// Probability a frame is delayed by `delay_us`.
    pub delay: f64,
    /// Delay applied to delayed frames (us).
    pub delay_us: u64,
    /// Only frames with these raw ids are faulted (`None` = all).
    pub only_ids: Option<Vec<u32>>,
}

impl FaultConfig {
    /// No faults.
    pub fn none() -> Self {
        Self::default()
    }
    fn active(&self) -> bool {
        self.drop > 0.0 || self.corrupt > 0.0 || self.duplicate > 0.0 || self.delay > 0.0
    }
}

/// Per-endpoint counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EndpointStats {
    /// Frames accepted by `try_send`.
    pub sent: u64,
    /// `try_send` calls refused with `QueueFull`.
    pub queue_full: u64,
    /// Frames placed in the receive queue (after faults).
    pub received: u64,
    /// Frames lost because the receive queue was full.
    pub rx_overflow: u64,
    /// Frames dropped by fault injection.
    pub fault_dropped: u64,
    /// Frames corrupted by fault injection.
    pub fault_corrupted: u64,
    /// Frames duplicated by fault injection.
    pub fault_duplicated: u64,
    /// Frames delayed by fault injection.
    pub fault_delayed: u64,
}

/// Index of an endpoint on its bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct EndpointId(pub usize);

struct Pending {
    frame: CanFrame,
    seq: u64,
    from: usize,
}
impl PartialEq for Pending {
    fn eq(&self, o: &Self) -> bool {
        self.cmp(o) == Ordering::Equal
    }
}
impl Eq for Pending {}
impl PartialOrd for Pending {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Pending {
    // BinaryHeap is a max-heap: reverse so the highest-priority (lowest) id, then oldest, pops first.
    fn cmp(&self, o: &Self) -> Ordering {
        (o.frame.id(), o.seq).cmp(&(self.frame.id(), self.seq))
    }
}

struct EpState {
    name: String,
    alive: bool,
    echo: bool,
    filter: Option<Vec<Id>>,
    faults: FaultConfig,
    rng: ChaCha8Rng,
    rx: VecDeque<RxFrame>,
    delayed: Vec<(u64, u64, CanFrame)>,
    pending: usize,
    stats: EndpointStats,
    bus_errors: VecDeque<(BusErrorReport, u64)>,
    notify: Arc<Notify>,
}

use crate::transport::BUS_ERROR_QUEUE;

struct BusState {
    now_us: u64,
    seq: u64,
    pending: BinaryHeap<Pending>,
    eps: Vec<EpState>,
    wire_frames: u64,
}

struct Shared {
    cfg: BusConfig,
    start: tokio::time::Instant,
    state: Mutex<BusState>,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, BusState> {
        // A panic while holding the lock cannot leave the state half-updated in a way that
        // matters for a test bus; keep going rather than propagate the poison.
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }
    fn now_us(&self, st: &BusState) -> u64 {
        match self.cfg.clock {
            BusClock::Lockstep => st.now_us,
            BusClock::Realtime => self.start.elapsed().as_micros() as u64,
        }
    }
}

/// The bus. Cheap to clone (shared handle).
#[derive(Clone)]
pub struct InprocBus {
    shared: Arc<Shared>,
}

impl core::fmt::Debug for InprocBus {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("InprocBus")
            .field("cfg", &self.shared.cfg)
            .finish()
    }
}

impl InprocBus {
    /// A new bus.
    pub fn new(cfg: BusConfig) -> Self {
        let state = BusState {
            now_us: 0,
            seq: 0,
            pending: BinaryHeap::new(),
            eps: Vec::new(),
            wire_frames: 0,
        };
        Self {
            shared: Arc::new(Shared {
                cfg,
                start: tokio::time::Instant::now(),
                state: Mutex::new(state),
            }),
        }
    }
    /// The configuration.
    pub fn config(&self) -> BusConfig {
        self.shared.cfg
    }
    /// Attach a new endpoint (no echo, no filter, no faults).
    pub fn endpoint(&self, name: &str) -> Endpoint {
        let mut st = self.shared.lock();
        let notify = Arc::new(Notify::new());
        st.eps.push(EpState {
            name: name.to_string(),
            alive: true,
            echo: false,
            filter: None,
            faults: FaultConfig::none(),
            rng: ChaCha8Rng::seed_from_u64(0),
            rx: VecDeque::new(),
            delayed: Vec::new(),
            pending: 0,
            stats: EndpointStats::default(),
            bus_errors: VecDeque::with_capacity(BUS_ERROR_QUEUE),
            notify: notify.clone(),
        });
        Endpoint {
            shared: self.shared.clone(),
            idx: st.eps.len() - 1,
            notify,
        }
    }
    /// Current bus time (us).
    pub fn now_us(&self) -> u64 {
        let st = self.shared.lock();
        self.shared.now_us(&st)
    }
    /// Lockstep: set the time (never backwards), release due delayed frames, transmit pending.
    /// On a realtime bus only the release and transmit happen.
    pub fn advance_to(&self, now_us: u64) {
        let mut st = self.shared.lock();
        if self.shared.cfg.clock == BusClock::Lockstep {
            st.now_us = st.now_us.max(now_us);
        }
        let now = self.shared.now_us(&st);
        transmit(&mut st, now, self.shared.cfg.rx_queue_capacity);
    }
    /// Transmit all pending frames at the current time.
    pub fn flush(&self) {
        let mut st = self.shared.lock();
        let now = self.shared.now_us(&st);
        transmit(&mut st, now, self.shared.cfg.rx_queue_capacity);
    }
    /// Frames that have gone over the wire so far.
    pub fn wire_frames(&self) -> u64 {
        self.shared.lock().wire_frames
    }
    /// Frames waiting for transmission.
    pub fn pending(&self) -> usize {
        self.shared.lock().pending.len()
    }
    /// Set the faults applied to what endpoint `id` receives (reseeds its RNG).
    pub fn set_faults(&self, id: EndpointId, faults: FaultConfig) {
        let mut st = self.shared.lock();
        if let Some(ep) = st.eps.get_mut(id.0) {
            ep.rng = ChaCha8Rng::seed_from_u64(faults.seed);
            ep.faults = faults;
        }
    }
    /// Counters of endpoint `id`.
    pub fn stats(&self, id: EndpointId) -> Option<EndpointStats> {
        self.shared.lock().eps.get(id.0).map(|e| e.stats)
    }
    /// Name of endpoint `id`.
    pub fn endpoint_name(&self, id: EndpointId) -> Option<String> {
        self.shared.lock().eps.get(id.0).map(|e| e.name.clone())
    }
    /// Endpoint `id`'s controller reports `report` now; returns whether it was queued (false:
    /// no such endpoint, or its queue is full).
    pub fn inject_bus_error(&self, id: EndpointId, report: BusErrorReport) -> bool {
        let mut st = self.shared.lock();
        let now = self.shared.now_us(&st);
        let Some(ep) = st.eps.get_mut(id.0).filter(|e| e.alive) else {
            return false;
        };
        if ep.bus_errors.len() >= BUS_ERROR_QUEUE {
            return false;
        }
        ep.bus_errors.push_back((report, now));
        ep.notify.notify_one();
        true
    }
}

fn release_due(ep: &mut EpState, now: u64, cap: usize) -> bool {
    if ep.delayed.is_empty() {
        return false;
    }
    ep.delayed.sort_by_key(|&(due, seq, _)| (due, seq));
    let n = ep.delayed.iter().take_while(|d| d.0 <= now).count();
    let due: Vec<_> = ep.delayed.drain(..n).collect();
    for (t, _, f) in due.iter() {
        push_rx(
            ep,
            RxFrame {
                frame: *f,
                t_us: *t,
            },
            cap,
        );
    }
    n > 0
}

fn push_rx(ep: &mut EpState, rx: RxFrame, cap: usize) {
    if ep.rx.len() >= cap {
        ep.stats.rx_overflow += 1;
    } else {
        ep.rx.push_back(rx);
        ep.stats.received += 1;
    }
}

fn transmit(st: &mut BusState, now: u64, cap: usize) {
    for ep in st.eps.iter_mut().filter(|e| e.alive) {
        if release_due(ep, now, cap) {
            ep.notify.notify_one();
        }
    }
    while let Some(p) = st.pending.pop() {
        st.wire_frames += 1;
        st.seq += 1;
        let seq = st.seq;
        if let Some(src) = st.eps.get_mut(p.from) {
            src.pending = src.pending.saturating_sub(1);
        }
        for (i, ep) in st.eps.iter_mut().enumerate() {
            if !ep.alive || (i == p.from && !ep.echo) {
                continue;
            }
            if let Some(f) = &ep.filter {
                if !f.contains(&p.frame.id()) {
                    continue;
                }
            }
            deliver(ep, p.frame, now, seq, cap);
            ep.notify.notify_one();
        }
    }
}

fn deliver(ep: &mut EpState, mut frame: CanFrame, now: u64, seq: u64, cap: usize) {
    let selected = match &ep.faults.only_ids {
        Some(ids) => ids.contains(&frame.raw_id()),
        None => true,
    };
    let faulted = ep.faults.active() && selected;
    if !faulted {
        push_rx(ep, RxFrame { frame, t_us: now }, cap);
        return;
    }
    let f = &ep.faults;
    let (p_drop, p_corrupt, p_dup, p_delay, delay_us) =
        (f.drop, f.corrupt, f.duplicate, f.delay, f.delay_us);
    // Always draw the same number of random values per frame so faults stay reproducible.
    let r: [f64; 4] = [ep.rng.gen(), ep.rng.gen(), ep.rng.gen(), ep.rng.gen()];
    let bit: u32 = ep.rng.gen();
    if r[0] < p_drop {
        ep.stats.fault_dropped += 1;
        return;
    }
    if r[1] < p_corrupt && frame.dlc() > 0 {
        let nbits = frame.dlc() as u32 * 8;
        let b = bit % nbits;
        frame.data_mut()[(b / 8) as usize] ^= 1 << (b % 8);
        ep.stats.fault_corrupted += 1;
    }
    let copies = if r[2] < p_dup {
        ep.stats.fault_duplicated += 1;
        2
    } else {
        1
    };
    for _ in 0..copies {
        if r[3] < p_delay && delay_us > 0 {
            ep.stats.fault_delayed += 1;
            ep.delayed.push((now.saturating_add(delay_us), seq, frame));
        } else {
            push_rx(ep, RxFrame { frame, t_us: now }, cap);
        }
    }
}

/// One node's connection to an [`InprocBus`].
pub struct Endpoint {
    shared: Arc<Shared>,
    idx: usize,
    notify: Arc<Notify>,
}

impl core::fmt::Debug for Endpoint {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Endpoint").field("idx", &self.idx).finish()
    }
}

impl Drop for Endpoint {
    fn drop(&mut self) {
        let mut st = self.shared.lock();
        if let Some(ep) = st.eps.get_mut(self.idx) {
            ep.alive = false;
            ep.rx.clear();
            ep.delayed.clear();
        }
    }
}

impl Endpoint {
    /// This endpoint's id on the bus.
    pub fn id(&self) -> EndpointId {
        EndpointId(self.idx)
    }
    /// A handle to the bus.
    pub fn bus(&self) -> InprocBus {
        InprocBus {
            shared: self.shared.clone(),
        }
    }
    fn with<R>(&self, f: impl FnOnce(&mut EpState) -> R) -> R {
        let mut st = self.shared.lock();
        f(&mut st.eps[self.idx])
    }
    /// Receive own frames too (off by default).
    pub fn set_echo(&mut self, echo: bool) {
        self.with(|e| e.echo = echo);
    }
    /// Only receive these ids (`None` = all), like kernel filters.
    pub fn set_filter(&mut self, ids: Option<Vec<Id>>) {
        self.with(|e| e.filter = ids);
    }
    /// Faults on what this endpoint receives (reseeds its RNG).
    pub fn set_faults(&mut self, faults: FaultConfig) {
        self.bus().set_faults(self.id(), faults);
    }
    /// Counters.
    pub fn stats(&self) -> EndpointStats {
        self.with(|e| e.stats)
    }
    /// Frames waiting in the receive queue.
    pub fn rx_len(&self) -> usize {
        self.with(|e| e.rx.len())
    }
    /// Non-blocking receive with timestamp.
    pub fn try_recv(&mut self) -> Option<RxFrame> {
        let mut st = self.shared.lock();
        let now = self.shared.now_us(&st);
        let cap = self.shared.cfg.rx_queue_capacity;
        let ep = &mut st.eps[self.idx];
        release_due(ep, now, cap);
        ep.rx.pop_front()
    }
    fn next_due_us(&self) -> Option<u64> {
        self.with(|e| e.delayed.iter().map(|d| d.0).min())
    }
}

impl CanTx for Endpoint {
    fn try_send(&mut self, frame: &CanFrame) -> Result<(), TxError> {
        let mut st = self.shared.lock();
        let cap = self.shared.cfg.tx_queue_capacity;
        let ep = &mut st.eps[self.idx];
        if ep.pending >= cap {
            ep.stats.queue_full += 1;
            return Err(TxError::QueueFull);
        }
        ep.pending += 1;
        ep.stats.sent += 1;
        st.seq += 1;
        let seq = st.seq;
        st.pending.push(Pending {
            frame: *frame,
            seq,
            from: self.idx,
        });
        if self.shared.cfg.clock == BusClock::Realtime {
            let now = self.shared.now_us(&st);
            transmit(&mut st, now, self.shared.cfg.rx_queue_capacity);
        }
        Ok(())
    }
}

impl CanRx for Endpoint {
    async fn recv_until(
        &mut self,
        deadline: std::time::Instant,
    ) -> Result<Option<RxFrame>, RxError> {
        let deadline = tokio::time::Instant::from_std(deadline);
        loop {
            let notify = self.notify.clone();
            let notified = notify.notified();
            tokio::pin!(notified);
            notified.as_mut().enable();
            if self.with(|e| !e.bus_errors.is_empty()) {
                return Ok(None);
            }
            if let Some(f) = self.try_recv() {
                return Ok(Some(f));
            }
            let now = tokio::time::Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            let mut wake = deadline;
            if self.shared.cfg.clock == BusClock::Realtime {
                if let Some(due) = self.next_due_us() {
                    wake = wake.min(self.shared.start + std::time::Duration::from_micros(due));
                }
            }
            tokio::select! {
                _ = &mut notified => {}
                _ = tokio::time::sleep_until(wake) => {}
            }
        }
    }

    fn take_bus_error(&mut self) -> Option<(BusErrorReport, u64)> {
        self.with(|e| e.bus_errors.pop_front())
    }
}

impl embedded_can::Error for TxError {
    fn kind(&self) -> embedded_can::ErrorKind {
        embedded_can::ErrorKind::Other
    }
}

impl embedded_can::nb::Can for Endpoint {
    type Frame = CanFrame;
    type Error = TxError;
    /// Queue a frame; `WouldBlock` when the transmit queue is full. Never replaces a pending frame.
    fn transmit(&mut self, frame: &CanFrame) -> nb::Result<Option<CanFrame>, TxError> {
        match self.try_send(frame) {
            Ok(()) => Ok(None),
            Err(TxError::QueueFull) => Err(nb::Error::WouldBlock),
            Err(e) => Err(nb::Error::Other(e)),
        }
    }
    /// Pop the next received frame; `WouldBlock` if none.
    fn receive(&mut self) -> nb::Result<CanFrame, TxError> {
        self.try_recv()
            .map(|r| r.frame)
            .ok_or(nb::Error::WouldBlock)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use embedded_can::StandardId;

    fn f(id: u16, b: u8) -> CanFrame {
        CanFrame::new_standard(id, &[b]).unwrap()
    }

    #[test]
    fn priority_order_global_order_and_no_echo() {
        let bus = InprocBus::new(BusConfig::lockstep());
        let mut a = bus.endpoint("a");
        let mut b = bus.endpoint("b");
        let mut c = bus.endpoint("c");
        a.try_send(&f(0x300, 1)).unwrap();
        b.try_send(&f(0x100, 2)).unwrap();
        a.try_send(&f(0x200, 3)).unwrap();
        b.try_send(&f(0x100, 4)).unwrap();
        assert_eq!(
            c.try_recv(),
            None,
            "nothing leaves before the bus transmits"
        );
        bus.advance_to(1000);
        let got: Vec<_> = std::iter::from_fn(|| c.try_recv())
            .map(|r| (r.frame.raw_id(), r.frame.data()[0], r.t_us))
            .collect();
        assert_eq!(
            got,
            vec![
                (0x100, 2, 1000),
                (0x100, 4, 1000),
                (0x200, 3, 1000),
                (0x300, 1, 1000)
            ]
        );
        let got_a: Vec<_> = std::iter::from_fn(|| a.try_recv())
            .map(|r| r.frame.data()[0])
            .collect();
        assert_eq!(got_a, vec![2, 4], "a sees only b's frames, in wire order");
        let got_b: Vec<_> = std::iter::from_fn(|| b.try_recv())
            .map(|r| r.frame.data()[0])
            .collect();
        assert_eq!(got_b, vec![3, 1]);
        b.set_echo(true);
        b.try_send(&f(0x10, 9)).unwrap();
        bus.flush();
        assert_eq!(b.try_recv().map(|r| r.frame.data()[0]), Some(9));
    }

    #[test]
    fn queue_full_and_rx_overflow() {
        let cfg = BusConfig {
            tx_queue_capacity: 2,
            rx_queue_capacity: 3,
            ..BusConfig::lockstep()
        };
        let bus = InprocBus::new(cfg);
        let mut a = bus.endpoint("a");
        let b = bus.endpoint("b");
        a.try_send(&f(1, 0)).unwrap();
        a.try_send(&f(1, 1)).unwrap();
        assert!(matches!(a.try_send(&f(1, 2)), Err(TxError::QueueFull)));
        assert_eq!(a.stats().queue_full, 1);
        bus.flush();
        a.try_send(&f(1, 3)).unwrap();
        a.try_send(&f(1, 4)).unwrap();
        bus.flush();
        assert_eq!(b.stats().received, 3);
        assert_eq!(b.stats().rx_overflow, 1);
        assert_eq!(b.rx_len(), 3);
    }

    #[test]
    fn nb_can_interface() {
        use embedded_can::nb::Can;
        let bus = InprocBus::new(BusConfig::lockstep());
        let mut a = bus.endpoint("a");
        let mut b = bus.endpoint("b");
        assert!(matches!(b.receive(), Err(nb::Error::WouldBlock)));
        assert!(matches!(a.transmit(&f(5, 7)), Ok(None)));
        bus.flush();
        assert_eq!(b.receive().unwrap().data(), &[7]);
    }

    #[test]
    fn filters() {
        let bus = InprocBus::new(BusConfig::lockstep());
        let mut a = bus.endpoint("a");
        let mut b = bus.endpoint("b");
        b.set_filter(Some(vec![Id::Standard(StandardId::new(0x20).unwrap())]));
        a.try_send(&f(0x10, 1)).unwrap();
        a.try_send(&f(0x20, 2)).unwrap();
        bus.flush();
        assert_eq!(b.try_recv().map(|r| r.frame.raw_id()), Some(0x20));
        assert_eq!(b.try_recv(), None);
    }

    fn run_faults(faults: FaultConfig, n: u8) -> (Vec<RxFrame>, EndpointStats) {
        let bus = InprocBus::new(BusConfig::lockstep());
        let mut a = bus.endpoint("a");
        let mut b = bus.endpoint("b");
        b.set_faults(faults);
        let mut out = Vec::new();
        for i in 0..n {
            a.try_send(&f(0x10, i)).unwrap();
            bus.advance_to(u64::from(i) * 1000);
            out.extend(std::iter::from_fn(|| b.try_recv()));
        }
        bus.advance_to(u64::from(n) * 1000 + 1_000_000);
        out.extend(std::iter::from_fn(|| b.try_recv()));
        (out, b.stats())
    }

    #[test]
    fn faults_are_seeded_and_counted() {
        let fc = FaultConfig {
            seed: 7,
            drop: 0.1,
            corrupt: 0.1,
            duplicate: 0.1,
            delay: 0.1,
            delay_us: 2500,
            only_ids: None,
        };
        let (x, sx) = run_faults(fc.clone(), 200);
        let (y, sy) = run_faults(fc, 200);
        assert_eq!(x, y, "same seed, same faults");
        assert_eq!(sx, sy);
        assert!(
            sx.fault_dropped > 5
                && sx.fault_corrupted > 5
                && sx.fault_duplicated > 5
                && sx.fault_delayed > 5,
            "{sx:?}"
        );
        assert_eq!(sx.received, 200 - sx.fault_dropped + sx.fault_duplicated);
        // Delayed frames arrive 2.5 ms late, so at the 3rd step after sending: out of order.
        let late = x.iter().filter(|r| r.t_us % 1000 == 500).count() as u64;
        assert!(late > 0);
        let corrupted = x
            .iter()
            .filter(|r| r.frame.data()[0] != (r.t_us / 1000) as u8 && r.t_us % 1000 == 0)
            .count();
        assert!(corrupted > 0);
    }

    #[test]
    fn only_ids_limits_faults() {
        let fc = FaultConfig {
            seed: 1,
            drop: 1.0,
            only_ids: Some(vec![0x99]),
            ..FaultConfig::none()
        };
        let (x, s) = run_faults(fc, 20);
        assert_eq!(x.len(), 20);
        assert_eq!(s.fault_dropped, 0);
    }

    #[tokio::test(start_paused = true)]
    async fn async_recv_until_with_deadline_and_delay() {
        let bus = InprocBus::new(BusConfig::realtime());
        let mut a = bus.endpoint("a");
        let mut b = bus.endpoint("b");
        b.set_faults(FaultConfig {
            seed: 3,
            delay: 1.0,
            delay_us: 5000,
            ..FaultConfig::none()
        });
        let t0 = tokio::time::Instant::now();
        let none = b
            .recv_until(t0.into_std() + std::time::Duration::from_millis(2))
            .await
            .unwrap();
        assert!(none.is_none());
        assert!(t0.elapsed() >= std::time::Duration::from_millis(2));
        a.try_send(&f(0x10, 1)).unwrap();
        let r = b
            .recv_until(t0.into_std() + std::time::Duration::from_millis(100))
            .await
            .unwrap()
            .unwrap();
        assert_eq!(r.frame.data(), &[1]);
        assert!(r.t_us >= 7000, "delayed by 5 ms: {}", r.t_us);
        // A frame sent from another task wakes a waiting receiver.
        let h = tokio::spawn(async move {
            tokio::time::sleep(std::time::Duration::from_millis(3)).await;
            a.try_send(&f(0x11, 2)).unwrap();
            a
        });
        b.set_faults(FaultConfig::none());
        let r = b
            .recv_until(std::time::Instant::now() + std::time::Duration::from_millis(50))
            .await
            .unwrap()
            .unwrap();
        assert_eq!(r.frame.raw_id(), 0x11);
        h.await.unwrap();
    }

    #[tokio::test(start_paused = true)]
    async fn injected_bus_error_ends_recv_until_early_and_is_taken_once() {
        use can_protocol::bus_error::linux::CAN_ERR_BUSOFF;
        let bus = InprocBus::new(BusConfig::realtime());
        let mut a = bus.endpoint("a");
        let b = bus.endpoint("b");
        assert!(a.take_bus_error().is_none());
        let report = BusErrorReport::new(CAN_ERR_BUSOFF, 0);
        let injector = bus.clone();
        let id = a.id();
        let h = tokio::spawn(async move {
            tokio::time::sleep(std::time::Duration::from_millis(3)).await;
            assert!(injector.inject_bus_error(id, report));
        });
        let t0 = tokio::time::Instant::now();
        let r = a
            .recv_until(t0.into_std() + std::time::Duration::from_secs(1))
            .await
            .unwrap();
        h.await.unwrap();
        assert!(r.is_none());
        let waited = t0.elapsed();
        assert!(waited < std::time::Duration::from_millis(10), "{waited:?}");
        let (got, t_us) = a.take_bus_error().expect("the injected report");
        assert_eq!(got, report);
        assert!(t_us >= 3000, "{t_us}");
        assert!(a.take_bus_error().is_none(), "taken once");
        assert!(
            !bus.inject_bus_error(EndpointId(99), report),
            "no such endpoint"
        );
        drop(b);
    }
}
