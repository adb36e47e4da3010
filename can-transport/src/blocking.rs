//! A blocking SocketCAN socket for a dedicated real-time thread (`rt-shell`): one wake-up per
//! frame, no runtime, no heap after `open`.
//!
//! - [`BlockingRx::recv_deadline`] waits in one `ppoll(2)` on the socket with the time left to
//!   the deadline (an hrtimer; a SCHED_FIFO thread has no timer slack), then reads one frame
//!   with `recvmsg(2)` and its `SO_TIMESTAMPNS` kernel stamp (socketcan's
//!   `read_frame_with_timestamp`). A timerfd would cost a second descriptor and a second
//!   syscall to re-arm per wait; `recvmmsg` batches frames that, at one sensor frame per
//!   cycle, never queue up.
//! - It reports the three instants of a receive ([`Received`]): the kernel's stamp, the
//!   thread's wake-up (`ppoll` returned) and the end of the read, so the shell can break a
//!   reaction down.
//! - Error frames become [`BusErrorReport`]s kept for [`BlockingRx::take_bus_error`] in a
//!   queue allocated at open ([`BUS_ERROR_QUEUE`], more are counted as lost), as in the tokio
//!   transport.
//!
//! embedded-can's `blocking::Can` has neither a deadline nor a receive timestamp, hence the
//! crate's own [`BlockingRx`]; sending is the crate's [`CanTx`] (non-blocking, `QueueFull`).

use crate::socketcan_transport::{
    configure, counted, from_socketcan, open_error, representable, stamp_age, OpenError,
    Received as Read, SocketStats,
};
use crate::transport::{CanTx, RxError, TxError, BUS_ERROR_QUEUE};
use can_protocol::bus_error::BusErrorReport;
use can_protocol::frame::RxFrame;
use embedded_can::Id;
use socketcan::Socket as _;
use std::collections::VecDeque;
use std::os::fd::AsRawFd;
use std::time::Instant;

/// One received frame and the instants of its receive, in nanoseconds since the transport's
/// epoch (`rx.t_us` is the kernel stamp in microseconds, the nodes' time base).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Received {
    /// The frame, stamped with the kernel's receive time.
    pub rx: RxFrame,
    /// The kernel's receive stamp \[ns\] (the read time when there was none).
    pub kernel_ns: u64,
    /// When the wait returned \[ns\].
    pub woke_ns: u64,
    /// When the read (and the stamp's conversion) was done \[ns\].
    pub read_ns: u64,
}

/// A blocking receive with a deadline, for a thread that owns its transport.
pub trait BlockingRx {
    /// The next frame, or `Ok(None)` once `deadline` has passed without one, or earlier when a
    /// bus error report is waiting ([`BlockingRx::take_bus_error`]). Never waits past
    /// `deadline`.
    fn recv_deadline(&mut self, deadline: Instant) -> Result<Option<Received>, RxError>;
    /// The oldest waiting bus error report and its receive time \[us\].
    fn take_bus_error(&mut self) -> Option<(BusErrorReport, u64)>;
    /// Nanoseconds since the transport's epoch on its clock (CLOCK_MONOTONIC).
    fn now_ns(&self) -> u64;
}

/// A blocking SocketCAN socket implementing [`BlockingRx`] and [`CanTx`].
#[derive(Debug)]
pub struct BlockingSocketCan {
    sock: socketcan::CanSocket,
    ifname: String,
    epoch: Instant,
    kernel_timestamps: bool,
    bus_errors: VecDeque<(BusErrorReport, u64)>,
    stats: SocketStats,
}

fn ns_since(epoch: Instant, at: Instant) -> u64 {
    at.saturating_duration_since(epoch).as_nanos() as u64
}

