//! SocketCAN transport (`socketcan` 4 with tokio).
//!
//! - Opened by interface name with kernel filters for the ids the node needs.
//! - `try_send` writes straight to the non-blocking socket: `EWOULDBLOCK` / `ENOBUFS` (the
//!   interface's transmit queue is full) is `TxError::QueueFull`, counted in [`SocketStats`],
//!   never retried.
//! - `recv_until` awaits one frame until a tokio deadline, kept to the microsecond by a
//!   timerfd ([`PreciseTimer`]; tokio's own timer rounds up to 1-2 ms). Without a timerfd it
//!   falls back to tokio's timer, counted in `SocketStats::coarse_deadlines`.
//! - Receive timestamps: the kernel's `SO_TIMESTAMPNS` arrival time (socketcan's
//!   `read_frame_with_timestamp`). That is a wall-clock time, so it is converted to the
//!   transport's monotonic time base by its age (`SystemTime::now() - stamp`, read together with
//!   `Instant::now()`), which is immune to wall-clock steps. If the option cannot be set, or an
//!   age is negative or over 1 s (clock stepped between stamp and read), the monotonic time at
//!   read is used instead and counted in `SocketStats::timestamp_fallbacks`.
//!   `t_us` = microseconds since the transport's epoch (its open time unless given).
//! - Error frames: the socket subscribes to the error classes in [`ERROR_CLASSES`]
//!   (`CAN_RAW_ERR_FILTER`; the kernel delivers error frames by that mask alone, whatever the
//!   id filters). `recv_until` turns one into a [`BusErrorReport`] kept for
//!   [`CanRx::take_bus_error`] and returns `Ok(None)` at once, so the shell reacts in the same
//!   wake-up.
//!
//! The host machines of this project have no CAN in the kernel: `open` then fails with
//! [`OpenError::NoCanSupport`] (errno 97) or [`OpenError::NoSuchInterface`] (errno 19).

use crate::precise_timer::PreciseTimer;
use crate::transport::{CanRx, CanTx, RxError, TxError};
use can_protocol::bus_error::{linux as err, BusErrorReport};
use can_protocol::frame::{id_parts, CanFrame, RxFrame};
use embedded_can::{Frame as _, Id};
use socketcan::{CanFilter, Frame as _};
use std::collections::VecDeque;
use std::time::{Duration, SystemTime};

/// The error classes a transport subscribes to (`CAN_RAW_ERR_FILTER`): every class of
/// `<linux/can/error.h>`. `CAN_ERR_BUSERROR` only arrives when the driver reports bus errors
/// (`ip link set canX type can berr-reporting on`); each one is counted.
pub const ERROR_CLASSES: u32 = err::CAN_ERR_TX_TIMEOUT
    | err::CAN_ERR_LOSTARB
    | err::CAN_ERR_CRTL
    | err::CAN_ERR_PROT
    | err::CAN_ERR_TRX
    | err::CAN_ERR_ACK
    | err::CAN_ERR_BUSOFF
    | err::CAN_ERR_BUSERROR
    | err::CAN_ERR_RESTARTED
    | err::CAN_ERR_CNT;

// More bus error reports than the queue holds are counted in `SocketStats::bus_errors_lost`.
use crate::transport::BUS_ERROR_QUEUE;
use thiserror::Error;

/// Why a SocketCAN interface could not be opened.
#[derive(Debug, Error)]
pub enum OpenError {
    /// The kernel has no CAN support (EAFNOSUPPORT).
    #[error("cannot open CAN interface {ifname}: this kernel has no SocketCAN support (socket(AF_CAN) failed: {source}); load the can and can-raw modules, or run in the VM test tier")]
    NoCanSupport {
        /// Interface name.
        ifname: String,
        /// OS error.
        source: std::io::Error,
    },
    /// No such interface (ENODEV).
    #[error("cannot open CAN interface {ifname}: no such device ({source}); create it, e.g. `ip link add dev {ifname} type vcan && ip link set up {ifname}`")]
    NoSuchInterface {
        /// Interface name.
        ifname: String,
        /// OS error.
        source: std::io::Error,
    },
    /// Any other error while opening or configuring the socket.
    #[error("cannot open CAN interface {ifname}: {what}: {source}")]
    Io {
        /// Interface name.
        ifname: String,
        /// The step that failed.
        what: &'static str,
        /// OS error.
        source: std::io::Error,
    },
}

