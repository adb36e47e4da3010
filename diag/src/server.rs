//! The UDS server: one request in, at most one response out, time passed in.

use automotive_diag::uds::{UdsCommand, UdsError};

use crate::description::{DataType, Description, Did, Routine};
use crate::fault_memory::{status, FaultMemory};
use crate::security::{KeyVerdict, Security};

/// Why the application refused a write, a reset or a routine.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// The value is outside what the validator accepts (0x31 requestOutOfRange).
    OutOfRange,
    /// Not in this state (0x22 conditionsNotCorrect): not SAFE, the plant moving, busy.
    ConditionsNotCorrect,
    /// Out of order (0x24 requestSequenceError): a stop or results of a routine never started.
    SequenceError,
}

impl From<Refusal> for UdsError {
    fn from(r: Refusal) -> Self {
        match r {
            Refusal::OutOfRange => UdsError::RequestOutOfRange,
            Refusal::ConditionsNotCorrect => UdsError::ConditionsNotCorrect,
            Refusal::SequenceError => UdsError::RequestSequenceError,
        }
    }
}

/// 0x31's control types.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RoutineOp {
    /// 0x01 startRoutine.
    Start,
    /// 0x02 stopRoutine.
    Stop,
    /// 0x03 requestRoutineResults.
    Results,
}

/// A routine's answer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RoutineReply {
    /// The status record to send.
    Record(Vec<u8>),
    /// Results asked while it runs: answered with 0x78 responsePending, asked again later.
    Running,
}

/// What the server needs from the ECU beyond its live values: calibration values, the reset,
/// the routines, and entropy for seeds. Implemented by the shell; every method returns at
/// once or within a control period.
pub trait Application {
    /// The running value of the configuration key `key`.
    fn read_value(&self, key: &str) -> Option<f64>;
    /// Writes `value` to `key` through the validator.
    fn write_value(&mut self, key: &str, value: f64) -> Result<(), Refusal>;
    /// A controlled re-initialisation of the control loop (the server answered first).
    fn reset(&mut self) -> Result<(), Refusal>;
    /// Controls `routine`.
    fn routine(&mut self, routine: &Routine, op: RoutineOp) -> Result<RoutineReply, Refusal>;
    /// Fills `seed` with unpredictable bytes.
    fn fill_seed(&mut self, seed: &mut [u8]);
}

/// An application with nothing to calibrate, reset or run (tests, tools).
#[derive(Debug, Clone, Copy, Default)]
pub struct NoApplication;

impl Application for NoApplication {
    fn read_value(&self, _key: &str) -> Option<f64> {
        None
    }
    fn write_value(&mut self, _key: &str, _value: f64) -> Result<(), Refusal> {
        Err(Refusal::ConditionsNotCorrect)
    }
    fn reset(&mut self) -> Result<(), Refusal> {
        Err(Refusal::ConditionsNotCorrect)
    }
    fn routine(&mut self, _r: &Routine, _op: RoutineOp) -> Result<RoutineReply, Refusal> {
        Err(Refusal::ConditionsNotCorrect)
    }
    fn fill_seed(&mut self, seed: &mut [u8]) {
        seed.fill(0x5A);
    }
}

/// Identification the shell supplies at start (what the binary and its files are).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Identification {
    /// Software version (the crate version).
    pub software_version: String,
    /// Source revision (abbreviated commit) or `unknown`.
    pub git_revision: String,
    /// CRC-32 of the DBC built in.
    pub dbc_crc32: u32,
    /// CRC-32 of the configuration file as loaded.
    pub config_crc32: u32,
}

/// The ECU's live values, as the control thread last reported them.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LiveData {
    /// EcuStatus.EcuMode (0 INIT, 1 ACTIVE, 2 DEGRADED, 3 SAFE).
    pub ecu_mode: u8,
    /// EcuStatus fault flags.
    pub fault_flags: u16,
    /// d1_hat [m/s^2].
    pub d1_hat: f64,
    /// sigma [m/s].
    pub sigma: f64,
    /// Last command v [N].
    pub command: f64,
    /// Sensor frames accepted.
    pub good_frames: u64,
    /// Sensor frames rejected.
    pub rejected_frames: u64,
    /// Reaction time p99 [us].
    pub reaction_p99_us: f64,
    /// The supervisor's SAFE reason (suspension.dbc's SafetyReason, raw; 0 none).
    pub safe_reason: u8,
}

/// What the transport should do with a request's outcome.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Reply {
    /// Send this response.
    Send(Vec<u8>),
    /// Send nothing (suppressed positive response, or a negative response that a
    /// functionally addressed request does not get).
    Nothing,
    /// Send `0x7F sid 0x78` (responsePending) now and call [`UdsServer::poll`] until it gives
    /// the final response.
    Pending(u8),
}

impl Reply {
    /// The bytes to send, if any (`Pending`: the 0x78 responsePending).
    pub fn into_bytes(self) -> Option<Vec<u8>> {
        match self {
            Reply::Send(r) => Some(r),
            Reply::Pending(sid) => Some(negative(
                sid,
                UdsError::RequestCorrectlyReceivedResponsePending,
            )),
            Reply::Nothing => None,
        }
    }
}

/// A request answered with 0x78, to be completed.
#[derive(Debug, Clone)]
struct PendingRequest {
    request: Vec<u8>,
    /// When the last 0x78 went out [us].
    since_us: u64,
}

/// Negative response `0x7F sid nrc`.
fn negative(sid: u8, nrc: UdsError) -> Vec<u8> {
    vec![0x7F, sid, u8::from(nrc)]
}

const SUPPRESS_POSITIVE: u8 = 0x80;
/// Largest ISO-TP (classic CAN) message [bytes].
const MAX_RESPONSE: usize = 4095;

/// The diagnostic server (sans-IO).
#[derive(Debug, Clone)]
pub struct UdsServer {
    desc: Description,
    ident: Identification,
    /// Index into `desc.sessions` (0: default).
    session: usize,
    last_request_us: u64,
    memory: FaultMemory,
    security: Security,
    /// The key file's bytes (`None`: no key file; 0x27 is refused).
    secret: Option<Vec<u8>>,
    pending: Option<PendingRequest>,
}

impl UdsServer {
    /// A server in the default session with an empty fault memory.
    pub fn new(desc: Description, ident: Identification) -> Self {
        let memory = FaultMemory::new(&desc);
        Self::with_memory(desc, ident, memory)
    }