impl BlockingSocketCan {
    /// Open `ifname`, receiving only `ids` (all frames if empty), with `epoch` as the time
    /// base of every stamp. The socket is non-blocking: waits are the deadline's `ppoll`.
    pub fn open(ifname: &str, ids: &[Id], epoch: Instant) -> Result<Self, OpenError> {
        let sock = socketcan::CanSocket::open(ifname).map_err(|e| open_error(ifname, e))?;
        let kernel_timestamps = configure(&sock, ifname, ids)?;
        sock.set_nonblocking(true).map_err(|e| OpenError::Io {
            ifname: ifname.into(),
            what: "set O_NONBLOCK",
            source: e,
        })?;
        Ok(Self {
            sock,
            ifname: ifname.into(),
            epoch,
            kernel_timestamps,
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

    /// Waits until the socket is readable or `deadline`; `Ok(false)` at the deadline.
    fn wait_readable(&self, deadline: Instant) -> std::io::Result<bool> {
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let ts = libc::timespec {
                tv_sec: left.as_secs() as libc::time_t,
                tv_nsec: left.subsec_nanos() as libc::c_long,
            };
            let mut pfd = libc::pollfd {
                fd: self.sock.as_raw_fd(),
                events: libc::POLLIN,
                revents: 0,
            };
            // SAFETY: one valid pollfd, a valid timespec, no signal mask change.
            let rc = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
            match rc {
                0 => return Ok(false),
                n if n > 0 => return Ok(true),
                _ => {
                    let e = std::io::Error::last_os_error();
                    if e.kind() != std::io::ErrorKind::Interrupted {
                        return Err(e);
                    }
                    if Instant::now() >= deadline {
                        return Ok(false);
                    }
                }
            }
        }
    }
}

impl BlockingRx for BlockingSocketCan {
    fn recv_deadline(&mut self, deadline: Instant) -> Result<Option<Received>, RxError> {
        loop {
            if !self.wait_readable(deadline)? {
                return Ok(None);
            }
            let woke = Instant::now();
            let (f, wall) = match if self.kernel_timestamps {
                self.sock
                    .read_frame_with_timestamp()
                    .map(|(f, t)| (f, Some(t)))
            } else {
                self.sock.read_frame().map(|f| (f, None))
            } {
                Ok(r) => r,
                // Readable but gone (another reader cannot exist; a spurious wake-up): wait on.
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => continue,
                Err(e) => return Err(e.into()),
            };
            let read = Instant::now();
            let read_ns = ns_since(self.epoch, read);
            let kernel_ns = match stamp_age(wall) {
                Some(age) => read_ns.saturating_sub(age.as_nanos() as u64),
                None => {
                    self.stats.timestamp_fallbacks += 1;
                    read_ns
                }
            };
            match from_socketcan(&f) {
                Read::Frame(frame) => {
                    self.stats.received += 1;
                    return Ok(Some(Received {
                        rx: RxFrame {
                            frame,
                            t_us: kernel_ns / 1000,
                        },
                        kernel_ns,
                        woke_ns: ns_since(self.epoch, woke),
                        read_ns,
                    }));
                }
                Read::BusError(report) => {
                    self.stats.error_frames += 1;
                    if self.bus_errors.len() < BUS_ERROR_QUEUE {
                        self.bus_errors.push_back((report, kernel_ns / 1000));
                    } else {
                        self.stats.bus_errors_lost += 1;
                    }
                    return Ok(None);
                }
                Read::Unusable => {}
            }
        }
    }

    fn take_bus_error(&mut self) -> Option<(BusErrorReport, u64)> {
        self.bus_errors.pop_front()
    }

    fn now_ns(&self) -> u64 {
        ns_since(self.epoch, Instant::now())
    }
}

impl CanTx for BlockingSocketCan {
    fn try_send(&mut self, frame: &can_protocol::frame::CanFrame) -> Result<(), TxError> {
        let f = representable(frame)?;
        counted(self.sock.write_frame(&f), &mut self.stats)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn open_failure_names_the_interface() {
        // On the host (no CAN) this is NoCanSupport; on a CAN-enabled kernel NoSuchInterface.
        let e = BlockingSocketCan::open("nosuchcan9", &[], Instant::now()).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("nosuchcan9"), "{msg}");
    }
}
