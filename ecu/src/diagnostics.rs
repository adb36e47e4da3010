//! The diagnostic shell: the `diag` server behind the kernel's ISO-TP sockets, on its own
//! thread (never the control thread), fed the live values through the telemetry thread.
//!
//! Two sockets, from `dbc/diagnostics.toml`: physical (request id -> response id) and
//! functional (functional id -> response id). `socketcan-isotp` cannot set a read timeout, so
//! the thread polls both descriptors with a deadline and checks its stop flag between polls.
//! Responses are written with `CAN_ISOTP_WAIT_TX_DONE`, so a tester that stops sending flow
//! control makes the write fail (counted, logged) instead of returning early.
//!
//! The fault memory runs its tests on each new live sample, and every 10 ms on the last one
//! when none came (a lasting state sends no new status), and is persisted in
//! the state directory as `fault-memory.bin` whenever a DTC's status changes: written to a
//! temporary file, fsync'd, renamed over the old one, the directory fsync'd, so a kill at any
//! moment leaves the old or the new memory, never a mixture. A file that fails its checksum
//! at start is set aside (`fault-memory.bin.corrupt`) and the memory starts empty with its own
//! DTC set.

use std::io::Write as _;
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use can_protocol::{AppMessage, PlantState, PlantStatus};
use can_transport::{BlockingRx, BlockingSocketCan};
use diag::{
    Application, Description, FaultMemory, Identification, Refusal, Reply, Routine, RoutineOp,
    RoutineReply, Security, UdsServer,
};

use crate::authority::{AuthorityError, SharedAuthority};
use crate::calibration::tunable;
use crate::rt::EcuLive;
use crate::self_test::{SelfTestParams, SelfTestReport, SelfTestStatus};
use socketcan_isotp::{IsoTpBehaviour, IsoTpOptions, IsoTpSocket, StandardId};
use tracing::{info, warn};

/// The DBC the ECU was built from (its codec was generated from the same file).
const DBC: &str = include_str!("../../dbc/suspension.dbc");

/// `CAN_ISOTP_WAIT_TX_DONE` (linux/can/isotp.h): a write returns when the message is sent.
const CAN_ISOTP_WAIT_TX_DONE: u32 = 0x400;

/// How long a poll waits before the stop flag and the live sample are looked at again (the
/// live values come every 10 ms).
const POLL_MS: i32 = 5;

/// How often the DTC tests run when no new live sample came [us].
const SAMPLE_US: u64 = 10_000;

/// The reading end of the control thread's live values.
pub type LiveRx = triple_buffer::Output<EcuLive>;

/// The fault memory's file in the state directory.
pub const MEMORY_FILE: &str = "fault-memory.bin";

/// The security attempt counters' file in the state directory.
pub const SECURITY_FILE: &str = "security.bin";

/// A PlantStatus older than this does not say the plant is stationary [us]: 10 of its DBC
/// periods.
const PLANT_STATUS_FRESH_US: u64 = 10 * PlantStatus::SPEC.cycle_time_us();

/// The routine of `dbc/diagnostics.toml` this ECU runs.
const SELF_TEST_ROUTINE: &str = "actuator_self_test";

/// The shortest key file [bytes] (128 bits).
pub const MIN_KEY_BYTES: usize = 16;

/// The 0x27 secret from `path` (at least [`MIN_KEY_BYTES`] bytes; surrounding whitespace is
/// not part of it).
pub fn load_security_key(path: &Path) -> Result<Vec<u8>, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("security key {}: {e}", path.display()))?;
    let key = bytes.trim_ascii().to_vec();
    if key.len() < MIN_KEY_BYTES {
        return Err(format!(
            "security key {}: {} bytes; at least {MIN_KEY_BYTES}",
            path.display(),
            key.len()
        ));
    }
    Ok(key)
}