    /// A server with the fault memory `memory` (restored by the shell).
    pub fn with_memory(desc: Description, ident: Identification, memory: FaultMemory) -> Self {
        let security = Security::new(&desc);
        Self {
            desc,
            ident,
            session: 0,
            last_request_us: 0,
            memory,
            security,
            secret: None,
            pending: None,
        }
    }

    /// With the 0x27 secret `secret` (the key file) and the security state `security`
    /// (restored by the shell).
    pub fn with_security(mut self, secret: Option<Vec<u8>>, security: Security) -> Self {
        self.secret = secret;
        self.security = security;
        self
    }

    /// The security state (the shell persists its attempt counters).
    pub fn security_mut(&mut self) -> &mut Security {
        &mut self.security
    }

    /// The fault memory.
    pub fn memory(&self) -> &FaultMemory {
        &self.memory
    }

    /// The fault memory (the shell starts cycles and persists it).
    pub fn memory_mut(&mut self) -> &mut FaultMemory {
        &mut self.memory
    }

    /// Runs the DTC tests on one live sample (the shell calls it for every new sample).
    pub fn sample(&mut self, live: &LiveData) {
        let mut snap = Vec::new();
        for id in &self.desc.fault_memory.snapshot_dids {
            if let Some(did) = self.desc.did(*id) {
                self.encode(did, live, None, &mut snap);
            }
        }
        self.memory
            .sample(live.safe_reason, live.fault_flags, || snap.clone());
    }

    fn enter_default_session(&mut self) {
        self.session = 0;
        self.security.lock();
        self.memory.set_dtc_setting(true); // 0x85 off lasts only outside the default session
    }

    /// The description it serves.
    pub fn description(&self) -> &Description {
        &self.desc
    }

    /// The active session's id (0x01 default).
    pub fn session(&self) -> u8 {
        self.desc.sessions[self.session].id
    }

    /// The S3 timeout: a non-default session without a request for `s3_server_ms` returns to
    /// the default session.
    pub fn tick(&mut self, now_us: u64) {
        let s3_us = u64::from(self.desc.timing.s3_server_ms) * 1000;
        if self.session != 0 && now_us.saturating_sub(self.last_request_us) >= s3_us {
            self.enter_default_session();
        }
    }

    /// Completes a request answered with [`Reply::Pending`]: the final response when it is
    /// ready, another 0x78 before P2*server runs out, else nothing (call again).
    pub fn poll(&mut self, now_us: u64, app: &mut dyn Application) -> Reply {
        let Some(p) = self.pending.take() else {
            return Reply::Nothing;
        };
        self.last_request_us = now_us; // a pending request keeps the session alive
        let sid = p.request[0];
        match self.routine_control(&p.request, app) {
            Err(UdsError::RequestCorrectlyReceivedResponsePending) => {
                let p2_star_us = u64::from(self.desc.timing.p2_star_server_ms) * 1000;
                if now_us.saturating_sub(p.since_us) >= p2_star_us * 4 / 5 {
                    self.pending = Some(PendingRequest {
                        since_us: now_us,
                        ..p
                    });
                    return Reply::Pending(sid);
                }
                self.pending = Some(p);
                Reply::Nothing
            }
            Ok(Some(resp)) => Reply::Send(resp),
            Ok(None) => Reply::Nothing,
            Err(nrc) => Reply::Send(negative(sid, nrc)),
        }
    }

    /// Serves one request received at `now_us`; `functional`: it came on the functional id.
    pub fn handle(
        &mut self,
        req: &[u8],
        functional: bool,
        now_us: u64,
        live: &LiveData,
        app: &mut dyn Application,
    ) -> Reply {
        self.tick(now_us);
        let Some(&sid) = req.first() else {
            return Reply::Nothing; // no service id: nothing to answer to
        };
        self.last_request_us = now_us;
        if self.pending.is_some() {
            // One request at a time: the pending one is completed first.
            return Reply::Send(negative(sid, UdsError::BusyRepeatRequest));
        }
        let out = match UdsCommand::try_from(sid) {
            Ok(UdsCommand::DiagnosticSessionControl) => self.session_control(req),
            Ok(UdsCommand::TesterPresent) => Self::tester_present(req),
            Ok(UdsCommand::ReadDataByIdentifier) => self.read_data(req, live, app),
            Ok(UdsCommand::ReadDTCInformation) => self.read_dtc(req),
            Ok(UdsCommand::ClearDiagnosticInformation) => self.clear_dtc(req),
            Ok(UdsCommand::ControlDTCSetting) => self.control_dtc_setting(req),
            Ok(UdsCommand::SecurityAccess) => self.security_access(req, now_us, app),
            Ok(UdsCommand::WriteDataByIdentifier) => self.write_data(req, app),
            Ok(UdsCommand::ECUReset) => self.ecu_reset(req, app),
            Ok(UdsCommand::RoutineControl) => self.routine_control(req, app),
            _ => Err(UdsError::ServiceNotSupported),
        };
        match out {
            Ok(Some(resp)) => Reply::Send(resp),
            Ok(None) => Reply::Nothing,
            Err(UdsError::RequestCorrectlyReceivedResponsePending) => {
                self.pending = Some(PendingRequest {
                    request: req.to_vec(),
                    since_us: now_us,
                });
                Reply::Pending(sid)
            }
            // ISO 14229-1 7.5: a functionally addressed request gets none of these.
            Err(
                UdsError::ServiceNotSupported
                | UdsError::SubFunctionNotSupported
                | UdsError::RequestOutOfRange
                | UdsError::SubFunctionNotSupportedInActiveSession
                | UdsError::ServiceNotSupportedInActiveSession,
            ) if functional => Reply::Nothing,
            Err(nrc) => Reply::Send(negative(sid, nrc)),
        }
    }

    /// 0x10: `[0x10, session]` -> `[0x50, session, P2 (ms, 2 bytes), P2* (10 ms, 2 bytes)]`.
    fn session_control(&mut self, req: &[u8]) -> Result<Option<Vec<u8>>, UdsError> {
        if req.len() != 2 {
            return Err(UdsError::IncorrectMessageLengthOrInvalidFormat);
        }
        let sub = req[1] & !SUPPRESS_POSITIVE;
        let k = self
            .desc
            .sessions
            .iter()
            .position(|s| s.id == sub)
            .ok_or(UdsError::SubFunctionNotSupported)?;
        if k == 0 {
            self.enter_default_session();
        } else {
            self.session = k;
            self.security.lock(); // a session change relocks (ISO 14229-1 10.4.1)
        }
        if req[1] & SUPPRESS_POSITIVE != 0 {
            return Ok(None);
        }
        let t = self.desc.timing;
        let p2_star = u16::try_from(t.p2_star_server_ms / 10).unwrap_or(u16::MAX);
        let mut r = vec![0x50, sub];
        r.extend_from_slice(&t.p2_server_ms.to_be_bytes());
        r.extend_from_slice(&p2_star.to_be_bytes());
        Ok(Some(r))
    }

