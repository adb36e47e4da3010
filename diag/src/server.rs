//! The UDS server: one request in, at most one response out, time passed in.

use automotive_diag::uds::{UdsCommand, UdsError};

use crate::description::{DataType, Description, Did};
use crate::fault_memory::{status, FaultMemory};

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
}

impl UdsServer {
    /// A server in the default session with an empty fault memory.
    pub fn new(desc: Description, ident: Identification) -> Self {
        let memory = FaultMemory::new(&desc);
        Self::with_memory(desc, ident, memory)
    }

    /// A server with the fault memory `memory` (restored by the shell).
    pub fn with_memory(desc: Description, ident: Identification, memory: FaultMemory) -> Self {
        Self {
            desc,
            ident,
            session: 0,
            last_request_us: 0,
            memory,
        }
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
                self.encode(did, live, &mut snap);
            }
        }
        self.memory
            .sample(live.safe_reason, live.fault_flags, || snap.clone());
    }

    fn enter_default_session(&mut self) {
        self.session = 0;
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

    /// Serves one request received at `now_us`; `functional`: it came on the functional id.
    pub fn handle(&mut self, req: &[u8], functional: bool, now_us: u64, live: &LiveData) -> Reply {
        self.tick(now_us);
        let Some(&sid) = req.first() else {
            return Reply::Nothing; // no service id: nothing to answer to
        };
        self.last_request_us = now_us;
        let out = match UdsCommand::try_from(sid) {
            Ok(UdsCommand::DiagnosticSessionControl) => self.session_control(req),
            Ok(UdsCommand::TesterPresent) => Self::tester_present(req),
            Ok(UdsCommand::ReadDataByIdentifier) => self.read_data(req, live),
            Ok(UdsCommand::ReadDTCInformation) => self.read_dtc(req),
            Ok(UdsCommand::ClearDiagnosticInformation) => self.clear_dtc(req),
            Ok(UdsCommand::ControlDTCSetting) => self.control_dtc_setting(req),
            _ => Err(UdsError::ServiceNotSupported),
        };
        match out {
            Ok(Some(resp)) => Reply::Send(resp),
            Ok(None) => Reply::Nothing,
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
    fn read_data(&self, req: &[u8], live: &LiveData) -> Result<Option<Vec<u8>>, UdsError> {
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
            self.encode(did, live, &mut r);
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

    fn encode(&self, did: &Did, live: &LiveData, out: &mut Vec<u8>) {
        let text = |s: &str, out: &mut Vec<u8>| {
            let mut b = s.as_bytes().to_vec();
            b.retain(|c| c.is_ascii() && !c.is_ascii_control());
            b.resize(did.length, 0);
            out.extend_from_slice(&b);
        };
        let number = match did.name.as_str() {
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
        match s.handle(req, false, t_us, &LiveData::default()) {
            Reply::Send(r) => r,
            Reply::Nothing => vec![],
        }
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
        let Reply::Send(r) = s.handle(&[0x22, 0x01, 0x00, 0x12, 0x34, 0x01, 0x02], false, 0, &live)
        else {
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
        assert_eq!(
            send(&mut s, &[0x31, 0x01, 0x02, 0x00], 0),
            [0x7F, 0x31, 0x11]
        );
        let l = LiveData::default();
        assert_eq!(s.handle(&[0x99], true, 0, &l), Reply::Nothing);
        assert_eq!(
            s.handle(&[0x3E, 0x00], true, 0, &l),
            Reply::Send(vec![0x7E, 0x00])
        );
        assert_eq!(s.handle(&[], false, 0, &l), Reply::Nothing);
        // length errors are answered even when functional
        assert_eq!(
            s.handle(&[0x3E], true, 0, &l),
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
        let Reply::Send(r) = s.handle(&[0x22, 0x01, 0x02, 0x01, 0x03], false, 0, &live) else {
            panic!()
        };
        assert_eq!(
            r,
            [0x62, 0x01, 0x02, 0, 0, 0, 0, 0x01, 0x03, 0x7F, 0xFF, 0xFF, 0xFF]
        );
    }
}
