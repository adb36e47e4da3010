//! Transport traits. Nodes' shells are generic over `T: CanTx + CanRx`, so the same shell runs on
//! SocketCAN ([`crate::socketcan_transport::SocketCanTransport`]), the in-process bus
//! ([`crate::inproc::Endpoint`]) or a test fake.

use can_protocol::bus_error::BusErrorReport;
use can_protocol::frame::{CanFrame, RxFrame};
use std::future::Future;
use std::time::Instant;
use thiserror::Error;

/// Bus error reports a transport keeps until the shell takes them; more are dropped (and
/// counted where the transport has statistics), like frames on a full socket.
pub(crate) const BUS_ERROR_QUEUE: usize = 16;

/// Transmit error.
#[derive(Debug, Error)]
pub enum TxError {
    /// The transmit queue is full (ENOBUFS / in-process queue full). The frame was not sent;
    /// count it and carry on, never retry in a loop.
    #[error("transmit queue full")]
    QueueFull,
    /// The transport is closed (bus dropped, interface gone).
    #[error("transport closed")]
    Closed,
    /// Any other OS error.
    #[error("transmit failed: {0}")]
    Io(#[from] std::io::Error),
}

/// Receive error.
#[derive(Debug, Error)]
pub enum RxError {
    /// The transport is closed.
    #[error("transport closed")]
    Closed,
    /// OS error.
    #[error("receive failed: {0}")]
    Io(#[from] std::io::Error),
}

/// Non-blocking transmit.
pub trait CanTx {
    /// Queue one frame for transmission without blocking.
    fn try_send(&mut self, frame: &CanFrame) -> Result<(), TxError>;
}

/// Async receive with a deadline on the monotonic clock (`std::time::Instant`), whatever
/// runtime or timer the transport waits with.
///
/// Error frames (bus errors, error-passive, bus-off, restart) are not frames of the protocol:
/// a transport that receives them makes `recv_until` return `Ok(None)` early and keeps the
/// report for [`CanRx::take_bus_error`], so the shell reacts in the same wake-up. A shell
/// calls `take_bus_error` until `None` after every `recv_until`.
pub trait CanRx {
    /// The next received frame, or `Ok(None)` once `deadline` has passed without one, or
    /// earlier when a bus error report is waiting ([`CanRx::take_bus_error`]).
    fn recv_until(
        &mut self,
        deadline: Instant,
    ) -> impl Future<Output = Result<Option<RxFrame>, RxError>> + Send;

    /// The oldest bus error report not yet taken, with its receive time (`t_us` on the
    /// transport's time base). Transports without error reporting never have one.
    fn take_bus_error(&mut self) -> Option<(BusErrorReport, u64)> {
        None
    }
}

/// Counters a shell keeps about its transport use.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TxStats {
    /// Frames sent.
    pub sent: u64,
    /// Frames dropped because the queue was full.
    pub queue_full: u64,
}

impl TxStats {
    /// Send and count; returns whether the frame was queued. `QueueFull` is counted, other
    /// errors are returned.
    pub fn send<T: CanTx + ?Sized>(
        &mut self,
        tx: &mut T,
        frame: &CanFrame,
    ) -> Result<bool, TxError> {
        match tx.try_send(frame) {
            Ok(()) => {
                self.sent += 1;
                Ok(true)
            }
            Err(TxError::QueueFull) => {
                self.queue_full += 1;
                Ok(false)
            }
            Err(e) => Err(e),
        }
    }
}
