//! From the control thread to a lower-priority thread and back, without a lock.
//!
//! - The control thread pushes [`Event`]s (one per reaction, one per status change, one per
//!   late wake-up) into an `rtrb` single-producer / single-consumer ring: a push is a copy and
//!   an atomic store, never a wait; when the ring is full the event is dropped and counted.
//! - The telemetry side ([`TelemetrySink`]) owns the `hdrhistogram`s, so the control thread
//!   neither allocates nor iterates buckets. It publishes a [`LatencySummary`] through a
//!   `triple_buffer` that the control thread reads wait-free (the node reports it on the bus).
//!
//! Pure: no clock, no thread. The shell decides when to drain and publish.

use hdrhistogram::Histogram;
use serde::Serialize;

/// Durations of one reaction's stages \[ns\]: kernel stamp of the frame that triggered it to
/// the end of the send of the frame that answers it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Stages {
    /// Kernel receive stamp to the thread's wake-up (the wait returned).
    pub wake_ns: u64,
    /// Wake-up to the end of the read and the stamp's conversion.
    pub recv_ns: u64,
    /// The node's computation.
    pub node_ns: u64,
    /// The sends of what the node answered.
    pub send_ns: u64,
}

impl Stages {
    /// Kernel stamp to end of send.
    pub fn reaction_ns(&self) -> u64 {
        self.wake_ns + self.recv_ns + self.node_ns + self.send_ns
    }
}

/// What the control thread tells the telemetry thread.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Event<S> {
    /// One reaction (a frame in, its answer sent).
    Reaction(Stages),
    /// The node's status changed (logged by the telemetry side).
    Status(S),
    /// A timed wake-up (no frame) came this late after its deadline \[ns\].
    WakeLate(u64),
}

/// The latest latency figures, for the node to report \[us\].
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct LatencySummary {
    /// Reactions recorded.
    pub count: u64,
    /// Median reaction.
    pub p50_us: f64,
    /// 99th percentile.
    pub p99_us: f64,
    /// 99.9th percentile.
    pub p999_us: f64,
    /// Largest.
    pub max_us: f64,
}

/// The control thread's end of the link.
pub struct TelemetryLink<S> {
    events: rtrb::Producer<Event<S>>,
    summary: triple_buffer::Output<LatencySummary>,
    dropped: u64,
}

impl<S> std::fmt::Debug for TelemetryLink<S> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TelemetryLink")
            .field("dropped", &self.dropped)
            .finish()
    }
}

impl<S: Copy> TelemetryLink<S> {
    /// Queue `event`; a full ring drops it (counted in [`TelemetryLink::dropped`]).
    pub fn push(&mut self, event: Event<S>) {
        if self.events.push(event).is_err() {
            self.dropped += 1;
        }
    }
    /// The latest summary the telemetry side published (wait-free).
    pub fn summary(&mut self) -> LatencySummary {
        *self.summary.read()
    }
    /// Events dropped on a full ring.
    pub fn dropped(&self) -> u64 {
        self.dropped
    }
}

/// Percentiles of one histogram \[us\].
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Percentiles {
    /// Samples.
    pub count: u64,
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// 99.9th percentile.
    pub p999: f64,
    /// Largest.
    pub max: f64,
    /// Mean.
    pub mean: f64,
}

/// Per-stage percentiles \[us\].
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Breakdown {
    /// Kernel stamp to wake-up.
    pub wake: Percentiles,
    /// Read and stamp conversion.
    pub recv: Percentiles,
    /// Node computation.
    pub node: Percentiles,
    /// Sends.
    pub send: Percentiles,
}

/// Everything the telemetry side measured, for the exit report (`--latency-report`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct LatencyReport {
    /// Kernel receive stamp to end of send of the answer.
    pub reaction_us: Percentiles,
    /// The reaction's stages.
    pub breakdown_us: Breakdown,
    /// Lateness of timed wake-ups (no frame) after their deadline.
    pub wake_late_us: Percentiles,
    /// Events the control thread dropped on a full ring.
    pub events_dropped: u64,
}

fn histogram() -> Histogram<u64> {
    // 1 ns to 10 s at 3 significant digits: ~30 KiB, allocated once, on the telemetry side.
    Histogram::new_with_bounds(1, 10_000_000_000, 3).expect("valid static bounds")
}

fn percentiles(h: &Histogram<u64>) -> Percentiles {
    let us = |ns: u64| ns as f64 / 1000.0;
    if h.is_empty() {
        return Percentiles::default();
    }
    Percentiles {
        count: h.len(),
        p50: us(h.value_at_quantile(0.50)),
        p99: us(h.value_at_quantile(0.99)),
        p999: us(h.value_at_quantile(0.999)),
        max: us(h.max()),
        mean: h.mean() / 1000.0,
    }
}