    /// 0x3E: `[0x3E, 0x00]` -> `[0x7E, 0x00]` (sub-function 0x00 only).
    fn tester_present(req: &[u8]) -> Result<Option<Vec<u8>>, UdsError> {
        if req.len() != 2 {
            return Err(UdsError::IncorrectMessageLengthOrInvalidFormat);
        }
        if req[1] & !SUPPRESS_POSITIVE != 0 {
            return Err(UdsError::SubFunctionNotSupported);
        }
        Ok((req[1] & SUPPRESS_POSITIVE == 0).then(|| vec![0x7E, 0x00]))
    }

    /// 0x22: `[0x22, did_hi, did_lo, ...]` -> `[0x62, did, record, did, record, ...]`. DIDs the
    /// server does not have, or not in this session, are left out; if none is left, 0x31.
    fn read_data(
        &self,
        req: &[u8],
        live: &LiveData,
        app: &dyn Application,
    ) -> Result<Option<Vec<u8>>, UdsError> {
        if req.len() < 3 || !(req.len() - 1).is_multiple_of(2) {
            return Err(UdsError::IncorrectMessageLengthOrInvalidFormat);
        }
        let mut r = vec![0x62];
        for pair in req[1..].chunks_exact(2) {
            let id = u16::from_be_bytes([pair[0], pair[1]]);
            let Some(did) = self.desc.did(id) else {
                continue;
            };
            if did.session_mask & (1 << self.session) == 0 {
                continue;
            }
            r.extend_from_slice(&pair[..2]);
            self.encode(did, live, Some(app), &mut r);
        }
        if r.len() == 1 {
            return Err(UdsError::RequestOutOfRange);
        }
        if r.len() > MAX_RESPONSE {
            return Err(UdsError::ResponseTooLong);
        }
        Ok(Some(r))
    }

    /// 0x19 sub-functions 0x01, 0x02, 0x04 (snapshot), 0x06 (extended data), 0x0A.
    fn read_dtc(&self, req: &[u8]) -> Result<Option<Vec<u8>>, UdsError> {
        let sub = *req
            .get(1)
            .ok_or(UdsError::IncorrectMessageLengthOrInvalidFormat)?;
        let want = match sub {
            0x01 | 0x02 => 3,
            0x04 | 0x06 => 6,
            0x0A => 2,
            _ => return Err(UdsError::SubFunctionNotSupported),
        };
        if req.len() != want {
            return Err(UdsError::IncorrectMessageLengthOrInvalidFormat);
        }
        let code3 = |c: u32| [(c >> 16) as u8, (c >> 8) as u8, c as u8];
        let mut r = vec![0x59, sub];
        match sub {
            0x01 | 0x02 => {
                let mask = req[2];
                let hits = self.memory.iter().filter(|(_, rec)| rec.status & mask != 0);
                r.push(status::AVAILABILITY);
                if sub == 0x01 {
                    let n = hits.count() as u16;
                    r.push(0x01); // DTCFormatIdentifier: ISO 14229-1
                    r.extend_from_slice(&n.to_be_bytes());
                } else {
                    for (_, rec) in hits {
                        r.extend_from_slice(&code3(rec.code));
                        r.push(rec.status);
                    }
                }
            }
            0x0A => {
                r.push(status::AVAILABILITY);
                for (_, rec) in self.memory.iter() {
                    r.extend_from_slice(&code3(rec.code));
                    r.push(rec.status);
                }
            }
            _ => {
                let code = u32::from_be_bytes([0, req[2], req[3], req[4]]);
                let rec = self
                    .memory
                    .record(code)
                    .ok_or(UdsError::RequestOutOfRange)?;
                let number = req[5];
                r.extend_from_slice(&code3(code));
                r.push(rec.status);
                if sub == 0x04 {
                    let records = [(0x01, &rec.first), (0x02, &rec.recent)];
                    if !matches!(number, 0x01 | 0x02 | 0xFF) {
                        return Err(UdsError::RequestOutOfRange);
                    }
                    for (n, data) in records {
                        let Some(data) = data.as_ref().filter(|_| number == n || number == 0xFF)
                        else {
                            continue;
                        };
                        self.snapshot_record(n, data, &mut r);
                    }
                } else {
                    // Extended data: 0x01 occurrence counter, 0x02 aging counter, 0x03 FDC.
                    let ext = [
                        (0x01, rec.occurrences),
                        (0x02, rec.aging),
                        (0x03, rec.fdc as u8),
                    ];
                    if !matches!(number, 0x01..=0x03 | 0xFF) {
                        return Err(UdsError::RequestOutOfRange);
                    }
                    for (n, v) in ext {
                        if number == n || number == 0xFF {
                            r.extend_from_slice(&[n, v]);
                        }
                    }
                }
            }
        }
        if r.len() > MAX_RESPONSE {
            return Err(UdsError::ResponseTooLong);
        }
        Ok(Some(r))
    }

    /// A snapshot record: number, count of DIDs, then each DID and its bytes.
    fn snapshot_record(&self, number: u8, data: &[u8], out: &mut Vec<u8>) {
        let dids = &self.desc.fault_memory.snapshot_dids;
        out.extend_from_slice(&[number, dids.len() as u8]);
        let mut at = 0;
        for id in dids {
            let len = self.desc.did(*id).map_or(0, |d| d.length);
            out.extend_from_slice(&id.to_be_bytes());
            let end = (at + len).min(data.len());
            out.extend_from_slice(&data[at.min(end)..end]);
            out.resize(out.len() + (at + len - end.max(at)), 0); // a shorter stored record: zeros
            at += len;
        }
    }

    /// 0x14 with group 0xFFFFFF (all) or one DTC's code.
    fn clear_dtc(&mut self, req: &[u8]) -> Result<Option<Vec<u8>>, UdsError> {
        if req.len() != 4 {
            return Err(UdsError::IncorrectMessageLengthOrInvalidFormat);
        }
        let group = u32::from_be_bytes([0, req[1], req[2], req[3]]);
        if group == 0xFF_FFFF {
            self.memory.clear();
        } else if self.memory.record(group).is_some() {
            self.memory.clear_one(group);
        } else {
            return Err(UdsError::RequestOutOfRange);
        }
        Ok(Some(vec![0x54]))
    }

