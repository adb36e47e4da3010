//! A blocking SocketCAN socket for a dedicated real-time thread (`rt-shell`): one wake-up per
//! frame, no runtime, no heap after `open`.
//!
//! - [`BlockingRx::recv_deadline`] waits for one frame until a deadline, in one of two ways
//!   ([`DeadlineWait`], chosen by measurement: `tests/python/tools/echo_paths.py` times both
//!   beside a bare blocking `read(2)` in one VM run):
//!   - `Ppoll`: one `ppoll(2)` on the non-blocking socket with the time left (an hrtimer; a
//!     SCHED_FIFO thread has no timer slack), then one `recvmsg(2)`.
//!   - `SignalledRead`: one blocking `recvmsg(2)`, with the deadline on a POSIX timer
//!     (CLOCK_MONOTONIC, an hrtimer) that interrupts it with a signal sent to this thread
//!     alone. One wake-up and one system call per frame, as a bare blocking read: the timer is
//!     armed before the wait, off the reaction's path. `SO_RCVTIMEO` has jiffy resolution (4 ms
//!     at Debian's HZ=250), a timerfd or `epoll_pwait2` still needs a poll before the read
//!     (measured slower than `ppoll`), and `recvmmsg`'s timeout is only checked between frames.
//! - Either way the frame comes with its `SO_TIMESTAMPNS` kernel stamp (socketcan's
//!   `read_frame_with_timestamp`), placed on the monotonic time base by a wall-clock reference
//!   read before the wait (not after the frame: no clock read is spent there).
//! - It reports the instants of a receive ([`Received`]): the kernel's stamp, the thread's
//!   wake-up (`ppoll` returned; for a signalled read, the end of the read) and the end of the
//!   read, so the shell can break a reaction down.
//! - Error frames become [`BusErrorReport`]s kept for [`BlockingRx::take_bus_error`] in a
//!   queue allocated at open ([`BUS_ERROR_QUEUE`], more are counted as lost), as in the tokio
//!   transport.
//!
//! embedded-can's `blocking::Can` has neither a deadline nor a receive timestamp, hence the
//! crate's own [`BlockingRx`]; sending is the crate's [`CanTx`] (non-blocking, `QueueFull`).
//! No crate offers a signal-interrupted read with a per-thread timer, hence the few `libc`
//! calls of [`DeadlineTimer`] (nix's `Timer` takes no real-time signal).

use crate::socketcan_transport::{
    configure, counted, from_socketcan, open_error, representable, OpenError, Received as Read,
    SocketStats,
};
use crate::transport::{CanTx, RxError, TxError, BUS_ERROR_QUEUE};
use can_protocol::bus_error::BusErrorReport;
use can_protocol::frame::RxFrame;
use embedded_can::Id;
use socketcan::Socket as _;
use std::collections::VecDeque;
use std::os::fd::AsRawFd;
use std::time::{Duration, Instant, SystemTime};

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

/// How [`BlockingSocketCan::recv_deadline`](BlockingRx::recv_deadline) waits (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DeadlineWait {
    /// `ppoll(2)` to the deadline, then a non-blocking `recvmsg(2)`.
    #[default]
    Ppoll,
    /// A blocking `recvmsg(2)` that a per-thread POSIX timer interrupts at the deadline.
    SignalledRead,
}

/// The signal of a [`DeadlineTimer`]: a real-time one glibc leaves free, that nothing else in
/// our processes uses; its handler does nothing (the interrupted read is the point).
fn deadline_signal() -> libc::c_int {
    libc::SIGRTMIN() + 4
}

/// After its expiry the timer fires again every this long until re-armed or disarmed (when the
/// wait returns at its deadline), so a signal that lands between the arming and the read (the
/// thread preempted there) delays the deadline by at most this, never leaves the read blocked.
const RETRY: Duration = Duration::from_micros(250);

/// A blocking read that a signal failed to interrupt still ends after this (`SO_RCVTIMEO`).
const READ_BACKSTOP: Duration = Duration::from_millis(100);

extern "C" fn on_deadline_signal(_: libc::c_int) {}

/// A POSIX timer (CLOCK_MONOTONIC) that sends [`deadline_signal`] to the thread that made it.
#[derive(Debug)]
struct DeadlineTimer {
    id: libc::timer_t,
    /// The deadline it is armed for (`None`: disarmed).
    armed_for: Option<Instant>,
}