/// The security state from `dir` (no file: fresh; a damaged one: every attempt used, the
/// delay armed, and said), at `now_us`.
fn load_security(desc: &Description, dir: Option<&Path>, now_us: u64) -> Security {
    let Some(dir) = dir else {
        return Security::new(desc);
    };
    let path = dir.join(SECURITY_FILE);
    match std::fs::read(&path) {
        Ok(bytes) => {
            let (s, damaged) = Security::from_bytes(desc, &bytes, now_us);
            if damaged {
                warn!(file = %path.display(), "security counters damaged: every attempt counted as used");
            }
            s
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Security::new(desc),
        Err(e) => {
            warn!(file = %path.display(), error = %e, "security counters unreadable: every attempt counted as used");
            Security::from_bytes(desc, &[], now_us).0
        }
    }
}

/// What the diagnostic thread needs of the rest of the ECU.
pub struct DiagnosticLinks {
    /// The control thread's live values.
    pub live: LiveRx,
    /// The calibration authority (shared with XCP).
    pub authority: SharedAuthority,
    /// The 0x27 secret (`None`: no key file, security access refused).
    pub security_key: Option<Vec<u8>>,
}

/// The ECU behind the diagnostic server: calibration through the authority, the reset and
/// the self-test through the control thread, seeds from the OS.
struct EcuApplication<'a> {
    authority: &'a SharedAuthority,
    live: EcuLive,
    /// The last PlantStatus and when it came [us, this thread's clock].
    plant: Option<(PlantStatus, u64)>,
    now_us: u64,
    self_test: &'a Result<SelfTestParams, String>,
    /// The run number of the self-test this thread last started.
    started_run: &'a mut Option<u32>,
}

impl EcuApplication<'_> {
    fn stationary(&self) -> bool {
        self.plant.is_some_and(|(st, t)| {
            st.flag_stationary
                && st.state == PlantState::Running
                && self.now_us.saturating_sub(t) <= PLANT_STATUS_FRESH_US
        })
    }
}

fn refusal(e: AuthorityError) -> Refusal {
    match e {
        AuthorityError::Invalid(_) => Refusal::OutOfRange,
        AuthorityError::WrongState | AuthorityError::NotAnswered => Refusal::ConditionsNotCorrect,
    }
}

impl Application for EcuApplication<'_> {
    fn read_value(&self, key: &str) -> Option<f64> {
        let t = tunable(key)?;
        self.authority.lock().ok().map(|a| (t.get)(a.running()))
    }

    fn write_value(&mut self, key: &str, value: f64) -> Result<(), Refusal> {
        let t = tunable(key).ok_or(Refusal::OutOfRange)?;
        let mut a = self
            .authority
            .lock()
            .map_err(|_| Refusal::ConditionsNotCorrect)?;
        a.set(&[(t, value)], true, "UDS WriteDataByIdentifier")
            .map_err(refusal)
    }

    fn reset(&mut self) -> Result<(), Refusal> {
        let mut a = self
            .authority
            .lock()
            .map_err(|_| Refusal::ConditionsNotCorrect)?;
        a.reset().map_err(refusal)?;
        *self.started_run = None; // the new node counts its runs from 0
        Ok(())
    }

    fn routine(&mut self, routine: &Routine, op: RoutineOp) -> Result<RoutineReply, Refusal> {
        if routine.name != SELF_TEST_ROUTINE {
            return Err(Refusal::OutOfRange); // described, but not a routine this ECU runs
        }
        let report = self.live.self_test;
        // The live values lag by up to a period: a run this thread started and the live
        // values do not show yet is running.
        let shown = |r: &SelfTestReport| self.started_run.is_none_or(|run| r.run >= run);
        match op {
            RoutineOp::Start => {
                let p = self
                    .self_test
                    .as_ref()
                    .map_err(|_| Refusal::ConditionsNotCorrect)?;
                if !self.stationary() {
                    return Err(Refusal::ConditionsNotCorrect);
                }
                let mut a = self
                    .authority
                    .lock()
                    .map_err(|_| Refusal::ConditionsNotCorrect)?;
                a.start_self_test(*p).map_err(refusal)?;
                *self.started_run = Some(report.run + 1); // the node numbers its runs so
                info!("actuator self-test started");
                Ok(RoutineReply::Record(
                    SelfTestReport {
                        status: SelfTestStatus::Running,
                        ..SelfTestReport::default()
                    }
                    .record()
                    .to_vec(),
                ))
            }
            RoutineOp::Stop => {
                let mut a = self
                    .authority
                    .lock()
                    .map_err(|_| Refusal::ConditionsNotCorrect)?;
                if !a.stop_self_test().map_err(refusal)? {
                    return Err(Refusal::SequenceError);
                }
                info!("actuator self-test stopped");
                Ok(RoutineReply::Record(
                    SelfTestReport {
                        status: SelfTestStatus::Aborted,
                        ..SelfTestReport::default()
                    }
                    .record()
                    .to_vec(),
                ))
            }
            RoutineOp::Results => {
                if self.started_run.is_none() && report.status == SelfTestStatus::NeverRun {
                    return Err(Refusal::SequenceError);
                }
                if !shown(&report) || report.status == SelfTestStatus::Running {
                    return Ok(RoutineReply::Running);
                }
                Ok(RoutineReply::Record(report.record().to_vec()))
            }
        }
    }

    fn fill_seed(&mut self, seed: &mut [u8]) {
        if getrandom::getrandom(seed).is_err() {
            // No OS entropy: a zero seed that no key matches is better than a guessable one.
            seed.fill(0);
        }
    }
}