    /// 0x85 on (0x01) / off (0x02), outside the default session only.
    fn control_dtc_setting(&mut self, req: &[u8]) -> Result<Option<Vec<u8>>, UdsError> {
        if req.len() < 2 {
            return Err(UdsError::IncorrectMessageLengthOrInvalidFormat);
        }
        let sub = req[1] & !SUPPRESS_POSITIVE;
        if !matches!(sub, 0x01 | 0x02) {
            return Err(UdsError::SubFunctionNotSupported);
        }
        if req.len() != 2 {
            return Err(UdsError::IncorrectMessageLengthOrInvalidFormat);
        }
        if self.session == 0 {
            return Err(UdsError::ServiceNotSupportedInActiveSession);
        }
        self.memory.set_dtc_setting(sub == 0x01);
        Ok((req[1] & SUPPRESS_POSITIVE == 0).then(|| vec![0xC5, sub]))
    }

    /// 0x27: requestSeed `[0x27, level]` -> `[0x67, level, seed]` (zeros when unlocked);
    /// sendKey `[0x27, level + 1, key]` -> `[0x67, level + 1]`.
    fn security_access(
        &mut self,
        req: &[u8],
        now_us: u64,
        app: &mut dyn Application,
    ) -> Result<Option<Vec<u8>>, UdsError> {
        let sub = *req
            .get(1)
            .ok_or(UdsError::IncorrectMessageLengthOrInvalidFormat)?
            & !SUPPRESS_POSITIVE;
        let in_session = |mask: u32| mask & (1 << self.session) != 0;
        if !self
            .desc
            .security_levels
            .iter()
            .any(|l| in_session(l.session_mask))
        {
            return Err(UdsError::ServiceNotSupportedInActiveSession);
        }
        let seed_request = sub % 2 == 1;
        let level_id = if seed_request {
            sub
        } else {
            sub.wrapping_sub(1)
        };
        let index = self
            .desc
            .security_levels
            .iter()
            .position(|l| l.level == level_id)
            .ok_or(UdsError::SubFunctionNotSupported)?;
        let level = self.desc.security_levels[index].clone();
        if !in_session(level.session_mask) {
            return Err(UdsError::SubFunctionNotSupportedInActiveSession);
        }
        if seed_request {
            if req.len() != 2 {
                return Err(UdsError::IncorrectMessageLengthOrInvalidFormat);
            }
            if self.secret.is_none() {
                return Err(UdsError::ConditionsNotCorrect); // no key file: nothing can unlock
            }
            if self.security.delay_active(index, &level, now_us) {
                return Err(UdsError::RequiredTimeDelayNotExpired);
            }
            let mut r = vec![0x67, sub];
            if self.security.is_unlocked(index) {
                r.resize(2 + level.seed_length, 0);
            } else {
                let mut seed = vec![0; level.seed_length];
                app.fill_seed(&mut seed);
                r.extend_from_slice(&seed);
                self.security.remember_seed(index, seed);
            }
            return Ok(Some(r));
        }
        if req.len() != 2 + level.key_length {
            return Err(UdsError::IncorrectMessageLengthOrInvalidFormat);
        }
        if self.security.seed(index).is_none() {
            return Err(UdsError::RequestSequenceError);
        }
        if self.security.delay_active(index, &level, now_us) {
            return Err(UdsError::RequiredTimeDelayNotExpired);
        }
        let secret = self.secret.as_deref().unwrap_or_default();
        match self
            .security
            .send_key(index, &level, secret, &req[2..], now_us)
        {
            KeyVerdict::Unlocked => Ok((req[1] & SUPPRESS_POSITIVE == 0).then(|| vec![0x67, sub])),
            KeyVerdict::Invalid => Err(UdsError::InvalidKey),
            KeyVerdict::Exceeded => Err(UdsError::ExceedNumberOfAttempts),
        }
    }

    /// 0x2E: `[0x2E, did, value]` -> `[0x6E, did]`, through the application's validator.
    fn write_data(
        &mut self,
        req: &[u8],
        app: &mut dyn Application,
    ) -> Result<Option<Vec<u8>>, UdsError> {
        if req.len() < 4 {
            return Err(UdsError::IncorrectMessageLengthOrInvalidFormat);
        }
        let id = u16::from_be_bytes([req[1], req[2]]);
        let did = self
            .desc
            .did(id)
            .filter(|d| d.write.is_some() && d.session_mask & (1 << self.session) != 0)
            .ok_or(UdsError::RequestOutOfRange)?;
        let (Some(level), Some(key)) = (did.write, did.key.as_deref()) else {
            return Err(UdsError::RequestOutOfRange);
        };
        if !self.security.is_unlocked(level) {
            return Err(UdsError::SecurityAccessDenied);
        }
        if req.len() != 3 + did.length {
            return Err(UdsError::IncorrectMessageLengthOrInvalidFormat);
        }
        let value = decode(did, &req[3..]) * did.scale;
        app.write_value(key, value)?;
        Ok(Some(vec![0x6E, req[1], req[2]]))
    }

    /// 0x11 hardReset (0x01): `[0x11, 0x01]` -> `[0x51, 0x01]` when the application resets
    /// (the ECU only in INIT or SAFE, a rule of its control loop; else 0x22). The session
    /// returns to default, security locks, and a new operation cycle starts.
    fn ecu_reset(
        &mut self,
        req: &[u8],
        app: &mut dyn Application,
    ) -> Result<Option<Vec<u8>>, UdsError> {
        if req.len() != 2 {
            return Err(UdsError::IncorrectMessageLengthOrInvalidFormat);
        }
        let sub = req[1] & !SUPPRESS_POSITIVE;
        if sub != 0x01 {
            return Err(UdsError::SubFunctionNotSupported);
        }
        app.reset()?;
        self.enter_default_session();
        self.memory.start_cycle();
        Ok((req[1] & SUPPRESS_POSITIVE == 0).then(|| vec![0x51, sub]))
    }