/// The telemetry thread's end: histograms of what the control thread reported.
pub struct TelemetrySink<S> {
    events: rtrb::Consumer<Event<S>>,
    summary: triple_buffer::Input<LatencySummary>,
    reaction: Histogram<u64>,
    wake: Histogram<u64>,
    recv: Histogram<u64>,
    node: Histogram<u64>,
    send: Histogram<u64>,
    wake_late: Histogram<u64>,
}

impl<S> std::fmt::Debug for TelemetrySink<S> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TelemetrySink")
            .field("reactions", &self.reaction.len())
            .finish()
    }
}

/// A link and its sink; the ring holds `capacity` events (a few seconds of reactions).
pub fn channel<S: Copy>(capacity: usize) -> (TelemetryLink<S>, TelemetrySink<S>) {
    let (tx, rx) = rtrb::RingBuffer::new(capacity);
    let (input, output) = triple_buffer::triple_buffer(&LatencySummary::default());
    (
        TelemetryLink {
            events: tx,
            summary: output,
            dropped: 0,
        },
        TelemetrySink {
            events: rx,
            summary: input,
            reaction: histogram(),
            wake: histogram(),
            recv: histogram(),
            node: histogram(),
            send: histogram(),
            wake_late: histogram(),
        },
    )
}

impl<S: Copy> TelemetrySink<S> {
    /// Takes every queued event: records the durations, hands status changes to `on_status`.
    /// Returns how many were taken.
    pub fn drain(&mut self, mut on_status: impl FnMut(S)) -> usize {
        let mut n = 0;
        while let Ok(ev) = self.events.pop() {
            n += 1;
            match ev {
                Event::Reaction(s) => {
                    self.reaction.saturating_record(s.reaction_ns().max(1));
                    self.wake.saturating_record(s.wake_ns.max(1));
                    self.recv.saturating_record(s.recv_ns.max(1));
                    self.node.saturating_record(s.node_ns.max(1));
                    self.send.saturating_record(s.send_ns.max(1));
                }
                Event::Status(st) => on_status(st),
                Event::WakeLate(ns) => self.wake_late.saturating_record(ns.max(1)),
            }
        }
        n
    }

    /// Publishes the current reaction percentiles to the control thread.
    pub fn publish(&mut self) -> LatencySummary {
        let p = percentiles(&self.reaction);
        let s = LatencySummary {
            count: p.count,
            p50_us: p.p50,
            p99_us: p.p99,
            p999_us: p.p999,
            max_us: p.max,
        };
        self.summary.write(s);
        s
    }

    /// Everything measured so far; `events_dropped` is the control side's count.
    pub fn report(&self, events_dropped: u64) -> LatencyReport {
        LatencyReport {
            reaction_us: percentiles(&self.reaction),
            breakdown_us: Breakdown {
                wake: percentiles(&self.wake),
                recv: percentiles(&self.recv),
                node: percentiles(&self.node),
                send: percentiles(&self.send),
            },
            wake_late_us: percentiles(&self.wake_late),
            events_dropped,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reactions_reach_the_histograms_and_the_summary_reaches_the_link() {
        let (mut link, mut sink) = channel::<u8>(16);
        for i in 1..=100u64 {
            link.push(Event::Reaction(Stages {
                wake_ns: 1_000 * i,
                recv_ns: 2_000,
                node_ns: 3_000,
                send_ns: 4_000,
            }));
        }
        link.push(Event::Status(7)); // ring of 16: the rest dropped
        let mut seen = vec![];
        assert_eq!(sink.drain(|s| seen.push(s)), 16);
        assert!(seen.is_empty(), "the status came after the ring was full");
        assert_eq!(link.dropped(), 85);
        let s = sink.publish();
        assert_eq!(s.count, 16);
        assert_eq!(link.summary(), s);
        // the 16 kept: wake 1..16 us, so reaction 10..25 us
        assert!((s.max_us - 25.0).abs() < 0.05, "{s:?}");
        let r = sink.report(link.dropped());
        assert_eq!(r.breakdown_us.node.count, 16);
        assert!((r.breakdown_us.node.p50 - 3.0).abs() < 0.01, "{r:?}");
        assert_eq!(r.events_dropped, 85);
    }

    #[test]
    fn status_changes_are_handed_over_in_order() {
        let (mut link, mut sink) = channel::<u8>(8);
        link.push(Event::Status(1));
        link.push(Event::WakeLate(5_000));
        link.push(Event::Status(2));
        let mut seen = vec![];
        sink.drain(|s| seen.push(s));
        assert_eq!(seen, vec![1, 2]);
        assert_eq!(sink.report(0).wake_late_us.count, 1);
    }
}