/// Writes `bytes` to `dir/name` atomically: temporary file, fsync, rename, directory fsync.
pub fn write_atomic(dir: &Path, name: &str, bytes: &[u8]) -> std::io::Result<()> {
    let tmp = dir.join(format!(".{name}.tmp"));
    {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
    }
    std::fs::rename(&tmp, dir.join(name))?;
    std::fs::File::open(dir)?.sync_all()
}

/// The fault memory from `dir` (empty if there is no file; empty with its own DTC set if the
/// file is damaged, which is kept beside it), and a new operation cycle started.
pub fn load_memory(desc: &Description, dir: Option<&Path>) -> FaultMemory {
    let mut m = FaultMemory::new(desc);
    if let Some(dir) = dir {
        let path = dir.join(MEMORY_FILE);
        match std::fs::read(&path) {
            Ok(bytes) => match FaultMemory::from_bytes(desc, &bytes) {
                Ok(restored) => m = restored,
                Err(e) => {
                    warn!(file = %path.display(), error = %e, "fault memory damaged: starting empty");
                    let _ = std::fs::rename(&path, dir.join(format!("{MEMORY_FILE}.corrupt")));
                    m.set_corrupt_at_start();
                }
            },
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => {
                warn!(file = %path.display(), error = %e, "fault memory unreadable: starting empty");
                m.set_corrupt_at_start();
            }
        }
    }
    m.start_cycle();
    m
}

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
    state_dir: Option<PathBuf>,
    links: DiagnosticLinks,
    epoch: Instant,
    stop: Arc<AtomicBool>,
) -> Result<std::thread::JoinHandle<()>, String> {
    let desc = Description::shipped().map_err(|e| e.to_string())?;
    let self_test = {
        let running = *links
            .authority
            .lock()
            .map_err(|_| "calibration authority poisoned")?
            .running();
        desc.routines
            .iter()
            .find(|r| r.name == SELF_TEST_ROUTINE)
            .ok_or_else(|| format!("dbc/diagnostics.toml: no routine {SELF_TEST_ROUTINE}"))
            .and_then(|r| SelfTestParams::new(&r.parameters, &running))
    };
    if let Err(e) = &self_test {
        warn!("{e}: the self-test is off");
    }
    let plant_id =
        can_protocol::frame::make_id(PlantStatus::SPEC.id, false).ok_or("PlantStatus id")?;
    let plant = BlockingSocketCan::open(iface, &[plant_id], epoch)
        .map_err(|e| format!("no diagnostics: PlantStatus socket: {e}"))?;
    if let Some(d) = &state_dir {
        std::fs::create_dir_all(d)
            .map_err(|e| format!("no diagnostics: state directory {}: {e}", d.display()))?;
    }
    let ids = desc.isotp;
    let physical = open(iface, ids.physical_request, ids.physical_response)
        .map_err(|e| format!("no diagnostics (needs the kernel's can-isotp module): {e}"))?;
    let functional = open(iface, ids.functional_request, ids.physical_response)
        .map_err(|e| format!("no diagnostics: {e}"))?;
    let memory = load_memory(&desc, state_dir.as_deref());
    let confirmed = memory
        .iter()
        .filter(|(_, r)| r.status & diag::fault_memory::status::CDTC != 0)
        .count();
    info!(
        state_dir = ?state_dir,
        confirmed_dtcs = confirmed,
        "fault memory loaded, operation cycle started"
    );
    info!(
        request = format!("{:#x}", ids.physical_request),
        response = format!("{:#x}", ids.physical_response),
        functional = format!("{:#x}", ids.functional_request),
        "diagnostics (UDS over ISO-TP) listening"
    );
    if links.security_key.is_none() {
        warn!("no --security-key: security access (0x27) is off, so calibration writes and the self-test cannot be unlocked");
    }
    let security = load_security(&desc, state_dir.as_deref(), 0);
    std::thread::Builder::new()
        .name("diagnostics".into())
        .spawn(move || {
            let _ = rt_shell::thread::leave(); // never real-time
            let server = UdsServer::with_memory(desc, ident, memory)
                .with_security(links.security_key, security);
            let mut ctx = Context {
                live: links.live,
                authority: links.authority,
                self_test,
                plant,
                plant_status: None,
                started_run: None,
            };
            serve(
                server,
                physical,
                functional,
                &mut ctx,
                state_dir.as_deref(),
                &stop,
            )
        })
        .map_err(|e| format!("cannot start the diagnostic thread: {e}"))
}