/// Counters of a SocketCAN transport.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SocketStats {
    /// Frames written.
    pub sent: u64,
    /// Writes refused because the transmit queue was full (ENOBUFS / EWOULDBLOCK).
    pub queue_full: u64,
    /// Frames received.
    pub received: u64,
    /// Error frames received (reported through [`CanRx::take_bus_error`]).
    pub error_frames: u64,
    /// Error reports dropped because the shell did not take them (queue full).
    pub bus_errors_lost: u64,
    /// Receive timestamps taken from the monotonic clock instead of SO_TIMESTAMPNS.
    pub timestamp_fallbacks: u64,
    /// Receive deadlines kept by tokio's 1 ms timer because no timerfd could be created.
    pub coarse_deadlines: u64,
    /// Blocking reads (`DeadlineWait::SignalledRead`) ended by the `SO_RCVTIMEO` backstop:
    /// the deadline's signal did not interrupt them (should stay 0).
    pub read_backstops: u64,
}

/// A SocketCAN socket implementing [`CanTx`] and [`CanRx`].
#[derive(Debug)]
pub struct SocketCanTransport {
    sock: socketcan::tokio::CanSocket,
    ifname: String,
    epoch: tokio::time::Instant,
    kernel_timestamps: bool,
    timer: Option<PreciseTimer>,
    bus_errors: VecDeque<(BusErrorReport, u64)>,
    stats: SocketStats,
}

fn filter_for(id: Id) -> CanFilter {
    let (raw, ext) = id_parts(id);
    if ext {
        CanFilter::new(
            raw | libc::CAN_EFF_FLAG,
            libc::CAN_EFF_MASK | libc::CAN_EFF_FLAG,
        )
    } else {
        CanFilter::new(raw, libc::CAN_SFF_MASK | libc::CAN_EFF_FLAG)
    }
}

/// The error of opening `ifname`, named by its errno.
pub(crate) fn open_error(ifname: &str, e: std::io::Error) -> OpenError {
    match e.raw_os_error() {
        Some(libc::EAFNOSUPPORT) => OpenError::NoCanSupport {
            ifname: ifname.into(),
            source: e,
        },
        Some(libc::ENODEV) => OpenError::NoSuchInterface {
            ifname: ifname.into(),
            source: e,
        },
        _ => OpenError::Io {
            ifname: ifname.into(),
            what: "open",
            source: e,
        },
    }
}

/// Id filters for `ids` (all frames if empty), the error classes, and receive timestamps;
/// returns whether SO_TIMESTAMPNS could be enabled. One configuration for the tokio socket and
/// the blocking one ([`crate::blocking`]).
pub(crate) fn configure<S: socketcan::SocketOptions>(
    sock: &S,
    ifname: &str,
    ids: &[Id],
) -> Result<bool, OpenError> {
    if !ids.is_empty() {
        let filters: Vec<CanFilter> = ids.iter().map(|&id| filter_for(id)).collect();
        sock.set_filters(&filters).map_err(|e| OpenError::Io {
            ifname: ifname.into(),
            what: "set CAN_RAW_FILTER",
            source: e,
        })?;
    }
    sock.set_error_filter(ERROR_CLASSES)
        .map_err(|e| OpenError::Io {
            ifname: ifname.into(),
            what: "set CAN_RAW_ERR_FILTER",
            source: e,
        })?;
    Ok(sock.set_recv_timestamp(true).is_ok())
}

/// Microseconds of `now` since `epoch` at which the kernel stamped a frame whose wall-clock
/// stamp is `wall`, by its age (`SystemTime::now() - wall`): immune to wall-clock steps. `None`
/// without a stamp, or for an age that is negative or over 1 s (the clock stepped).
pub(crate) fn stamp_age(wall: Option<SystemTime>) -> Option<Duration> {
    wall.and_then(|w| SystemTime::now().duration_since(w).ok())
        .filter(|a| *a <= Duration::from_secs(1))
}

impl SocketCanTransport {
    /// Open `ifname`, receiving only `ids` (all frames if empty); `t_us` counts from now.
    /// Must be called inside a tokio runtime (an error otherwise).
    pub fn open(ifname: &str, ids: &[Id]) -> Result<Self, OpenError> {
        Self::open_with_epoch(ifname, ids, std::time::Instant::now())
    }