    /// 0x31: `[0x31, type, rid]` -> `[0x71, type, rid, record]`; results of a running routine
    /// are pending (0x78) until it ends.
    fn routine_control(
        &mut self,
        req: &[u8],
        app: &mut dyn Application,
    ) -> Result<Option<Vec<u8>>, UdsError> {
        if req.len() < 4 {
            return Err(UdsError::IncorrectMessageLengthOrInvalidFormat);
        }
        let op = match req[1] & !SUPPRESS_POSITIVE {
            0x01 => RoutineOp::Start,
            0x02 => RoutineOp::Stop,
            0x03 => RoutineOp::Results,
            _ => return Err(UdsError::SubFunctionNotSupported),
        };
        let id = u16::from_be_bytes([req[2], req[3]]);
        let routine = self
            .desc
            .routine(id)
            .filter(|r| r.session_mask & (1 << self.session) != 0)
            .ok_or(UdsError::RequestOutOfRange)?
            .clone();
        if routine
            .security
            .is_some_and(|l| !self.security.is_unlocked(l))
        {
            return Err(UdsError::SecurityAccessDenied);
        }
        if req.len() != 4 {
            return Err(UdsError::IncorrectMessageLengthOrInvalidFormat); // no option record
        }
        match app.routine(&routine, op)? {
            RoutineReply::Running => Err(UdsError::RequestCorrectlyReceivedResponsePending),
            RoutineReply::Record(rec) => {
                let mut r = vec![0x71, req[1] & !SUPPRESS_POSITIVE, req[2], req[3]];
                r.extend_from_slice(&rec);
                Ok((req[1] & SUPPRESS_POSITIVE == 0).then_some(r))
            }
        }
    }

    fn encode(&self, did: &Did, live: &LiveData, app: Option<&dyn Application>, out: &mut Vec<u8>) {
        let text = |s: &str, out: &mut Vec<u8>| {
            let mut b = s.as_bytes().to_vec();
            b.retain(|c| c.is_ascii() && !c.is_ascii_control());
            b.resize(did.length, 0);
            out.extend_from_slice(&b);
        };
        let calibration = did
            .key
            .as_deref()
            .zip(app)
            .and_then(|(k, a)| a.read_value(k));
        let number = match did.name.as_str() {
            _ if did.key.is_some() => calibration.unwrap_or(0.0),
            "software_version" => return text(&self.ident.software_version, out),
            "git_revision" => return text(&self.ident.git_revision, out),
            "dbc_crc32" => f64::from(self.ident.dbc_crc32),
            "diagnostics_crc32" => f64::from(self.desc.crc32),
            "config_crc32" => f64::from(self.ident.config_crc32),
            "ecu_mode" => f64::from(live.ecu_mode),
            "fault_flags" => f64::from(live.fault_flags),
            "d1_hat" => live.d1_hat,
            "sigma" => live.sigma,
            "command" => live.command,
            "good_frames" => live.good_frames as f64,
            "rejected_frames" => live.rejected_frames as f64,
            "reaction_p99" => live.reaction_p99_us,
            _ => 0.0, // a DID the description has and this server cannot fill: zeros
        };
        if did.data_type == DataType::Ascii {
            return text(&format!("{number}"), out);
        }
        // Physical to raw, rounded and saturated to the type; NaN reads as 0.
        let raw = (number / did.scale).round();
        let raw = if raw.is_nan() { 0.0 } else { raw };
        match did.data_type {
            DataType::U8 => out.push(raw.clamp(0.0, 255.0) as u8),
            DataType::U16 => out.extend_from_slice(&(raw.clamp(0.0, 65535.0) as u16).to_be_bytes()),
            DataType::U32 => {
                out.extend_from_slice(&(raw.clamp(0.0, u32::MAX as f64) as u32).to_be_bytes())
            }
            DataType::I16 => out.extend_from_slice(
                &(raw.clamp(i16::MIN as f64, i16::MAX as f64) as i16).to_be_bytes(),
            ),
            DataType::I32 => out.extend_from_slice(
                &(raw.clamp(i32::MIN as f64, i32::MAX as f64) as i32).to_be_bytes(),
            ),
            DataType::Ascii => unreachable!("handled above"),
        }
    }
}