/// The diagnostic thread's own state beside the server.
struct Context {
    live: LiveRx,
    authority: SharedAuthority,
    self_test: Result<SelfTestParams, String>,
    plant: BlockingSocketCan,
    plant_status: Option<(PlantStatus, u64)>,
    started_run: Option<u32>,
}

impl Context {
    fn app(&mut self, now_us: u64) -> EcuApplication<'_> {
        EcuApplication {
            authority: &self.authority,
            live: *self.live.read(),
            plant: self.plant_status,
            now_us,
            self_test: &self.self_test,
            started_run: &mut self.started_run,
        }
    }

    /// Takes the PlantStatus frames waiting (never waits).
    fn drain_plant(&mut self, now_us: u64) {
        while let Ok(Some(r)) = self.plant.recv_deadline(Instant::now()) {
            if let Some(st) = PlantStatus::decode_unchecked(embedded_can::Frame::data(&r.rx.frame))
            {
                self.plant_status = Some((st, now_us));
            }
        }
    }
}

fn serve(
    mut server: UdsServer,
    mut physical: IsoTpSocket,
    mut functional: IsoTpSocket,
    ctx: &mut Context,
    state_dir: Option<&Path>,
    stop: &AtomicBool,
) {
    let epoch = Instant::now();
    let (mut requests, mut write_errors, mut seq, mut saves) = (0u64, 0u64, 0u64, 0u64);
    let mut next_sample_us = 0u64;
    let mut persist = |server: &mut UdsServer, force: bool| {
        if let (true, Some(dir)) = (server.security_mut().take_dirty(), state_dir) {
            let bytes = server.security_mut().to_bytes();
            if let Err(e) = write_atomic(dir, SECURITY_FILE, &bytes) {
                warn!(dir = %dir.display(), error = %e, "security counters not saved");
            }
        }
        if !(server.memory_mut().take_dirty() || force) {
            return;
        }
        if let Some(dir) = state_dir {
            match write_atomic(dir, MEMORY_FILE, &server.memory().to_bytes()) {
                Ok(()) => saves += 1,
                Err(e) => warn!(dir = %dir.display(), error = %e, "fault memory not saved"),
            }
        }
    };
    persist(&mut server, true); // the new operation cycle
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
        // The tests run every 10 ms on the latest values: a state that lasts (SAFE on a
        // timeout) sends no new status, and is tested all the same.
        ctx.drain_plant(now_us);
        let sample = *ctx.live.read();
        if sample.seq != seq || now_us >= next_sample_us {
            seq = sample.seq;
            next_sample_us = now_us + SAMPLE_US;
            server.sample(&sample.data);
        }
        persist(&mut server, false);
        // A request answered with 0x78 (a running self-test's results) is completed first.
        if let Some(out) = server.poll(now_us, &mut ctx.app(now_us)).into_bytes() {
            if let Err(e) = physical.write(&out) {
                write_errors += 1;
                warn!(error = %e, "diagnostic response not sent");
            }
        }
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
            let snapshot = ctx.live.read().data;
            let reply = server.handle(
                &request,
                is_functional,
                now_us,
                &snapshot,
                &mut ctx.app(now_us),
            );
            if server.memory().is_dirty() && state_dir.is_some() {
                // A clear is saved before it is confirmed; the write may outlast P2server,
                // so the tester is told to wait (0x78 responsePending, within P2*server).
                if let (Reply::Send(_), Some(&sid)) = (&reply, request.first()) {
                    if let Some(pending) = Reply::Pending(sid).into_bytes() {
                        let _ = physical.write(&pending);
                    }
                }
                persist(&mut server, false);
            }
            // Responses go out on the physical socket (the response id), whatever the
            // request's addressing.
            let Some(out) = reply.into_bytes() else {
                continue;
            };
            if let Err(e) = physical.write(&out) {
                write_errors += 1;
                warn!(error = %e, "diagnostic response not sent");
            }
        }
    }
    persist(&mut server, true);
    info!(
        requests,
        write_errors, saves, "diagnostics stopped, fault memory saved"
    );
}