    /// Like [`open`](Self::open) with an explicit time base for `t_us` (share the shell's).
    /// Must be called inside a tokio runtime (the socket registers with its reactor).
    pub fn open_with_epoch(
        ifname: &str,
        ids: &[Id],
        epoch: std::time::Instant,
    ) -> Result<Self, OpenError> {
        if tokio::runtime::Handle::try_current().is_err() {
            let source = std::io::Error::other("must be called from within a tokio runtime");
            return Err(OpenError::Io {
                ifname: ifname.into(),
                what: "register with the tokio reactor",
                source,
            });
        }
        let sock = socketcan::tokio::CanSocket::open(ifname).map_err(|e| open_error(ifname, e))?;
        let kernel_timestamps = configure(&sock, ifname, ids)?;
        Ok(Self {
            sock,
            ifname: ifname.into(),
            epoch: tokio::time::Instant::from_std(epoch),
            kernel_timestamps,
            timer: PreciseTimer::new().ok(),
            bus_errors: VecDeque::with_capacity(BUS_ERROR_QUEUE),
            stats: SocketStats::default(),
        })
    }

    /// Interface name.
    pub fn ifname(&self) -> &str {
        &self.ifname
    }
    /// Whether SO_TIMESTAMPNS could be enabled.
    pub fn kernel_timestamps(&self) -> bool {
        self.kernel_timestamps
    }
    /// Counters.
    pub fn stats(&self) -> SocketStats {
        self.stats
    }

    fn mono_us(&self, at: tokio::time::Instant) -> u64 {
        at.saturating_duration_since(self.epoch).as_micros() as u64
    }

    fn stamp(&mut self, wall: Option<SystemTime>) -> u64 {
        let now = tokio::time::Instant::now();
        match stamp_age(wall) {
            Some(a) => self.mono_us(now.checked_sub(a).unwrap_or(self.epoch)),
            None => {
                self.stats.timestamp_fallbacks += 1;
                self.mono_us(now)
            }
        }
    }
}

fn to_socketcan(f: &CanFrame) -> Option<socketcan::CanFrame> {
    if f.is_remote_frame() {
        socketcan::CanFrame::new_remote(f.id(), f.dlc())
    } else {
        socketcan::CanFrame::new(f.id(), f.data())
    }
}

/// A received frame: a protocol frame, a bus error report, or neither (not representable).
pub(crate) enum Received {
    Frame(CanFrame),
    BusError(BusErrorReport),
    Unusable,
}

pub(crate) fn from_socketcan(f: &socketcan::CanFrame) -> Received {
    let frame = match f {
        socketcan::CanFrame::Data(d) => CanFrame::new_data(d.id(), d.data()),
        socketcan::CanFrame::Remote(r) => {
            <CanFrame as embedded_can::Frame>::new_remote(r.id(), r.dlc())
        }
        socketcan::CanFrame::Error(e) => {
            let data = e.data();
            let len = e.dlc().min(data.len());
            return match BusErrorReport::decode(e.id_word(), &data[..len]) {
                Ok(r) => Received::BusError(r),
                Err(_) => Received::Unusable,
            };
        }
    };
    frame.map_or(Received::Unusable, Received::Frame)
}

impl CanTx for SocketCanTransport {
    fn try_send(&mut self, frame: &CanFrame) -> Result<(), TxError> {
        let f = representable(frame)?;
        counted(self.sock.try_write_frame(f), &mut self.stats)
    }
}

/// `frame` as socketcan's, or the error of a frame it cannot carry.
pub(crate) fn representable(frame: &CanFrame) -> Result<socketcan::CanFrame, TxError> {
    to_socketcan(frame).ok_or_else(|| {
        TxError::Io(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "frame not representable",
        ))
    })
}

/// A non-blocking write's result, counted: `EWOULDBLOCK` / `ENOBUFS` is `QueueFull`.
pub(crate) fn counted(r: std::io::Result<()>, stats: &mut SocketStats) -> Result<(), TxError> {
    match r {
        Ok(()) => {
            stats.sent += 1;
            Ok(())
        }
        Err(e)
            if e.kind() == std::io::ErrorKind::WouldBlock
                || e.raw_os_error() == Some(libc::ENOBUFS) =>
        {
            stats.queue_full += 1;
            Err(TxError::QueueFull)
        }
        Err(e) => Err(TxError::Io(e)),
    }
}

type Read = (socketcan::CanFrame, Option<SystemTime>);

/// One frame from `sock`, with its kernel receive time when `stamped`.
async fn read(sock: &socketcan::tokio::CanSocket, stamped: bool) -> std::io::Result<Read> {
    if stamped {
        sock.read_frame_with_timestamp()
            .await
            .map(|(f, t)| (f, Some(t)))
    } else {
        sock.read_frame().await.map(|f| (f, None))
    }
}

