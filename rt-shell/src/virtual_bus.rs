//! A bus on a virtual clock, for tests of nodes on the control loop: time jumps to the next
//! scheduled frame or to the deadline, whichever is first; what the loop sends is recorded.
//! It allocates (its queues grow), so it is for functional tests, not for the allocation test.

use can_protocol::{BusErrorReport, CanFrame, RxFrame};
use can_transport::{BlockingRx, CanTx, Received, RxError, TxError};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

/// A virtual-time bus: frames to deliver at given instants, frames sent with their instants.
#[derive(Debug)]
pub struct VirtualBus {
    epoch: Instant,
    now_ns: u64,
    inbox: VecDeque<(u64, CanFrame)>,
    sent: Vec<(u64, CanFrame)>,
    stop_at: Option<(u64, Arc<AtomicBool>)>,
}

impl VirtualBus {
    /// A bus whose time starts at 0 ns; `epoch` must be the one given to the loop.
    pub fn new(epoch: Instant) -> Self {
        Self {
            epoch,
            now_ns: 0,
            inbox: VecDeque::new(),
            sent: Vec::new(),
            stop_at: None,
        }
    }
    /// Deliver `frame` at `t_ns` (frames must be scheduled in time order).
    pub fn schedule(&mut self, t_ns: u64, frame: CanFrame) {
        self.inbox.push_back((t_ns, frame));
    }
    /// Set `stop` once virtual time reaches `t_ns` (a signal at that instant).
    pub fn stop_at(&mut self, t_ns: u64, stop: Arc<AtomicBool>) {
        self.stop_at = Some((t_ns, stop));
    }
    /// Frames sent, with the virtual time of their send \[ns\].
    pub fn sent(&self) -> &[(u64, CanFrame)] {
        &self.sent
    }
}

impl BlockingRx for VirtualBus {
    fn recv_deadline(&mut self, deadline: Instant) -> Result<Option<Received>, RxError> {
        let deadline_ns = deadline.saturating_duration_since(self.epoch).as_nanos() as u64;
        let next = self.inbox.front().map(|(t, _)| *t);
        let until = next
            .map_or(deadline_ns, |t| t.min(deadline_ns))
            .max(self.now_ns);
        if let Some((t, stop)) = &self.stop_at {
            if until >= *t {
                stop.store(true, Ordering::SeqCst);
            }
        }
        self.now_ns = until;
        match next {
            Some(t) if t <= deadline_ns => {
                let (t, frame) = self.inbox.pop_front().expect("front exists");
                let t = t.max(self.now_ns);
                Ok(Some(Received {
                    rx: RxFrame {
                        frame,
                        t_us: t / 1000,
                    },
                    kernel_ns: t,
                    woke_ns: t,
                    read_ns: t,
                }))
            }
            _ => Ok(None),
        }
    }
    fn take_bus_error(&mut self) -> Option<(BusErrorReport, u64)> {
        None
    }
    fn now_ns(&self) -> u64 {
        self.now_ns
    }
}

impl CanTx for VirtualBus {
    fn try_send(&mut self, frame: &CanFrame) -> Result<(), TxError> {
        self.sent.push((self.now_ns, *frame));
        Ok(())
    }
}
