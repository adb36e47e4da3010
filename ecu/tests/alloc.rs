//! Zero heap allocations per cycle: a counting global allocator over 10,000 steady-state
//! cycles of the node (check + decode + estimate + control + protect + encode + watchdog).
use can_protocol::{RxFrame, Sender, SensorSample};
use ecu::config::EcuConfig;
use ecu::node::EcuNode;
use std::alloc::{GlobalAlloc, Layout, System};

struct Counting;

thread_local! {
    // Count only on the measuring thread, in a counter of its own (libtest's threads and the
    // other test allocate meanwhile).
    static ON: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
    static ALLOCS: std::cell::Cell<u64> = const { std::cell::Cell::new(0) };
}

fn count() {
    if ON.try_with(|c| c.get()).unwrap_or(false) {
        let _ = ALLOCS.try_with(|n| n.set(n.get() + 1));
    }
}

fn allocs() -> u64 {
    ALLOCS.with(|n| n.get())
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static A: Counting = Counting;

/// Allocations counted on this thread over 10,000 ACTIVE cycles of a node built from `cfg`,
/// and the commands it sent in all.
fn steady_state_allocations(cfg: &EcuConfig) -> (u64, u64) {
    // Sanity: the counter does count on this thread.
    ON.with(|c| c.set(true));
    let probe = allocs();
    std::hint::black_box(vec![1u8; 16]);
    assert!(allocs() > probe);
    ON.with(|c| c.set(false));
    let mut node = EcuNode::new(cfg);
    let mut tx = Sender::<SensorSample>::new();
    let mut cycle = |k: u64, node: &mut EcuNode| {
        let t = k * 1000;
        let x = 0.01 * (k as f64 * 0.006).sin();
        let f = tx
            .encode(&SensorSample {
                position_m: x,
                accel_mps2: -0.3 * x,
            })
            .unwrap();
        let out = node.on_frame(&RxFrame { frame: f, t_us: t });
        let tick = node.on_tick(t + 5);
        std::hint::black_box((out, tick));
    };
    for k in 0..200 {
        cycle(k, &mut node); // reach ACTIVE
    }
    let before = allocs();
    ON.with(|c| c.set(true));
    for k in 200..10_200 {
        cycle(k, &mut node);
    }
    ON.with(|c| c.set(false));
    (allocs() - before, node.counters().commands)
}

#[test]
fn no_allocation_in_10000_steady_state_cycles() {
    let (n, commands) = steady_state_allocations(&EcuConfig::car());
    assert_eq!(n, 0, "{n} allocations in 10,000 cycles");
    assert_eq!(commands, 10_200);
}

#[test]
fn no_allocation_with_the_dead_zone_inverse_on() {
    let cfg =
        EcuConfig::rig().with_compensation_kind(ecu::config::CompensationKind::DeadZoneInverse);
    let (n, commands) = steady_state_allocations(&cfg);
    assert_eq!(
        n, 0,
        "{n} allocations in 10,000 cycles (rig, dead-zone inverse)"
    );
    assert_eq!(commands, 10_200);
}

/// A bus on a virtual clock for the control thread: one sensor frame every period, delivered
/// at once; counts allocations on the control thread between frame `start` and `end`, then
/// stops the loop.
struct FakeBus {
    tx: Sender<SensorSample>,
    now_ns: u64,
    k: u64,
    start: u64,
    end: u64,
    sent: u64,
    result: std::sync::Arc<std::sync::atomic::AtomicU64>,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

impl can_transport::BlockingRx for FakeBus {
    fn recv_deadline(
        &mut self,
        deadline: std::time::Instant,
    ) -> Result<Option<can_transport::Received>, can_transport::RxError> {
        let _ = deadline; // a frame is always due before the 1 ms tick: virtual time
        self.k += 1;
        if self.k == self.start {
            ON.with(|c| c.set(true));
        }
        if self.k == self.end {
            ON.with(|c| c.set(false));
            self.result
                .store(allocs(), std::sync::atomic::Ordering::SeqCst);
            self.stop.store(true, std::sync::atomic::Ordering::SeqCst);
        }
        self.now_ns = self.k * 1_000_000;
        let x = 0.01 * (self.k as f64 * 0.006).sin();
        let frame = self
            .tx
            .encode(&SensorSample {
                position_m: x,
                accel_mps2: -0.3 * x,
            })
            .unwrap();
        let t = self.now_ns;
        self.now_ns += 20_000; // 20 us from stamp to read
        Ok(Some(can_transport::Received {
            rx: RxFrame {
                frame,
                t_us: t / 1000,
            },
            kernel_ns: t,
            woke_ns: t + 10_000,
            read_ns: t + 20_000,
        }))
    }
    fn take_bus_error(&mut self) -> Option<(can_protocol::BusErrorReport, u64)> {
        None
    }
    fn now_ns(&self) -> u64 {
        self.now_ns
    }
}

impl can_transport::CanTx for FakeBus {
    fn try_send(&mut self, _f: &can_protocol::CanFrame) -> Result<(), can_transport::TxError> {
        self.sent += 1;
        Ok(())
    }
}

/// `node` on `bus` in a control thread of the real-time shell (no SCHED_FIFO), until `stop`.
fn run_control_thread<B>(
    node: ecu::rt::EcuRt,
    bus: B,
    period_us: u64,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> rt_shell::Finished<ecu::rt::EcuRt, B>
where
    B: can_transport::BlockingRx + can_transport::CanTx + Send,
{
    rt_shell::run_threaded(
        node,
        bus,
        std::time::Instant::now(),
        rt_shell::LoopConfig { period_us },
        rt_shell::thread::RtThreadConfig {
            priority: 0,
            cpu: None,
            prefault_stack_bytes: 64 * 1024,
        },
        None,
        |_| {},
        stop,
    )
    .unwrap()
}

#[test]
fn control_thread_allocates_nothing_in_10000_steady_state_cycles() {
    use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
    use std::sync::Arc;
    let cfg = EcuConfig::car();
    let stop = Arc::new(AtomicBool::new(false));
    let result = Arc::new(AtomicU64::new(u64::MAX));
    let bus = FakeBus {
        tx: Sender::new(),
        now_ns: 0,
        k: 0,
        start: 200,
        end: 10_200,
        sent: 0,
        result: result.clone(),
        stop: stop.clone(),
    };
    // With the live values published as the ECU binary does (for the diagnostic thread).
    let (live_tx, live_rx) = triple_buffer::triple_buffer(&ecu::rt::EcuLive::default());
    let node = ecu::rt::EcuRt::new(EcuNode::new(&cfg), cfg.period_us, 0).with_live(live_tx);
    let fin = run_control_thread(node, bus, cfg.period_us, stop);
    let rep = fin.result.unwrap();
    let n = result.load(Ordering::SeqCst);
    assert_eq!(
        n, 0,
        "{n} allocations on the control thread in 10,000 cycles"
    );
    assert_eq!(rep.frames_in, 10_200);
    // one per frame, and the SAFE command of the shutdown
    assert_eq!(fin.node.node().counters().commands, 10_201);
    // The telemetry thread got the reactions (20 us stamp-to-read, then node and send), each
    // one delivered or counted as dropped. The loop runs on a virtual clock as fast as the
    // host allows: a fast host finishes the 10,200 cycles within one telemetry period and the
    // ring (8,192 events) drops the rest, by design; how many depends on the host's speed.
    let l = &fin.latency;
    assert!(l.reaction_us.count + l.events_dropped >= 10_200, "{l:?}");
    assert!(l.reaction_us.count >= 8_000, "{l:?}");
    assert!(
        fin.latency.breakdown_us.wake.p50 >= 9.9,
        "{:?}",
        fin.latency
    );
    assert!(fin.bus.sent >= 10_200);
    drop(live_rx);
}

#[test]
fn no_allocation_with_the_production_observer_schedule() {
    let cfg = EcuConfig::car_production();
    assert!(cfg.controller.observer_schedule);
    let (n, commands) = steady_state_allocations(&cfg);
    assert_eq!(n, 0, "{n} allocations in 10,000 cycles (car-production)");
    assert_eq!(commands, 10_200);
}

/// [`FakeBus`] with a hook run on the control thread before each frame (its number passed).
struct HookedBus<F: FnMut(u64)> {
    bus: FakeBus,
    hook: F,
}

impl<F: FnMut(u64)> can_transport::BlockingRx for HookedBus<F> {
    fn recv_deadline(
        &mut self,
        deadline: std::time::Instant,
    ) -> Result<Option<can_transport::Received>, can_transport::RxError> {
        (self.hook)(self.bus.k + 1);
        self.bus.recv_deadline(deadline)
    }
    fn take_bus_error(&mut self) -> Option<(can_protocol::BusErrorReport, u64)> {
        None
    }
    fn now_ns(&self) -> u64 {
        self.bus.now_ns
    }
}

impl<F: FnMut(u64)> can_transport::CanTx for HookedBus<F> {
    fn try_send(&mut self, f: &can_protocol::CanFrame) -> Result<(), can_transport::TxError> {
        self.bus.try_send(f)
    }
}

#[test]
fn control_thread_allocates_nothing_with_xcp_sampling_an_online_calibration_and_a_self_test() {
    use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
    use std::sync::Arc;
    let cfg = EcuConfig::car();
    let stop = Arc::new(AtomicBool::new(false));
    let result = Arc::new(AtomicU64::new(u64::MAX));
    let desc = xcp::Description::shipped();
    let (link, mut samples) = ecu::rt::XcpLink::new(&desc).unwrap();
    let (control, mut remote) = ecu::rt::ControlLink::new();
    let answers = Arc::new(AtomicU64::new(0));
    // A configuration the XCP thread validated (S 4, v_max 50), arriving at frame 5,000,
    // inside the counted window (frames 200 to 10,200).
    let mut tuned = cfg;
    tuned.controller.s = 4.0;
    tuned.limits.v_max = 50.0;
    tuned.validate().unwrap();
    let bus = HookedBus {
        bus: FakeBus {
            tx: Sender::new(),
            now_ns: 0,
            k: 0,
            start: 200,
            end: 10_200,
            sent: 0,
            result: result.clone(),
            stop: stop.clone(),
        },
        hook: {
            let answers = answers.clone();
            move |k| {
                // The requesting thread's part runs here between two frames; the answers are
                // counted: 1 = the calibration applied, 2 = the self-test started (this fake
                // sensor's acceleration does not fit its position: the monitor holds SAFE).
                if k == 5_000 {
                    let _ = remote.send(ecu::rt::ControlRequest::Retune {
                        cfg: tuned,
                        needs_safe: false,
                    });
                }
                if k == 5_100 {
                    let ok = remote
                        .try_ack()
                        .is_some_and(|a| a.applied && a.node.is_none());
                    answers.fetch_add(u64::from(ok), Ordering::SeqCst);
                    let p = ecu::self_test::SelfTestParams {
                        command: 100.0,
                        baseline_frames: 10,
                        pulse_frames: 10,
                        window: (2, 5),
                        max_accel_mps2: 5.0,
                        expected_step_mps2: 0.3,
                        ratio_band: (0.5, 2.0),
                    };
                    let _ = remote.send(ecu::rt::ControlRequest::SelfTestStart(p));
                }
                if k == 5_200 {
                    let started = remote.try_ack().is_some_and(|a| a.applied);
                    answers.fetch_add(2 * u64::from(started), Ordering::SeqCst);
                }
            }
        },
    };
    // The XCP thread's stand-in drains the samples while the loop runs.
    let done = Arc::new(AtomicBool::new(false));
    let cycle = desc
        .measurements
        .iter()
        .position(|m| m.name == "cycle")
        .unwrap();
    let drain = {
        let done = done.clone();
        std::thread::spawn(move || {
            let (mut n, mut last, mut monotone) = (0u64, 0.0f64, true);
            loop {
                let finished = done.load(Ordering::SeqCst);
                while let Ok(s) = samples.pop() {
                    n += 1;
                    monotone &= s.values[cycle] >= last;
                    last = s.values[cycle];
                }
                if finished {
                    return (n, last, monotone);
                }
                std::thread::yield_now();
            }
        })
    };
    let node = ecu::rt::EcuRt::new(EcuNode::new(&cfg), cfg.period_us, 0)
        .with_xcp(link)
        .with_control(control);
    let fin = run_control_thread(node, bus, cfg.period_us, stop);
    done.store(true, Ordering::SeqCst);
    let (n_samples, last_cycle, monotone) = drain.join().unwrap();
    let n = result.load(Ordering::SeqCst);
    assert_eq!(
        n, 0,
        "{n} allocations on the control thread in 10,000 cycles with XCP"
    );
    let rt = &fin.node;
    let dropped = rt.xcp().unwrap().dropped();
    let commands = rt.node().counters().commands;
    // every command frame (control event) and status frame (status event) sampled: taken or
    // counted as dropped (the fake bus runs faster than real time, the ring holds 256)
    assert!(
        n_samples + dropped >= commands,
        "{n_samples} + {dropped} < {commands}"
    );
    assert!(monotone && last_cycle > 0.0, "cycle counter {last_cycle}");
    assert_eq!(
        answers.load(Ordering::SeqCst),
        3,
        "the calibration applied and the self-test started"
    );
    let st = rt.node().self_test_report();
    assert_eq!(
        (st.run, st.status),
        (1, ecu::self_test::SelfTestStatus::Failed),
        "the self-test ran to its end (this fake actuator does not push): {st:?}"
    );
    assert_eq!(
        rt.node().core().limits.v_max,
        50.0,
        "the calibration was applied"
    );
}