impl SocketCanTransport {
    /// One frame, or `None` at `deadline` (a frame already queued wins over a passed deadline).
    /// Cancel-safe: the timer stays in place if the caller drops this future.
    async fn read_until(
        &mut self,
        deadline: tokio::time::Instant,
    ) -> std::io::Result<Option<Read>> {
        let stamped = self.kernel_timestamps;
        let Some(timer) = &self.timer else {
            self.stats.coarse_deadlines += 1;
            return match tokio::time::timeout_at(deadline, read(&self.sock, stamped)).await {
                Err(_elapsed) => Ok(None),
                Ok(r) => r.map(Some),
            };
        };
        timer.arm(deadline.saturating_duration_since(tokio::time::Instant::now()))?;
        tokio::select! {
            biased;
            r = read(&self.sock, stamped) => r.map(Some),
            r = timer.expired() => r.map(|()| None),
        }
    }
}

impl CanRx for SocketCanTransport {
    async fn recv_until(
        &mut self,
        deadline: std::time::Instant,
    ) -> Result<Option<RxFrame>, RxError> {
        let deadline = tokio::time::Instant::from_std(deadline);
        loop {
            let Some((f, wall)) = self.read_until(deadline).await? else {
                return Ok(None);
            };
            match from_socketcan(&f) {
                Received::Frame(frame) => {
                    self.stats.received += 1;
                    let t_us = self.stamp(wall);
                    return Ok(Some(RxFrame { frame, t_us }));
                }
                Received::BusError(report) => {
                    self.stats.error_frames += 1;
                    let t_us = self.stamp(wall);
                    if self.bus_errors.len() < BUS_ERROR_QUEUE {
                        self.bus_errors.push_back((report, t_us));
                    } else {
                        self.stats.bus_errors_lost += 1;
                    }
                    return Ok(None);
                }
                Received::Unusable => {}
            }
        }
    }

    fn take_bus_error(&mut self) -> Option<(BusErrorReport, u64)> {
        self.bus_errors.pop_front()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn open_failure_is_clear() {
        // On the host (no CAN) this is NoCanSupport; on a CAN-enabled kernel NoSuchInterface.
        let e = SocketCanTransport::open("nosuchcan9", &[]).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("nosuchcan9"), "{msg}");
        assert!(
            matches!(
                e,
                OpenError::NoCanSupport { .. } | OpenError::NoSuchInterface { .. }
            ),
            "{e:?}"
        );
    }

    #[test]
    fn open_outside_a_runtime_is_an_error_not_a_panic() {
        let e = SocketCanTransport::open("vcan0", &[]).unwrap_err();
        assert!(e.to_string().contains("tokio runtime"), "{e}");
    }

    /// Needs a real (v)can interface: set `CAN_TEST_IFACE=vcan0` (the vcan tier's
    /// test_transport_on_vcan.py does).
    #[tokio::test]
    async fn vcan_round_trip_with_filters() {
        let Ok(ifname) = std::env::var("CAN_TEST_IFACE") else {
            eprintln!("SKIPPED vcan_round_trip_with_filters: CAN_TEST_IFACE is not set (host kernel has no CAN; runs in the VM tier)");
            return;
        };
        use can_protocol::views::{AppMessage, Command, SensorSample};
        let std_id = |id: u32| u16::try_from(id).expect("11-bit id");
        let (wanted, other) = (std_id(SensorSample::SPEC.id), std_id(Command::SPEC.id));
        let mut tx = SocketCanTransport::open(&ifname, &[]).expect("open tx");
        let mut rx =
            SocketCanTransport::open(&ifname, &[SensorSample::SPEC.can_id()]).expect("open rx");
        tx.try_send(&CanFrame::new_standard(other, &[1]).unwrap())
            .unwrap();
        tx.try_send(&CanFrame::new_standard(wanted, &[2, 3]).unwrap())
            .unwrap();
        let deadline = std::time::Instant::now() + Duration::from_secs(2);
        let got = rx
            .recv_until(deadline)
            .await
            .unwrap()
            .expect("frame before deadline");
        assert_eq!(
            got.frame.raw_id(),
            u32::from(wanted),
            "the kernel filter drops the other id"
        );
        assert_eq!(got.frame.data(), &[2, 3]);
        let none = rx
            .recv_until(std::time::Instant::now() + Duration::from_millis(50))
            .await
            .unwrap();
        assert!(none.is_none());
        eprintln!(
            "kernel timestamps: {}, stats {:?}",
            rx.kernel_timestamps(),
            rx.stats()
        );
    }
}
