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
