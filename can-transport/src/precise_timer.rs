//! A one-shot deadline with microsecond precision inside tokio.
//!
//! tokio's timer wheel has a 1 ms resolution and rounds every deadline up to its next tick, so
//! a `timeout_at` meant for t fires between t and t + 2 ms. The ECU's supervisor must show SAFE
//! within T_safe (5 ms) + one 1 ms cycle of the last good frame: that jitter alone uses up the
//! margin. A Linux timerfd on CLOCK_MONOTONIC is an hrtimer; `nix` wraps its syscalls and
//! tokio's `AsyncFd` registers it with the reactor, so no crate is written by hand here beyond
//! the few lines that join the two (no maintained crate does that for tokio 1).

use nix::sys::time::TimeSpec;
use nix::sys::timerfd::{ClockId, Expiration, TimerFd, TimerFlags, TimerSetTimeFlags};
use std::os::fd::{AsFd, AsRawFd, RawFd};
use std::time::Duration;
use tokio::io::unix::AsyncFd;

struct Fd(TimerFd);

impl AsRawFd for Fd {
    fn as_raw_fd(&self) -> RawFd {
        self.0.as_fd().as_raw_fd()
    }
}

/// A re-armable one-shot timer (CLOCK_MONOTONIC, the clock of `std::time::Instant`).
pub struct PreciseTimer {
    fd: AsyncFd<Fd>,
}

impl std::fmt::Debug for PreciseTimer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PreciseTimer")
            .field("fd", &self.fd.get_ref().as_raw_fd())
            .finish()
    }
}

impl PreciseTimer {
    /// A disarmed timer. An error outside a tokio runtime (its reactor registers the fd).
    pub fn new() -> std::io::Result<Self> {
        if tokio::runtime::Handle::try_current().is_err() {
            return Err(std::io::Error::other(
                "PreciseTimer::new must be called inside a tokio runtime",
            ));
        }
        let tfd = TimerFd::new(
            ClockId::CLOCK_MONOTONIC,
            TimerFlags::TFD_NONBLOCK | TimerFlags::TFD_CLOEXEC,
        )?;
        // SAFETY: `Fd` owns the timerfd (an `OwnedFd` inside `TimerFd`), which stays open and
        // returns the same descriptor until the `AsyncFd` that owns `Fd` is dropped.
        let fd = unsafe { AsyncFd::register(Fd(tfd)) }?;
        Ok(Self { fd })
    }

    /// Arm the timer to expire `after` from now (at least 1 us: a zero expiry would disarm
    /// it). Re-arming replaces the previous expiry and clears a pending one.
    pub fn arm(&self, after: Duration) -> std::io::Result<()> {
        let after = after.max(Duration::from_micros(1));
        self.fd
            .get_ref()
            .0
            .set(
                Expiration::OneShot(TimeSpec::from_duration(after)),
                TimerSetTimeFlags::empty(),
            )
            .map_err(std::io::Error::from)
    }

    /// Wait for the armed expiry (forever if disarmed). Cancel-safe.
    pub async fn expired(&self) -> std::io::Result<()> {
        loop {
            let mut guard = self.fd.readable().await?;
            match guard.try_io(|fd| match fd.get_ref().0.wait() {
                Ok(()) => Ok(()),
                Err(nix::errno::Errno::EAGAIN) => Err(std::io::ErrorKind::WouldBlock.into()),
                Err(e) => Err(std::io::Error::from(e)),
            }) {
                Ok(r) => return r,
                Err(_would_block) => continue,
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Instant;

    #[tokio::test]
    async fn fires_after_its_delay_not_before() {
        let t = PreciseTimer::new().unwrap();
        let t0 = Instant::now();
        t.arm(Duration::from_micros(1500)).unwrap();
        t.expired().await.unwrap();
        assert!(t0.elapsed() >= Duration::from_micros(1500));
    }

    #[tokio::test]
    async fn re_arming_replaces_the_expiry() {
        let t = PreciseTimer::new().unwrap();
        t.arm(Duration::from_secs(3600)).unwrap();
        let t0 = Instant::now();
        t.arm(Duration::from_micros(200)).unwrap();
        tokio::time::timeout(Duration::from_secs(5), t.expired())
            .await
            .expect("the hour-long expiry was replaced")
            .unwrap();
        assert!(t0.elapsed() >= Duration::from_micros(200));
        // A consumed expiry does not fire again until re-armed.
        t.arm(Duration::from_millis(20)).unwrap();
        let t1 = Instant::now();
        t.expired().await.unwrap();
        assert!(t1.elapsed() >= Duration::from_millis(20));
    }
}