// SAFETY: a timer id is a process-wide kernel handle, usable from any thread; the signal goes
// to the thread that created the timer wherever the handle is.
unsafe impl Send for DeadlineTimer {}

impl DeadlineTimer {
    /// A disarmed timer signalling the calling thread, the signal's (empty) handler installed
    /// without `SA_RESTART` and the signal unblocked in this thread.
    fn for_this_thread() -> std::io::Result<Self> {
        let sig = deadline_signal();
        // SAFETY: zeroed sigaction/sigset/sigevent are valid starting values; every pointer
        // passed points to a live local; the handler is async-signal-safe (it does nothing).
        unsafe {
            let mut sa: libc::sigaction = std::mem::zeroed();
            sa.sa_sigaction = on_deadline_signal as *const () as libc::sighandler_t;
            libc::sigemptyset(&mut sa.sa_mask);
            if libc::sigaction(sig, &sa, std::ptr::null_mut()) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            let mut set: libc::sigset_t = std::mem::zeroed();
            libc::sigemptyset(&mut set);
            libc::sigaddset(&mut set, sig);
            let rc = libc::pthread_sigmask(libc::SIG_UNBLOCK, &set, std::ptr::null_mut());
            if rc != 0 {
                return Err(std::io::Error::from_raw_os_error(rc));
            }
            let mut sev: libc::sigevent = std::mem::zeroed();
            sev.sigev_notify = libc::SIGEV_THREAD_ID;
            sev.sigev_signo = sig;
            sev.sigev_notify_thread_id = libc::gettid();
            let mut id: libc::timer_t = std::ptr::null_mut();
            if libc::timer_create(libc::CLOCK_MONOTONIC, &mut sev, &mut id) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(Self {
                id,
                armed_for: None,
            })
        }
    }

    /// Armed to fire `left` from now (at least 1 ns: zero would disarm it), for `deadline`,
    /// and every [`RETRY`] after; a no-op if already armed for `deadline` (it has not fired:
    /// the caller checked that `deadline` is ahead).
    fn arm(&mut self, deadline: Instant, left: Duration) -> std::io::Result<()> {
        if self.armed_for == Some(deadline) {
            return Ok(());
        }
        let ts = |d: Duration| libc::timespec {
            tv_sec: d.as_secs() as libc::time_t,
            tv_nsec: d.subsec_nanos() as libc::c_long,
        };
        let spec = libc::itimerspec {
            it_interval: ts(RETRY),
            it_value: ts(left.max(Duration::from_nanos(1))),
        };
        self.set(&spec)?;
        self.armed_for = Some(deadline);
        Ok(())
    }

    /// `timer_settime` with `spec` (relative).
    fn set(&self, spec: &libc::itimerspec) -> std::io::Result<()> {
        // SAFETY: a live timer id and a valid itimerspec.
        if unsafe { libc::timer_settime(self.id, 0, spec, std::ptr::null_mut()) } != 0 {
            return Err(std::io::Error::last_os_error());
        }
        Ok(())
    }

    /// Disarmed, if armed: its deadline has come, and a thread that is slow to wait again (a
    /// traced one: each signal a ptrace stop) is not signalled every [`RETRY`] meanwhile.
    fn disarm(&mut self) -> std::io::Result<()> {
        if self.armed_for.take().is_none() {
            return Ok(());
        }
        // SAFETY: an all-zero itimerspec is valid (and disarms the timer).
        self.set(&unsafe { std::mem::zeroed() })
    }
}

impl Drop for DeadlineTimer {
    fn drop(&mut self) {
        // SAFETY: the id came from timer_create and is deleted once.
        unsafe { libc::timer_delete(self.id) };
    }
}

/// A blocking SocketCAN socket implementing [`BlockingRx`] and [`CanTx`].
#[derive(Debug)]
pub struct BlockingSocketCan {
    sock: socketcan::CanSocket,
    ifname: String,
    epoch: Instant,
    kernel_timestamps: bool,
    wait: DeadlineWait,
    /// `SignalledRead`'s timer, made by the first thread that waits (the one it signals).
    timer: Option<DeadlineTimer>,
    /// The wall clock and the epoch's clock read together before the last wait: the kernel's
    /// wall-clock stamps are placed on the monotonic time base from it, so a frame's read costs
    /// no third clock read.
    wall_ref: (SystemTime, u64),
    bus_errors: VecDeque<(BusErrorReport, u64)>,
    stats: SocketStats,
}

