//! Does a lower-priority thread hammering the shared structures slow the control thread?
//!
//! The control side does what the loop does per frame around the node: a fixed piece of work
//! standing in for the node (a few microseconds of arithmetic), one `Event::Reaction` pushed
//! into the telemetry ring, one read of the latency summary's triple buffer; its own clock
//! times each iteration. Two runs in one process, each with a consumer thread:
//! - `normal`: the consumer drains the ring and publishes the summary every 5 ms (the shell's
//!   telemetry thread);
//! - `hammer`: the consumer drains and publishes in a tight loop, without pause.
//!
//! The two alternate in ten blocks each (a change in the machine's other load falls on both).
//! Prints each run's p50 / p99 / p99.9 of the iteration time and the ratio of the p99s (the
//! goal: the hammer changes the p99 by less than 5 %). A measurement, not a test: run it with
//! `cargo build --release -p rt-shell --example contention` and
//! `chrt -f 50 target/release/examples/contention [ITERATIONS]` (the control side at SCHED_FIFO,
//! the consumer back at SCHED_OTHER, as in the shell).

use rt_shell::telemetry::{channel, Event, Stages};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

fn work(seed: u64) -> u64 {
    // ~ the node's cycle: a few hundred floating-point operations
    let mut x = seed as f64 * 1e-3;
    for _ in 0..400 {
        x = (x * 1.000_001 + 0.5).sin();
    }
    x.to_bits()
}

fn run(iterations: usize, hammer: bool) -> Vec<u64> {
    let (mut link, mut sink) = channel::<u8>(8192);
    let done = Arc::new(AtomicBool::new(false));
    let d = done.clone();
    let consumer = std::thread::spawn(move || {
        let _ = rt_shell::thread::leave(); // the lower-priority side, as in the shell
        while !d.load(Ordering::Relaxed) {
            sink.drain(|_| {});
            sink.publish();
            if !hammer {
                std::thread::sleep(Duration::from_millis(5));
            }
        }
    });
    let mut times = Vec::with_capacity(iterations);
    let mut acc = 0u64;
    for i in 0..iterations {
        let t0 = Instant::now();
        acc ^= work(i as u64);
        link.push(Event::Reaction(Stages {
            wake_ns: 1_000,
            recv_ns: 1_000,
            node_ns: 1_000,
            send_ns: 1_000,
        }));
        acc ^= link.summary().count;
        times.push(t0.elapsed().as_nanos() as u64);
        // the loop waits for the next frame between iterations
        let until = Instant::now() + Duration::from_micros(50);
        while Instant::now() < until {
            std::hint::spin_loop();
        }
    }
    done.store(true, Ordering::Relaxed);
    consumer.join().unwrap();
    std::hint::black_box(acc);
    times.sort_unstable();
    times
}

fn q(sorted: &[u64], p: f64) -> f64 {
    sorted[((sorted.len() as f64 - 1.0) * p).round() as usize] as f64 / 1000.0
}

fn main() {
    let n: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(100_000);
    // A warm-up, then alternating blocks, so that a change in the machine's other load falls on
    // both alike.
    let _ = run(n / 10, false);
    let rounds = 10;
    let (mut normal, mut hammer) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for _ in 0..rounds {
        normal.extend(run(n / rounds, false));
        hammer.extend(run(n / rounds, true));
    }
    normal.sort_unstable();
    hammer.sort_unstable();
    for (name, t) in [("normal", &normal), ("hammer", &hammer)] {
        println!(
            "{name:<7} iterations {n}: p50 {:.3} us, p99 {:.3} us, p99.9 {:.3} us, max {:.3} us",
            q(t, 0.5),
            q(t, 0.99),
            q(t, 0.999),
            q(t, 1.0)
        );
    }
    println!(
        "p99 hammer / normal = {:.3} (goal < 1.05)",
        q(&hammer, 0.99) / q(&normal, 0.99)
    );
}
