//! The diagnostic shell: the `diag` server behind the kernel's ISO-TP sockets, on its own
//! thread (never the control thread), fed the live values through the telemetry thread.
//!
//! Two sockets, from `dbc/diagnostics.toml`: physical (request id -> response id) and
//! functional (functional id -> response id). `socketcan-isotp` cannot set a read timeout, so
//! the thread polls both descriptors with a deadline and checks its stop flag between polls.
//! Responses are written with `CAN_ISOTP_WAIT_TX_DONE`, so a tester that stops sending flow
//! control makes the write fail (counted, logged) instead of returning early.

use std::os::fd::AsRawFd;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use diag::{Description, Identification, LiveData, Reply, UdsServer};
use socketcan_isotp::{IsoTpBehaviour, IsoTpOptions, IsoTpSocket, StandardId};
use tracing::{info, warn};

/// The DBC the ECU was built from (its codec was generated from the same file).
const DBC: &str = include_str!("../../dbc/suspension.dbc");

/// `CAN_ISOTP_WAIT_TX_DONE` (linux/can/isotp.h): a write returns when the message is sent.
const CAN_ISOTP_WAIT_TX_DONE: u32 = 0x400;

/// How long a poll waits before the stop flag is looked at again.
const POLL_MS: i32 = 50;

/// The live values the diagnostic thread reads; written by the telemetry thread only.
pub type SharedLive = Arc<Mutex<LiveData>>;

/// The identification of this binary with the configuration file `config_text`.
pub fn identification(config_text: &[u8]) -> Identification {
    Identification {
        software_version: env!("CARGO_PKG_VERSION").to_string(),
        git_revision: env!("ECU_GIT_REVISION").to_string(),
        dbc_crc32: diag::description::crc32(DBC.as_bytes()),
        config_crc32: diag::description::crc32(config_text),
    }
}

fn open(iface: &str, rx: u16, tx: u16) -> std::io::Result<IsoTpSocket> {
    let id = |raw: u16| {
        StandardId::new(raw).ok_or_else(|| {
            std::io::Error::new(std::io::ErrorKind::InvalidInput, format!("{raw:#x}"))
        })
    };
    let opts = IsoTpOptions::new(
        IsoTpBehaviour::from_bits_retain(CAN_ISOTP_WAIT_TX_DONE),
        Duration::ZERO,
        0,
        0xCC,
        0xCC,
        0,
    )
    .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidInput, e))?;
    let s = IsoTpSocket::open_with_opts(iface, id(rx)?, id(tx)?, Some(opts), None, None).map_err(
        |e| std::io::Error::other(format!("ISO-TP socket {rx:#x}->{tx:#x} on {iface}: {e}")),
    )?;
    s.set_nonblocking(true)?;
    Ok(s)
}

/// Starts the diagnostic thread on `iface`, or says why not (a kernel without ISO-TP: the
/// ECU runs without diagnostics). The thread ends when `stop` is set.
pub fn spawn(
    iface: &str,
    ident: Identification,
    live: SharedLive,
    stop: Arc<AtomicBool>,
) -> Result<std::thread::JoinHandle<()>, String> {
    let desc = Description::shipped().map_err(|e| e.to_string())?;
    let ids = desc.isotp;
    let physical = open(iface, ids.physical_request, ids.physical_response)
        .map_err(|e| format!("no diagnostics (needs the kernel's can-isotp module): {e}"))?;
    let functional = open(iface, ids.functional_request, ids.physical_response)
        .map_err(|e| format!("no diagnostics: {e}"))?;
    info!(
        request = format!("{:#x}", ids.physical_request),
        response = format!("{:#x}", ids.physical_response),
        functional = format!("{:#x}", ids.functional_request),
        "diagnostics (UDS over ISO-TP) listening"
    );
    std::thread::Builder::new()
        .name("diagnostics".into())
        .spawn(move || {
            let _ = rt_shell::thread::leave(); // never real-time
            serve(
                UdsServer::new(desc, ident),
                physical,
                functional,
                &live,
                &stop,
            )
        })
        .map_err(|e| format!("cannot start the diagnostic thread: {e}"))
}

fn serve(
    mut server: UdsServer,
    mut physical: IsoTpSocket,
    mut functional: IsoTpSocket,
    live: &SharedLive,
    stop: &AtomicBool,
) {
    let epoch = Instant::now();
    let (mut requests, mut write_errors) = (0u64, 0u64);
    while !stop.load(Ordering::Relaxed) {
        let mut fds = [
            libc::pollfd {
                fd: physical.as_raw_fd(),
                events: libc::POLLIN,
                revents: 0,
            },
            libc::pollfd {
                fd: functional.as_raw_fd(),
                events: libc::POLLIN,
                revents: 0,
            },
        ];
        // SAFETY: `fds` is a valid array of two pollfd for the duration of the call.
        let n = unsafe { libc::poll(fds.as_mut_ptr(), 2, POLL_MS) };
        let now_us = epoch.elapsed().as_micros() as u64;
        server.tick(now_us);
        if n <= 0 {
            continue;
        }
        for (k, fd) in fds.iter().enumerate() {
            if fd.revents & libc::POLLIN == 0 {
                continue;
            }
            let is_functional = k == 1;
            let sock = if is_functional {
                &mut functional
            } else {
                &mut physical
            };
            let request = match sock.read() {
                Ok(b) => b.to_vec(),
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => continue,
                Err(e) => {
                    warn!(error = %e, "diagnostic request not received");
                    continue;
                }
            };
            requests += 1;
            let snapshot = *live.lock().unwrap_or_else(|p| p.into_inner());
            if let Reply::Send(resp) = server.handle(&request, is_functional, now_us, &snapshot) {
                // Responses go out on the physical socket (the response id), whatever the
                // request's addressing.
                if let Err(e) = physical.write(&resp) {
                    write_errors += 1;
                    warn!(error = %e, "diagnostic response not sent");
                }
            }
        }
    }
    info!(requests, write_errors, "diagnostics stopped");
}