/// Where on the monotonic time base a kernel stamp `wall` lies, given `wall_ref` (the wall
/// clock at monotonic `ns`) and the read time `read_ns`: `None` if it would lie after the read
/// or more than 1 s before it (the wall clock stepped between the reference and the stamp).
fn place_stamp(wall: SystemTime, wall_ref: (SystemTime, u64), read_ns: u64) -> Option<u64> {
    let (ref_wall, ref_ns) = wall_ref;
    let ns = match wall.duration_since(ref_wall) {
        Ok(after) => ref_ns.checked_add(after.as_nanos() as u64)?,
        Err(before) => ref_ns.checked_sub(before.duration().as_nanos() as u64)?,
    };
    (ns <= read_ns && read_ns - ns <= 1_000_000_000).then_some(ns)
}

fn ns_since(epoch: Instant, at: Instant) -> u64 {
    at.saturating_duration_since(epoch).as_nanos() as u64
}

impl BlockingSocketCan {
    /// Open `ifname`, receiving only `ids` (all frames if empty), with `epoch` as the time
    /// base of every stamp; waits are [`DeadlineWait::Ppoll`].
    pub fn open(ifname: &str, ids: &[Id], epoch: Instant) -> Result<Self, OpenError> {
        Self::open_with_wait(ifname, ids, epoch, DeadlineWait::Ppoll)
    }

