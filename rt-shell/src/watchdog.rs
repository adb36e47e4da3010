//! systemd's notify protocol from the control thread (`sd_notify(3)`, `sd_watchdog_enabled(3)`).
//!
//! `READY=1` once the loop runs; `WATCHDOG=1` from the loop's own progress, at most every
//! quarter of `WATCHDOG_USEC`, so a loop that stops making progress stops the pings and
//! systemd kills and restarts the unit (`WatchdogSec=`, `Restart=on-failure`). A side thread
//! pinging on a timer would keep a hung loop alive.
//!
//! Written here on std's `UnixDatagram` because the crates (`sd-notify`, `libsystemd`) open a
//! socket and build a `String` per call: the control thread must not allocate. The socket is
//! connected once at start; a ping is one non-blocking `send` of a static message, and a failed
//! send is counted, never retried.

use std::os::unix::net::UnixDatagram;

/// Why the environment's notify settings were not usable.
#[derive(Debug, thiserror::Error)]
pub enum WatchdogError {
    /// `WATCHDOG_USEC` is not a positive integer.
    #[error("WATCHDOG_USEC={0:?} is not a positive number of microseconds")]
    BadInterval(String),
    /// The notify socket could not be opened or connected.
    #[error("NOTIFY_SOCKET={path:?}: {source}")]
    Socket {
        /// The socket's address as given.
        path: String,
        /// OS error.
        source: std::io::Error,
    },
}

/// A connected notify socket and, when systemd asked for one, the watchdog interval.
#[derive(Debug)]
pub struct Notifier {
    sock: UnixDatagram,
    /// Minimum time between pings \[us\] (a quarter of `WATCHDOG_USEC`); `None`: no watchdog.
    ping_every_us: Option<u64>,
    last_ping_us: Option<u64>,
    pings: u64,
    failed: u64,
}

impl Notifier {
    /// From `NOTIFY_SOCKET`, `WATCHDOG_USEC` and `WATCHDOG_PID` as systemd sets them; `Ok(None)`
    /// when not started by systemd with `Type=notify`. A watchdog meant for another process
    /// (`WATCHDOG_PID` set and not ours) is ignored, as `sd_watchdog_enabled` does.
    pub fn from_env() -> Result<Option<Self>, WatchdogError> {
        let Some(path) = std::env::var_os("NOTIFY_SOCKET") else {
            return Ok(None);
        };
        let path = path.to_string_lossy().into_owned();
        let for_us = std::env::var("WATCHDOG_PID")
            .map(|p| p.trim().parse::<u32>().ok() == Some(std::process::id()))
            .unwrap_or(true);
        let interval = match std::env::var("WATCHDOG_USEC") {
            Ok(v) if for_us => match v.trim().parse::<u64>() {
                Ok(us) if us > 0 => Some(us),
                _ => return Err(WatchdogError::BadInterval(v)),
            },
            _ => None,
        };
        let sock = connect(&path).map_err(|source| WatchdogError::Socket {
            path: path.clone(),
            source,
        })?;
        Ok(Some(Self {
            sock,
            ping_every_us: interval.map(|us| (us / 4).max(1)),
            last_ping_us: None,
            pings: 0,
            failed: 0,
        }))
    }

    /// Whether systemd asked for watchdog pings.
    pub fn watchdog_enabled(&self) -> bool {
        self.ping_every_us.is_some()
    }

    /// `READY=1`: the control loop runs.
    pub fn ready(&mut self) {
        self.send(b"READY=1\n");
    }

    /// `STOPPING=1`: the loop is over, SAFE is on the bus.
    pub fn stopping(&mut self) {
        self.send(b"STOPPING=1\n");
    }

    /// The loop made progress at `now_us`: ping when a quarter interval has passed.
    pub fn progress(&mut self, now_us: u64) {
        let Some(every) = self.ping_every_us else {
            return;
        };
        if self
            .last_ping_us
            .is_some_and(|t| now_us.saturating_sub(t) < every)
        {
            return;
        }
        self.last_ping_us = Some(now_us);
        self.pings += 1;
        self.send(b"WATCHDOG=1\n");
    }

    /// Pings sent.
    pub fn pings(&self) -> u64 {
        self.pings
    }
    /// Sends that failed.
    pub fn failed(&self) -> u64 {
        self.failed
    }

    fn send(&mut self, msg: &[u8]) {
        if self.sock.send(msg).is_err() {
            self.failed += 1;
        }
    }
}

fn connect(path: &str) -> std::io::Result<UnixDatagram> {
    let sock = UnixDatagram::unbound()?;
    if let Some(name) = path.strip_prefix('@') {
        use std::os::linux::net::SocketAddrExt as _;
        let addr = std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes())?;
        sock.connect_addr(&addr)?;
    } else {
        sock.connect(path)?;
    }
    sock.set_nonblocking(true)?;
    Ok(sock)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn notifier_to(path: &std::path::Path, every_us: Option<u64>) -> Notifier {
        Notifier {
            sock: connect(path.to_str().unwrap()).unwrap(),
            ping_every_us: every_us,
            last_ping_us: None,
            pings: 0,
            failed: 0,
        }
    }

    fn recv_all(srv: &UnixDatagram) -> Vec<String> {
        srv.set_nonblocking(true).unwrap();
        let mut out = vec![];
        let mut buf = [0u8; 64];
        while let Ok(n) = srv.recv(&mut buf) {
            out.push(String::from_utf8_lossy(&buf[..n]).trim().to_string());
        }
        out
    }

    #[test]
    fn pings_follow_progress_at_most_every_quarter_interval() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("notify");
        let srv = UnixDatagram::bind(&path).unwrap();
        let mut n = notifier_to(&path, Some(1_000));
        n.ready();
        for t in (0..10_000).step_by(100) {
            n.progress(t); // progress every 100 us, pings every 1,000 us
        }
        let got = recv_all(&srv);
        assert_eq!(got[0], "READY=1");
        assert_eq!(
            got.iter().filter(|m| *m == "WATCHDOG=1").count(),
            10,
            "{got:?}"
        );
        assert_eq!(n.pings(), 10);
        assert_eq!(n.failed(), 0);
    }

    #[test]
    fn no_progress_no_ping() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("notify");
        let srv = UnixDatagram::bind(&path).unwrap();
        let mut n = notifier_to(&path, Some(1_000));
        n.progress(0);
        n.progress(999);
        assert_eq!(recv_all(&srv), vec!["WATCHDOG=1"]);
        let mut quiet = notifier_to(&path, None);
        quiet.progress(5_000);
        assert!(recv_all(&srv).is_empty(), "no watchdog asked: no ping");
    }
}
