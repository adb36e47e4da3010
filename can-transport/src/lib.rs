//! Transports for the suspension CAN protocol: the shells' side of the bus.
//!
//! - [`transport`]: [`CanTx`] (`try_send`, never blocks, `TxError::QueueFull`), [`CanRx`]
//!   (`recv_until(deadline) -> Result<Option<RxFrame>, RxError>`), [`TxStats`].
//! - [`inproc`]: [`InprocBus`] / [`Endpoint`] (implements `CanTx`, `CanRx` and
//!   `embedded_can::nb::Can`), [`FaultConfig`], [`BusConfig`] (lockstep or realtime clock).
//! - [`socketcan_transport`]: [`SocketCanTransport::open`]`(ifname, &[Id])` (kernel filters,
//!   SO_TIMESTAMPNS receive timestamps, ENOBUFS -> `QueueFull`), [`OpenError`].
//! - [`blocking`]: [`BlockingSocketCan`] for a dedicated real-time thread ([`BlockingRx`]:
//!   `ppoll` or a signal-interrupted blocking `recvmsg` to a deadline ([`DeadlineWait`]), the
//!   receive's kernel, wake-up and read instants).
//! - [`precise_timer`]: a timerfd deadline that tokio's millisecond timer wheel cannot keep.
//!
//! The codec (frames, E2E, typed views) is `can-protocol`, which knows nothing of this crate.
#![deny(missing_docs)]

pub mod blocking;
pub mod inproc;
pub mod precise_timer;
pub mod socketcan_transport;
pub mod transport;

pub use blocking::{BlockingRx, BlockingSocketCan, DeadlineWait, Received};
pub use inproc::{
    BusClock, BusConfig, Endpoint, EndpointId, EndpointStats, FaultConfig, InprocBus,
};
pub use socketcan_transport::{OpenError, SocketCanTransport, SocketStats};
pub use transport::{CanRx, CanTx, RxError, TxError, TxStats};