    /// [`open`](Self::open) with the way of waiting. With `SignalledRead` the thread that
    /// first calls `recv_deadline` owns the deadline timer: wait on that thread only.
    pub fn open_with_wait(
        ifname: &str,
        ids: &[Id],
        epoch: Instant,
        wait: DeadlineWait,
    ) -> Result<Self, OpenError> {
        let sock = socketcan::CanSocket::open(ifname).map_err(|e| open_error(ifname, e))?;
        let kernel_timestamps = configure(&sock, ifname, ids)?;
        let io = |what: &'static str| {
            let ifname = ifname.to_string();
            move |source| OpenError::Io {
                ifname,
                what,
                source,
            }
        };
        match wait {
            DeadlineWait::Ppoll => sock.set_nonblocking(true).map_err(io("set O_NONBLOCK"))?,
            DeadlineWait::SignalledRead => sock
                .set_read_timeout(READ_BACKSTOP)
                .map_err(io("set SO_RCVTIMEO"))?,
        }
        Ok(Self {
            sock,
            ifname: ifname.into(),
            epoch,
            kernel_timestamps,
            wait,
            timer: None,
            wall_ref: (SystemTime::now(), 0),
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

    /// The wall-clock reference (see `place_stamp`) and the time left to `deadline`.
    fn refresh(&mut self, deadline: Instant) -> Duration {
        let now = Instant::now();
        self.wall_ref = (SystemTime::now(), ns_since(self.epoch, now));
        deadline.saturating_duration_since(now)
    }

    /// Waits until the socket is readable or `deadline`; `Ok(false)` at the deadline.
    fn wait_readable(&mut self, deadline: Instant) -> std::io::Result<bool> {
        loop {
            let left = self.refresh(deadline);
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

    /// One `recvmsg`: a frame and, if enabled, its kernel (wall-clock) stamp.
    fn read_one(&self) -> std::io::Result<(socketcan::CanFrame, Option<SystemTime>)> {
        if self.kernel_timestamps {
            self.sock
                .read_frame_with_timestamp()
                .map(|(f, t)| (f, Some(t)))
        } else {
            self.sock.read_frame().map(|f| (f, None))
        }
    }

    /// One frame and its wall-clock stamp, or `Ok(None)` at `deadline`: a blocking read that
    /// the deadline timer interrupts.
    fn signalled_read(
        &mut self,
        deadline: Instant,
    ) -> std::io::Result<Option<(socketcan::CanFrame, Option<SystemTime>)>> {
        loop {
            let left = self.refresh(deadline);
            if left.is_zero() {
                if let Some(t) = self.timer.as_mut() {
                    t.disarm()?;
                }
                return Ok(None);
            }
            let timer = match self.timer.as_mut() {
                Some(t) => t,
                None => self.timer.insert(DeadlineTimer::for_this_thread()?),
            };
            timer.arm(deadline, left)?;
            let read = self.read_one();
            match read {
                Ok(r) => return Ok(Some(r)),
                // The deadline's signal (or another): look at the time again.
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                // The backstop: counted, then the same.
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    self.stats.read_backstops += 1;
                }
                Err(e) => return Err(e),
            }
        }
    }

    /// One frame and its wall-clock stamp, or `Ok(None)` at `deadline`, and when the wait
    /// ended.
    #[allow(clippy::type_complexity)]
    fn next_frame(
        &mut self,
        deadline: Instant,
    ) -> std::io::Result<Option<(socketcan::CanFrame, Option<SystemTime>, Option<Instant>)>> {
        if self.wait == DeadlineWait::SignalledRead {
            return Ok(self.signalled_read(deadline)?.map(|(f, t)| (f, t, None)));
        }
        loop {
            if !self.wait_readable(deadline)? {
                return Ok(None);
            }
            let woke = Instant::now();
            let read = self.read_one();
            match read {
                Ok((f, t)) => return Ok(Some((f, t, Some(woke)))),
                // Readable but gone (another reader cannot exist; a spurious wake-up): wait on.
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => continue,
                Err(e) => return Err(e),
            }
        }
    }
}

impl BlockingRx for BlockingSocketCan {
    fn recv_deadline(&mut self, deadline: Instant) -> Result<Option<Received>, RxError> {
        loop {
            let Some((f, wall, woke)) = self.next_frame(deadline)? else {
                return Ok(None);
            };
            let read = Instant::now();
            let read_ns = ns_since(self.epoch, read);
            let kernel_ns = match wall.and_then(|w| place_stamp(w, self.wall_ref, read_ns)) {
                Some(ns) => ns,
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
                        woke_ns: woke.map_or(read_ns, |w| ns_since(self.epoch, w)),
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

/// One frame sent with `MSG_DONTWAIT` (a full queue or send buffer is `WouldBlock`/`ENOBUFS`).
fn send_dontwait(fd: std::os::fd::RawFd, f: &socketcan::CanFrame) -> std::io::Result<()> {
    use socketcan::frame::AsPtr;
    // SAFETY: socketcan's frames are zeroed at construction (as its own write_frame relies on),
    // so every byte is initialised; the slice outlives the call.
    let bytes = unsafe { f.as_bytes() };
    // SAFETY: a valid descriptor and buffer.
    let n = unsafe { libc::send(fd, bytes.as_ptr().cast(), bytes.len(), libc::MSG_DONTWAIT) };
    match n {
        n if n < 0 => Err(std::io::Error::last_os_error()),
        n if n as usize == bytes.len() => Ok(()),
        _ => Err(std::io::ErrorKind::WriteZero.into()),
    }
}

impl CanTx for BlockingSocketCan {
    fn try_send(&mut self, frame: &can_protocol::frame::CanFrame) -> Result<(), TxError> {
        let f = representable(frame)?;
        let sent = match self.wait {
            DeadlineWait::Ppoll => self.sock.write_frame(&f),
            // The socket blocks (for the read): the send must not wait for buffer space.
            DeadlineWait::SignalledRead => send_dontwait(self.sock.as_raw_fd(), &f),
        };
        counted(sent, &mut self.stats)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use embedded_can::Frame as _;

    #[test]
    fn stamps_are_placed_by_the_reference_and_refused_after_a_step() {
        let t0 = SystemTime::UNIX_EPOCH + std::time::Duration::from_secs(1_700_000_000);
        let ms = std::time::Duration::from_millis(1);
        let wall_ref = (t0, 5_000_000);
        // stamped 1 ms after the reference, read 1.2 ms after it
        assert_eq!(place_stamp(t0 + ms, wall_ref, 6_200_000), Some(6_000_000));
        // queued before the wait began: 2 ms before the reference
        assert_eq!(
            place_stamp(t0 - 2 * ms, wall_ref, 5_100_000),
            Some(3_000_000)
        );
        // the wall clock stepped: after the read, or long before it
        assert_eq!(place_stamp(t0 + 3 * ms, wall_ref, 6_000_000), None);
        assert_eq!(place_stamp(t0 - 2000 * ms, wall_ref, 5_100_000), None);
        // before the epoch's start
        assert_eq!(place_stamp(t0 - 6 * ms, wall_ref, 5_100_000), None);
    }

    /// The interface of the tests that need one: `CAN_TEST_IFACE` (the vcan tier's
    /// test_transport_on_vcan.py sets it), else they say SKIPPED and pass.
    fn test_iface(test: &str) -> Option<String> {
        let i = std::env::var("CAN_TEST_IFACE").ok();
        if i.is_none() {
            eprintln!("SKIPPED {test}: CAN_TEST_IFACE is not set (host kernel has no CAN; runs in the VM tier)");
        }
        i
    }

    const WAITS: [DeadlineWait; 2] = [DeadlineWait::Ppoll, DeadlineWait::SignalledRead];

    #[test]
    fn each_wait_ends_at_its_deadline_never_before_and_never_by_the_backstop() {
        let Some(ifname) = test_iface("each_wait_ends_at_its_deadline") else {
            return;
        };
        let unused = Id::Standard(embedded_can::StandardId::new(0x7FD).unwrap());
        for wait in WAITS {
            let epoch = Instant::now();
            let mut bus =
                BlockingSocketCan::open_with_wait(&ifname, &[unused], epoch, wait).expect("open");
            // 200 short waits (the race between arming and reading is at its likeliest) and
            // a few long ones
            let waits = (0..200)
                .map(|k| Duration::from_micros(20 + 7 * k))
                .chain([Duration::from_millis(5), Duration::from_millis(20)]);
            for left in waits {
                let deadline = Instant::now() + left;
                let got = bus.recv_deadline(deadline).expect("wait");
                let now = Instant::now();
                assert!(got.is_none(), "{wait:?}: nothing was sent");
                assert!(now >= deadline, "{wait:?}: returned before its deadline");
            }
            assert_eq!(bus.stats().read_backstops, 0, "{wait:?}: {:?}", bus.stats());
        }
    }

    #[test]
    fn each_wait_returns_a_frame_sent_before_its_deadline_with_its_kernel_stamp() {
        let Some(ifname) = test_iface("each_wait_returns_a_frame") else {
            return;
        };
        let id = embedded_can::StandardId::new(0x7FC).unwrap();
        for wait in WAITS {
            let epoch = Instant::now();
            let mut rx = BlockingSocketCan::open_with_wait(&ifname, &[id.into()], epoch, wait)
                .expect("open rx");
            let tx_bus = ifname.clone();
            // sent from another thread while this one waits (the timer signals this one only)
            let sender = std::thread::spawn(move || {
                let mut tx = BlockingSocketCan::open(&tx_bus, &[], Instant::now()).expect("tx");
                for k in 0..20u8 {
                    std::thread::sleep(Duration::from_millis(2));
                    let f = can_protocol::frame::CanFrame::new_standard(0x7FC, &[k]).unwrap();
                    tx.try_send(&f).expect("send");
                }
            });
            let mut seen = Vec::new();
            let until = Instant::now() + Duration::from_secs(5);
            while seen.len() < 20 && Instant::now() < until {
                // deadlines shorter than the gaps: timeouts and frames interleave
                if let Some(r) = rx
                    .recv_deadline(Instant::now() + Duration::from_micros(700))
                    .expect("recv")
                {
                    assert!(r.kernel_ns <= r.woke_ns && r.woke_ns <= r.read_ns, "{r:?}");
                    assert_eq!(r.rx.t_us, r.kernel_ns / 1000);
                    seen.push(r.rx.frame.data()[0]);
                }
            }
            sender.join().unwrap();
            assert_eq!(seen, (0..20).collect::<Vec<u8>>(), "{wait:?}");
            assert_eq!(rx.stats().timestamp_fallbacks, 0, "{wait:?}");
            assert_eq!(rx.stats().read_backstops, 0, "{wait:?}");
        }
    }

    #[test]
    fn open_failure_names_the_interface() {
        // On the host (no CAN) this is NoCanSupport; on a CAN-enabled kernel NoSuchInterface.
        let e = BlockingSocketCan::open("nosuchcan9", &[], Instant::now()).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("nosuchcan9"), "{msg}");
    }
}