/// The raw number of `did` in `bytes` (big endian; the caller checked the length).
fn decode(did: &Did, bytes: &[u8]) -> f64 {
    let be = |n: usize| {
        bytes[..n]
            .iter()
            .fold(0u64, |acc, &b| acc << 8 | u64::from(b))
    };
    match did.data_type {
        DataType::U8 | DataType::U16 | DataType::U32 => be(did.length) as f64,
        DataType::I16 => f64::from(be(2) as u16 as i16),
        DataType::I32 => f64::from(be(4) as u32 as i32),
        DataType::Ascii => f64::NAN, // never writable (validated)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn server() -> UdsServer {
        UdsServer::new(
            Description::shipped().unwrap(),
            Identification {
                software_version: "0.1.0".into(),
                git_revision: "abc1234".into(),
                dbc_crc32: 0x1234_5678,
                config_crc32: 0x9abc_def0,
            },
        )
    }

    fn send(s: &mut UdsServer, req: &[u8], t_us: u64) -> Vec<u8> {
        s.handle(req, false, t_us, &LiveData::default(), &mut NoApplication)
            .into_bytes()
            .unwrap_or_default()
    }

    /// An application that records what it was asked.
    #[derive(Default)]
    struct FakeApp {
        k1: f64,
        safe: bool,
        resets: u32,
        /// Results polls left before the routine ends (`None`: never started).
        running: Option<u32>,
    }

    impl Application for FakeApp {
        fn read_value(&self, key: &str) -> Option<f64> {
            (key == "controller.k1").then_some(self.k1)
        }
        fn write_value(&mut self, key: &str, value: f64) -> Result<(), Refusal> {
            match key {
                "controller.k1" if value <= 1000.0 => {
                    self.k1 = value;
                    Ok(())
                }
                "controller.k1" => Err(Refusal::OutOfRange),
                _ if self.safe => Ok(()),
                _ => Err(Refusal::ConditionsNotCorrect),
            }
        }
        fn reset(&mut self) -> Result<(), Refusal> {
            if !self.safe {
                return Err(Refusal::ConditionsNotCorrect); // as the ECU: INIT or SAFE only
            }
            self.resets += 1;
            Ok(())
        }
        fn routine(&mut self, _r: &Routine, op: RoutineOp) -> Result<RoutineReply, Refusal> {
            match (op, self.running) {
                (RoutineOp::Start, _) if !self.safe => Err(Refusal::ConditionsNotCorrect),
                (RoutineOp::Start, _) => {
                    self.running = Some(2);
                    Ok(RoutineReply::Record(vec![1]))
                }
                (_, None) => Err(Refusal::SequenceError),
                (RoutineOp::Stop, Some(_)) => Ok(RoutineReply::Record(vec![4])),
                (RoutineOp::Results, Some(0)) => Ok(RoutineReply::Record(vec![2])),
                (RoutineOp::Results, Some(n)) => {
                    self.running = Some(n - 1);
                    Ok(RoutineReply::Running)
                }
            }
        }
        fn fill_seed(&mut self, seed: &mut [u8]) {
            seed.fill(7);
        }
    }

    const SECRET: &[u8] = b"0123456789abcdef";

    fn secured() -> UdsServer {
        let d = Description::shipped().unwrap();
        let sec = Security::new(&d);
        server().with_security(Some(SECRET.to_vec()), sec)
    }

    fn ask(s: &mut UdsServer, app: &mut FakeApp, req: &[u8], t_us: u64) -> Vec<u8> {
        s.handle(req, false, t_us, &LiveData::default(), app)
            .into_bytes()
            .unwrap_or_default()
    }

    fn unlock(s: &mut UdsServer, app: &mut FakeApp, t_us: u64) {
        let seed = ask(s, app, &[0x27, 0x01], t_us);
        assert_eq!(seed[..2], [0x67, 0x01]);
        let mut req = vec![0x27, 0x02];
        req.extend(crate::security::key_for(SECRET, &seed[2..], 16));
        assert_eq!(ask(s, app, &req, t_us), [0x67, 0x02]);
    }

    #[test]
    fn security_access_unlocks_with_the_hmac_key_and_delays_after_three_wrong_keys() {
        let mut s = secured();
        let mut app = FakeApp::default();
        assert_eq!(ask(&mut s, &mut app, &[0x27, 0x01], 0), [0x7F, 0x27, 0x7F]);
        ask(&mut s, &mut app, &[0x10, 0x03], 0);
        assert_eq!(ask(&mut s, &mut app, &[0x27, 0x03], 0), [0x7F, 0x27, 0x12]);
        assert_eq!(ask(&mut s, &mut app, &[0x27], 0), [0x7F, 0x27, 0x13]);
        assert_eq!(
            ask(&mut s, &mut app, &[0x27, 0x01, 0x00], 0),
            [0x7F, 0x27, 0x13]
        );
        let key = [0x27, 0x02, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0];
        assert_eq!(
            ask(&mut s, &mut app, &key, 0),
            [0x7F, 0x27, 0x24],
            "no seed"
        );
        let seed = ask(&mut s, &mut app, &[0x27, 0x01], 0);
        assert_eq!(seed, [[0x67, 0x01].as_slice(), &[7; 16]].concat());
        assert_eq!(ask(&mut s, &mut app, &key[..10], 0), [0x7F, 0x27, 0x13]);
        assert_eq!(ask(&mut s, &mut app, &key, 0), [0x7F, 0x27, 0x35]);
        ask(&mut s, &mut app, &[0x27, 0x01], 0);
        assert_eq!(ask(&mut s, &mut app, &key, 0), [0x7F, 0x27, 0x35]);
        ask(&mut s, &mut app, &[0x27, 0x01], 0);
        assert_eq!(ask(&mut s, &mut app, &key, 0), [0x7F, 0x27, 0x36]);
        assert_eq!(
            ask(&mut s, &mut app, &[0x27, 0x01], 1_000),
            [0x7F, 0x27, 0x37]
        );
        assert!(
            s.security_mut().take_dirty(),
            "the counter is to be persisted"
        );
        // after the delay, one attempt, then the delay again
        let after = 10_000_001;
        for t in (1_000..after).step_by(4_000_000) {
            ask(&mut s, &mut app, &[0x3E, 0x00], t); // keeps the session (S3)
        }
        ask(&mut s, &mut app, &[0x27, 0x01], after);
        assert_eq!(ask(&mut s, &mut app, &key, after), [0x7F, 0x27, 0x36]);
        let later = after + 10_000_000;
        for t in (after..later).step_by(4_000_000) {
            ask(&mut s, &mut app, &[0x3E, 0x00], t);
        }
        unlock(&mut s, &mut app, later);
        assert_eq!(
            ask(&mut s, &mut app, &[0x27, 0x01], later),
            [[0x67, 0x01].as_slice(), &[0; 16]].concat(),
            "unlocked: a zero seed"
        );
        ask(&mut s, &mut app, &[0x10, 0x03], later);
        let k = ask(&mut s, &mut app, &[0x27, 0x01], later);
        assert_eq!(k[2..], [7; 16], "a session change locks again");
    }

    #[test]
    fn no_key_file_refuses_security_access() {
        let mut s = server();
        let mut app = FakeApp::default();
        ask(&mut s, &mut app, &[0x10, 0x03], 0);
        assert_eq!(ask(&mut s, &mut app, &[0x27, 0x01], 0), [0x7F, 0x27, 0x22]);
    }

    #[test]
    fn write_data_needs_the_session_and_security_and_goes_through_the_validator() {
        let mut s = secured();
        let mut app = FakeApp {
            k1: 20.0,
            ..FakeApp::default()
        };
        let write_k1 = |raw: u32| [[0x2E, 0x02, 0x01].as_slice(), &raw.to_be_bytes()].concat();
        assert_eq!(
            ask(&mut s, &mut app, &write_k1(1), 0),
            [0x7F, 0x2E, 0x31],
            "default session"
        );
        ask(&mut s, &mut app, &[0x10, 0x03], 0);
        assert_eq!(ask(&mut s, &mut app, &write_k1(1), 0), [0x7F, 0x2E, 0x33]);
        assert_eq!(
            ask(&mut s, &mut app, &[0x22, 0x02, 0x01], 0),
            [0x62, 0x02, 0x01, 0, 0, 0x4E, 0x20]
        );
        unlock(&mut s, &mut app, 0);
        assert_eq!(ask(&mut s, &mut app, &[0x2E, 0x02], 0), [0x7F, 0x2E, 0x13]);
        assert_eq!(
            ask(&mut s, &mut app, &write_k1(1)[..6], 0),
            [0x7F, 0x2E, 0x13]
        );
        assert_eq!(
            ask(&mut s, &mut app, &[0x2E, 0x01, 0x00, 3], 0),
            [0x7F, 0x2E, 0x31],
            "read-only"
        );
        assert_eq!(
            ask(&mut s, &mut app, &write_k1(30_000), 0),
            [0x6E, 0x02, 0x01]
        );
        assert_eq!(app.k1, 30.0);
        assert_eq!(
            ask(&mut s, &mut app, &write_k1(2_000_000), 0),
            [0x7F, 0x2E, 0x31]
        );
        assert_eq!(app.k1, 30.0, "a refused value changes nothing");
        let hold = [0x2E, 0x02, 0x04, 0x00, 0x05];
        assert_eq!(
            ask(&mut s, &mut app, &hold, 0),
            [0x7F, 0x2E, 0x22],
            "SAFE only"
        );
    }

    #[test]
    fn ecu_reset_only_in_init_or_safe_and_it_ends_the_session() {
        let mut s = secured();
        let mut app = FakeApp::default();
        assert_eq!(ask(&mut s, &mut app, &[0x11, 0x01], 0), [0x7F, 0x11, 0x22]);
        assert_eq!(ask(&mut s, &mut app, &[0x11, 0x03], 0), [0x7F, 0x11, 0x12]);
        assert_eq!(ask(&mut s, &mut app, &[0x11], 0), [0x7F, 0x11, 0x13]);
        assert_eq!(app.resets, 0);
        app.safe = true;
        ask(&mut s, &mut app, &[0x10, 0x03], 0);
        assert_eq!(ask(&mut s, &mut app, &[0x11, 0x01], 0), [0x51, 0x01]);
        assert_eq!((app.resets, s.session()), (1, 0x01));
    }

    #[test]
    fn routine_control_starts_answers_results_pending_then_the_record() {
        let mut s = secured();
        let mut app = FakeApp::default();
        let start = [0x31, 0x01, 0x02, 0x01];
        let results = [0x31, 0x03, 0x02, 0x01];
        assert_eq!(
            ask(&mut s, &mut app, &start, 0),
            [0x7F, 0x31, 0x31],
            "default session"
        );
        ask(&mut s, &mut app, &[0x10, 0x03], 0);
        assert_eq!(ask(&mut s, &mut app, &start, 0), [0x7F, 0x31, 0x33]);
        unlock(&mut s, &mut app, 0);
        assert_eq!(
            ask(&mut s, &mut app, &[0x31, 0x01, 0x02], 0),
            [0x7F, 0x31, 0x13]
        );
        assert_eq!(
            ask(&mut s, &mut app, &[0x31, 0x05, 0x02, 0x01], 0),
            [0x7F, 0x31, 0x12]
        );
        assert_eq!(
            ask(&mut s, &mut app, &[0x31, 0x01, 0x12, 0x34], 0),
            [0x7F, 0x31, 0x31]
        );
        assert_eq!(
            ask(&mut s, &mut app, &[0x31, 0x01, 0x02, 0x01, 9], 0),
            [0x7F, 0x31, 0x13]
        );
        assert_eq!(
            ask(&mut s, &mut app, &results, 0),
            [0x7F, 0x31, 0x24],
            "never started"
        );
        assert_eq!(
            ask(&mut s, &mut app, &start, 0),
            [0x7F, 0x31, 0x22],
            "not SAFE"
        );
        app.safe = true;
        assert_eq!(
            ask(&mut s, &mut app, &start, 0),
            [0x71, 0x01, 0x02, 0x01, 1]
        );
        assert_eq!(ask(&mut s, &mut app, &results, 0), [0x7F, 0x31, 0x78]);
        assert_eq!(
            ask(&mut s, &mut app, &[0x3E, 0x00], 0),
            [0x7F, 0x3E, 0x21],
            "busy"
        );
        assert_eq!(s.poll(1_000, &mut app), Reply::Nothing);
        assert_eq!(
            s.poll(2_000, &mut app),
            Reply::Send(vec![0x71, 0x03, 0x02, 0x01, 2])
        );
        assert_eq!(s.poll(3_000, &mut app), Reply::Nothing);
        assert_eq!(
            ask(&mut s, &mut app, &[0x31, 0x02, 0x02, 0x01], 0),
            [0x71, 0x02, 0x02, 0x01, 4]
        );
    }

    #[test]
    fn session_control_switches_and_reports_the_timing() {
        let mut s = server();
        assert_eq!(
            send(&mut s, &[0x10, 0x03], 0),
            [0x50, 0x03, 0x00, 50, 0x01, 0xF4]
        );
        assert_eq!(s.session(), 0x03);
        assert_eq!(send(&mut s, &[0x10, 0x02], 1), [0x7F, 0x10, 0x12]);
        assert_eq!(send(&mut s, &[0x10], 2), [0x7F, 0x10, 0x13]);
        assert_eq!(send(&mut s, &[0x10, 0x81], 3), Vec::<u8>::new());
        assert_eq!(s.session(), 0x01);
    }

    #[test]
    fn s3_timeout_returns_to_the_default_session_unless_a_tester_is_present() {
        let mut s = server();
        send(&mut s, &[0x10, 0x03], 0);
        send(&mut s, &[0x3E, 0x80], 4_000_000);
        s.tick(8_999_999);
        assert_eq!(s.session(), 0x03);
        s.tick(9_000_000);
        assert_eq!(s.session(), 0x01);
    }

    #[test]
    fn tester_present_checks_length_and_sub_function() {
        let mut s = server();
        assert_eq!(send(&mut s, &[0x3E, 0x00], 0), [0x7E, 0x00]);
        assert_eq!(send(&mut s, &[0x3E, 0x01], 0), [0x7F, 0x3E, 0x12]);
        assert_eq!(send(&mut s, &[0x3E, 0x00, 0x00], 0), [0x7F, 0x3E, 0x13]);
    }

    #[test]
    fn read_data_serves_several_dids_and_skips_the_unknown() {
        let mut s = server();
        let live = LiveData {
            ecu_mode: 1,
            d1_hat: -0.25,
            ..LiveData::default()
        };
        let Reply::Send(r) = s.handle(
            &[0x22, 0x01, 0x00, 0x12, 0x34, 0x01, 0x02],
            false,
            0,
            &live,
            &mut NoApplication,
        ) else {
            panic!()
        };
        assert_eq!(r, [0x62, 0x01, 0x00, 1, 0x01, 0x02, 0xFF, 0xFC, 0x2F, 0x70]);
        let r = send(&mut s, &[0x22, 0xF1, 0xA0], 0);
        assert_eq!(&r[..3], [0x62, 0xF1, 0xA0]);
        assert_eq!(&r[3..], b"abc1234\0\0\0\0\0");
    }

    #[test]
    fn read_data_negative_responses() {
        let mut s = server();
        assert_eq!(send(&mut s, &[0x22, 0x12, 0x34], 0), [0x7F, 0x22, 0x31]);
        assert_eq!(send(&mut s, &[0x22, 0x01], 0), [0x7F, 0x22, 0x13]);
        assert_eq!(send(&mut s, &[0x22], 0), [0x7F, 0x22, 0x13]);
        // reaction_p99 is extended-session only
        assert_eq!(send(&mut s, &[0x22, 0x01, 0x10], 0), [0x7F, 0x22, 0x31]);
        send(&mut s, &[0x10, 0x03], 0);
        assert_eq!(send(&mut s, &[0x22, 0x01, 0x10], 0).len(), 7);
    }

    #[test]
    fn unknown_services_are_refused_and_functional_requests_get_no_such_refusal() {
        let mut s = server();
        assert_eq!(send(&mut s, &[0x99], 0), [0x7F, 0x99, 0x11]);
        assert_eq!(send(&mut s, &[0x23, 0x11, 0, 0], 0), [0x7F, 0x23, 0x11]);
        let l = LiveData::default();
        assert_eq!(
            s.handle(&[0x99], true, 0, &l, &mut NoApplication),
            Reply::Nothing
        );
        assert_eq!(
            s.handle(&[0x3E, 0x00], true, 0, &l, &mut NoApplication),
            Reply::Send(vec![0x7E, 0x00])
        );
        assert_eq!(
            s.handle(&[], false, 0, &l, &mut NoApplication),
            Reply::Nothing
        );
        // length errors are answered even when functional
        assert_eq!(
            s.handle(&[0x3E], true, 0, &l, &mut NoApplication),
            Reply::Send(vec![0x7F, 0x3E, 0x13])
        );
    }

    #[test]
    fn dtc_services_report_count_list_snapshot_extended_data_and_clear() {
        let mut s = server();
        s.memory_mut().start_cycle();
        let live = LiveData {
            ecu_mode: 3,
            safe_reason: 1, // sensor timeout
            good_frames: 42,
            ..LiveData::default()
        };
        s.sample(&live);
        // 0x01: one DTC confirmed (mask 0x08)
        assert_eq!(
            send(&mut s, &[0x19, 0x01, 0x08], 0),
            [0x59, 0x01, 0xFF, 0x01, 0x00, 0x01]
        );
        // 0x02: that DTC with its status
        assert_eq!(
            send(&mut s, &[0x19, 0x02, 0x08], 0),
            [0x59, 0x02, 0xFF, 0x50, 0x01, 0x00, 0xAF]
        );
        // 0x0A: every supported DTC
        let all = send(&mut s, &[0x19, 0x0A], 0);
        assert_eq!(all.len(), 3 + 4 * s.description().dtcs.len());
        // 0x04: snapshot record 1, DIDs and values (ecu_mode 3 ... good_frames 42)
        let snap = send(&mut s, &[0x19, 0x04, 0x50, 0x01, 0x00, 0x01], 0);
        assert_eq!(&snap[..8], [0x59, 0x04, 0x50, 0x01, 0x00, 0xAF, 0x01, 6]);
        assert_eq!(&snap[8..11], [0x01, 0x00, 3]);
        let n = snap.len();
        assert_eq!(&snap[n - 12..n - 4], [0x01, 0x05, 0, 0, 0, 42, 0x01, 0x06]);
        // 0x06: occurrence counter 1, aging 0, FDC 127
        assert_eq!(
            send(&mut s, &[0x19, 0x06, 0x50, 0x01, 0x00, 0xFF], 0),
            [0x59, 0x06, 0x50, 0x01, 0x00, 0xAF, 0x01, 1, 0x02, 0, 0x03, 127]
        );
        // misuse
        assert_eq!(send(&mut s, &[0x19], 0), [0x7F, 0x19, 0x13]);
        assert_eq!(send(&mut s, &[0x19, 0x03], 0), [0x7F, 0x19, 0x12]);
        assert_eq!(send(&mut s, &[0x19, 0x02], 0), [0x7F, 0x19, 0x13]);
        assert_eq!(
            send(&mut s, &[0x19, 0x04, 0x12, 0x34, 0x56, 0x01], 0),
            [0x7F, 0x19, 0x31]
        );
        assert_eq!(
            send(&mut s, &[0x19, 0x04, 0x50, 0x01, 0x00, 0x07], 0),
            [0x7F, 0x19, 0x31]
        );
        assert_eq!(
            send(&mut s, &[0x14, 0x12, 0x34, 0x56], 0),
            [0x7F, 0x14, 0x31]
        );
        assert_eq!(send(&mut s, &[0x14, 0xFF, 0xFF], 0), [0x7F, 0x14, 0x13]);
        // clear
        assert_eq!(send(&mut s, &[0x14, 0xFF, 0xFF, 0xFF], 0), [0x54]);
        assert_eq!(
            send(&mut s, &[0x19, 0x01, 0x08], 0),
            [0x59, 0x01, 0xFF, 0x01, 0x00, 0x00]
        );
    }

    #[test]
    fn control_dtc_setting_needs_a_non_default_session_and_ends_with_it() {
        let mut s = server();
        s.memory_mut().start_cycle();
        assert_eq!(send(&mut s, &[0x85, 0x02], 0), [0x7F, 0x85, 0x7F]);
        send(&mut s, &[0x10, 0x03], 0);
        assert_eq!(send(&mut s, &[0x85, 0x02], 0), [0xC5, 0x02]);
        assert_eq!(send(&mut s, &[0x85, 0x05], 0), [0x7F, 0x85, 0x12]);
        s.sample(&LiveData {
            safe_reason: 1,
            ..LiveData::default()
        });
        assert_eq!(send(&mut s, &[0x19, 0x01, 0x08], 0)[5], 0, "frozen");
        send(&mut s, &[0x10, 0x01], 0);
        assert!(s.memory().dtc_setting(), "on again in the default session");
    }

    #[test]
    fn non_finite_live_values_read_as_zero_and_large_ones_saturate() {
        let mut s = server();
        let live = LiveData {
            d1_hat: f64::NAN,
            sigma: 1e12,
            ..LiveData::default()
        };
        let Reply::Send(r) = s.handle(
            &[0x22, 0x01, 0x02, 0x01, 0x03],
            false,
            0,
            &live,
            &mut NoApplication,
        ) else {
            panic!()
        };
        assert_eq!(
            r,
            [0x62, 0x01, 0x02, 0, 0, 0, 0, 0x01, 0x03, 0x7F, 0xFF, 0xFF, 0xFF]
        );
    }
}
