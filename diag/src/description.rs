//! `dbc/diagnostics.toml`: parsed and validated once, at construction.

use serde::Deserialize;

/// The shipped description, `dbc/diagnostics.toml`.
pub const SHIPPED: &str = include_str!("../../dbc/diagnostics.toml");

/// A description that cannot be used, naming what and where.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DescriptionError {
    /// Not TOML, or not the schema.
    #[error("{origin}: {message}")]
    Parse {
        /// File.
        origin: String,
        /// The parser's message.
        message: String,
    },
    /// A value outside what is allowed.
    #[error("{origin}: {key} = {value}: {allowed}")]
    Invalid {
        /// File.
        origin: String,
        /// The key, e.g. `did[3].length`.
        key: String,
        /// The offending value.
        value: String,
        /// What is allowed.
        allowed: String,
    },
}

/// The ISO-TP ids (11-bit).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IsoTpIds {
    /// Tester to ECU.
    pub physical_request: u16,
    /// ECU to tester.
    pub physical_response: u16,
    /// Tester to every ECU.
    pub functional_request: u16,
}

/// Server timing [ms].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Timing {
    /// P2server.
    pub p2_server_ms: u16,
    /// P2*server.
    pub p2_star_server_ms: u32,
    /// S3server: a non-default session times out after this long without a request.
    pub s3_server_ms: u32,
}

/// A diagnostic session.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Session {
    /// Sub-function of 0x10.
    pub id: u8,
    /// Name (referenced by DIDs).
    pub name: String,
}

/// How a DID's value is encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DataType {
    /// Fixed-length ASCII, NUL padded.
    Ascii,
    /// Unsigned 8 bit.
    U8,
    /// Unsigned 16 bit, big endian.
    U16,
    /// Unsigned 32 bit, big endian.
    U32,
    /// Signed 16 bit, big endian.
    I16,
    /// Signed 32 bit, big endian.
    I32,
}

impl DataType {
    /// Encoded length of a number type (`None` for ASCII, whose length is the DID's).
    pub fn number_len(self) -> Option<usize> {
        match self {
            DataType::Ascii => None,
            DataType::U8 => Some(1),
            DataType::U16 | DataType::I16 => Some(2),
            DataType::U32 | DataType::I32 => Some(4),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDid {
    id: u16,
    name: String,
    #[serde(rename = "type")]
    data_type: DataType,
    length: Option<usize>,
    scale: Option<f64>,
    unit: Option<String>,
    sessions: Vec<String>,
    key: Option<String>,
    write: Option<String>,
    description: String,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSecurityLevel {
    level: u8,
    name: String,
    seed_length: usize,
    key_length: usize,
    max_attempts: u8,
    delay_ms: u32,
    sessions: Vec<String>,
    description: String,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRoutine {
    id: u16,
    name: String,
    sessions: Vec<String>,
    security: Option<String>,
    #[serde(default)]
    parameters: std::collections::BTreeMap<String, f64>,
    description: String,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
struct Raw {
    isotp: IsoTpIds,
    timing: Timing,
    session: Vec<Session>,
    security_level: Vec<RawSecurityLevel>,
    did: Vec<RawDid>,
    routine: Vec<RawRoutine>,
    fault_memory: FaultMemoryConfig,
    dtc: Vec<RawDtc>,
}

/// A security level of 0x27 SecurityAccess: requestSeed is sub-function `level`, sendKey
/// `level + 1`. The key is the first `key_length` bytes of HMAC-SHA256(secret, seed), the
/// secret being the ECU's key file (never in the repository).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SecurityLevel {
    /// requestSeed sub-function (odd, 0x01..=0x41).
    pub level: u8,
    /// Name (referenced by DIDs and routines).
    pub name: String,
    /// Seed length [bytes].
    pub seed_length: usize,
    /// Key length [bytes] (at most 32, the HMAC-SHA256 length).
    pub key_length: usize,
    /// Failed sendKey attempts before the delay timer starts (0x36).
    pub max_attempts: u8,
    /// The delay timer [ms] (0x37 until it runs out; it survives a restart).
    pub delay_ms: u32,
    /// Bit `i` set: available in session `Description::sessions[i]`.
    pub session_mask: u32,
    /// What it unlocks.
    pub description: String,
}

/// A routine of 0x31 RoutineControl.
#[derive(Debug, Clone, PartialEq)]
pub struct Routine {
    /// Routine identifier.
    pub id: u16,
    /// Name (what the application runs).
    pub name: String,
    /// Bit `i` set: may be controlled in session `Description::sessions[i]`.
    pub session_mask: u32,
    /// Index into `Description::security_levels` that must be unlocked, if any.
    pub security: Option<usize>,
    /// The application's parameters (names and values; the application validates them).
    pub parameters: std::collections::BTreeMap<String, f64>,
    /// What it does.
    pub description: String,
}

/// `[fault_memory]`.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultMemoryConfig {
    /// Operation cycles without a failure after which a confirmed DTC is erased.
    pub aging_cycles: u8,
    /// DIDs stored in each snapshot record.
    pub snapshot_dids: Vec<u16>,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawDtc {
    code: u32,
    name: String,
    condition: String,
    fail_step: u8,
    pass_step: u8,
    warning: bool,
    description: String,
}

/// What a DTC's test looks at in a live sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Condition {
    /// The supervisor's SAFE reason has this raw value (suspension.dbc's SafetyReason).
    Reason(u8),
    /// This bit of the live fault flags is set.
    Flag(u8),
    /// The persisted fault memory was corrupt at start (set once, by the shell).
    MemoryCorrupt,
}

/// A diagnostic trouble code.
#[derive(Debug, Clone, PartialEq)]
pub struct Dtc {
    /// 3-byte code (2-byte ISO 15031-6 code, failure-type byte).
    pub code: u32,
    /// Name.
    pub name: String,
    /// Its test.
    pub condition: Condition,
    /// Debounce step per failed sample (1..=127).
    pub fail_step: u8,
    /// Debounce step per passed sample (1..=128).
    pub pass_step: u8,
    /// Sets warningIndicatorRequested while failed.
    pub warning: bool,
    /// What it means.
    pub description: String,
}

/// SafetyReason names of suspension.dbc (VAL_ table), for `reason:` conditions.
const REASONS: [(&str, u8); 7] = [
    ("sensor_timeout", 1),
    ("implausible_sensor", 2),
    ("second_sender", 3),
    ("state_flapping", 4),
    ("bus_off", 5),
    ("shutdown", 6),
    ("non_finite", 7),
];

/// Live fault-flag names, bit 0 up (the ECU's `EcuLive::fault_flags`), for `flag:` conditions.
pub const FLAGS: [&str; 8] = [
    "sensor_timeout",
    "sensor_invalid",
    "non_finite",
    "overrun",
    "tx_overflow",
    "saturated",
    "rate_limited",
    "degraded",
];

/// A data identifier.
#[derive(Debug, Clone, PartialEq)]
pub struct Did {
    /// Identifier.
    pub id: u16,
    /// Name (what the server fills it with).
    pub name: String,
    /// Encoding.
    pub data_type: DataType,
    /// Encoded length [bytes].
    pub length: usize,
    /// Physical value = raw * scale.
    pub scale: f64,
    /// Unit of the physical value.
    pub unit: String,
    /// Bit `i` set: readable in session `Description::sessions[i]`.
    pub session_mask: u32,
    /// The configuration key it reads (and writes), for calibration DIDs.
    pub key: Option<String>,
    /// Index into `Description::security_levels` that must be unlocked to write it with 0x2E
    /// (`None`: read-only). Writes are allowed in the sessions it may be read in.
    pub write: Option<usize>,
    /// What it is.
    pub description: String,
}

/// The validated description.
#[derive(Debug, Clone, PartialEq)]
pub struct Description {
    /// ISO-TP ids.
    pub isotp: IsoTpIds,
    /// Timing.
    pub timing: Timing,
    /// Sessions; index 0 is the default session (id 0x01).
    pub sessions: Vec<Session>,
    /// Security levels of 0x27.
    pub security_levels: Vec<SecurityLevel>,
    /// Data identifiers, sorted by id.
    pub dids: Vec<Did>,
    /// Routines of 0x31.
    pub routines: Vec<Routine>,
    /// Fault memory settings.
    pub fault_memory: FaultMemoryConfig,
    /// Trouble codes, in the file's order.
    pub dtcs: Vec<Dtc>,
    /// CRC-32 (ISO-HDLC) of the text it was parsed from.
    pub crc32: u32,
}

/// CRC-32/ISO-HDLC, the checksum the identification DIDs report.
pub fn crc32(bytes: &[u8]) -> u32 {
    crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC).checksum(bytes)
}

impl Description {
    /// The shipped `dbc/diagnostics.toml`.
    pub fn shipped() -> Result<Self, DescriptionError> {
        Self::parse(SHIPPED, "dbc/diagnostics.toml")
    }

    /// Parses and validates `text`; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Self, DescriptionError> {
        let raw: Raw = toml::from_str(text).map_err(|e| DescriptionError::Parse {
            origin: origin.to_string(),
            message: e.to_string().trim_end().replace('\n', " "),
        })?;
        let bad = |key: String, value: String, allowed: &str| DescriptionError::Invalid {
            origin: origin.to_string(),
            key,
            value,
            allowed: allowed.to_string(),
        };
        for (key, id) in [
            ("isotp.physical_request", raw.isotp.physical_request),
            ("isotp.physical_response", raw.isotp.physical_response),
            ("isotp.functional_request", raw.isotp.functional_request),
        ] {
            if id > 0x7FF {
                return Err(bad(
                    key.into(),
                    format!("{id:#x}"),
                    "an 11-bit id (<= 0x7FF)",
                ));
            }
        }
        let ids = raw.isotp;
        if ids.physical_request == ids.physical_response
            || ids.functional_request == ids.physical_response
            || ids.functional_request == ids.physical_request
        {
            return Err(bad(
                "isotp".into(),
                format!("{ids:?}"),
                "three different ids",
            ));
        }
        if raw.timing.s3_server_ms == 0 || raw.timing.p2_server_ms == 0 {
            return Err(bad(
                "timing".into(),
                format!("{:?}", raw.timing),
                "times > 0",
            ));
        }
        if raw.session.first().map(|s| s.id) != Some(0x01) || raw.session.len() > 32 {
            return Err(bad(
                "session[0].id".into(),
                format!("{:?}", raw.session.first().map(|s| s.id)),
                "the default session 0x01 first, at most 32 sessions",
            ));
        }
        for (i, s) in raw.session.iter().enumerate() {
            if s.id == 0
                || s.id > 0x7F
                || raw.session[..i]
                    .iter()
                    .any(|o| o.id == s.id || o.name == s.name)
            {
                return Err(bad(
                    format!("session[{i}]"),
                    format!("{:#04x} {:?}", s.id, s.name),
                    "a unique id in 0x01..=0x7F and a unique name",
                ));
            }
        }
        let mask_of = |key: String, names: &[String]| {
            let mut mask = 0u32;
            for name in names {
                let Some(k) = raw.session.iter().position(|s| &s.name == name) else {
                    return Err(bad(key, name.clone(), "a session declared in [[session]]"));
                };
                mask |= 1 << k;
            }
            Ok(mask)
        };
        let mut security_levels = Vec::with_capacity(raw.security_level.len());
        for (i, l) in raw.security_level.iter().enumerate() {
            if l.level % 2 == 0 || !(0x01..=0x41).contains(&l.level) {
                return Err(bad(
                    format!("security_level[{i}].level"),
                    format!("{:#04x}", l.level),
                    "an odd requestSeed sub-function in 0x01..=0x41",
                ));
            }
            if raw.security_level[..i]
                .iter()
                .any(|o| o.level == l.level || o.name == l.name)
            {
                return Err(bad(
                    format!("security_level[{i}]"),
                    format!("{:#04x} {:?}", l.level, l.name),
                    "a unique level and name",
                ));
            }
            if !(4..=32).contains(&l.seed_length) || !(4..=32).contains(&l.key_length) {
                return Err(bad(
                    format!("security_level[{i}].seed_length"),
                    format!("{} / {}", l.seed_length, l.key_length),
                    "seed_length and key_length 4..=32 (HMAC-SHA256 gives 32 bytes)",
                ));
            }
            if l.max_attempts == 0 || l.delay_ms == 0 {
                return Err(bad(
                    format!("security_level[{i}].max_attempts"),
                    format!("{} / {} ms", l.max_attempts, l.delay_ms),
                    "max_attempts >= 1 and delay_ms > 0",
                ));
            }
            security_levels.push(SecurityLevel {
                level: l.level,
                name: l.name.clone(),
                seed_length: l.seed_length,
                key_length: l.key_length,
                max_attempts: l.max_attempts,
                delay_ms: l.delay_ms,
                session_mask: mask_of(format!("security_level[{i}].sessions"), &l.sessions)?,
                description: l.description.clone(),
            });
        }
        let level_of = |key: String, name: &Option<String>| match name {
            None => Ok(None),
            Some(n) => security_levels
                .iter()
                .position(|l| &l.name == n)
                .map(Some)
                .ok_or_else(|| bad(key, n.clone(), "a level declared in [[security_level]]")),
        };
        let mut dids = Vec::with_capacity(raw.did.len());
        for (i, d) in raw.did.iter().enumerate() {
            let length = match (d.data_type.number_len(), d.length) {
                (Some(n), None) => n,
                (None, Some(n)) if (1..=64).contains(&n) => n,
                _ => {
                    return Err(bad(
                        format!("did[{i}].length"),
                        format!("{:?}", d.length),
                        "1..=64 for ascii, absent for numbers",
                    ))
                }
            };
            let scale = d.scale.unwrap_or(1.0);
            if !(scale.is_finite() && scale > 0.0) {
                return Err(bad(
                    format!("did[{i}].scale"),
                    scale.to_string(),
                    "a finite number > 0",
                ));
            }
            if raw.did[..i]
                .iter()
                .any(|o| o.id == d.id || o.name == d.name)
            {
                return Err(bad(
                    format!("did[{i}].id"),
                    format!("{:#06x} {:?}", d.id, d.name),
                    "a unique id and name",
                ));
            }
            let session_mask = mask_of(format!("did[{i}].sessions"), &d.sessions)?;
            let write = level_of(format!("did[{i}].write"), &d.write)?;
            if (write.is_some() && d.key.is_none())
                || (d.key.is_some() && d.data_type == DataType::Ascii)
            {
                return Err(bad(
                    format!("did[{i}].key"),
                    format!("{:?}", d.key),
                    "a configuration key on a number DID, required for a writable DID",
                ));
            }
            dids.push(Did {
                id: d.id,
                name: d.name.clone(),
                data_type: d.data_type,
                length,
                scale,
                unit: d.unit.clone().unwrap_or_default(),
                session_mask,
                key: d.key.clone(),
                write,
                description: d.description.clone(),
            });
        }
        dids.sort_by_key(|d| d.id);
        let mut routines = Vec::with_capacity(raw.routine.len());
        for (i, r) in raw.routine.iter().enumerate() {
            if raw.routine[..i]
                .iter()
                .any(|o| o.id == r.id || o.name == r.name)
            {
                return Err(bad(
                    format!("routine[{i}].id"),
                    format!("{:#06x} {:?}", r.id, r.name),
                    "a unique id and name",
                ));
            }
            if let Some((k, v)) = r.parameters.iter().find(|(_, v)| !v.is_finite()) {
                return Err(bad(
                    format!("routine[{i}].parameters.{k}"),
                    v.to_string(),
                    "a finite number",
                ));
            }
            routines.push(Routine {
                id: r.id,
                name: r.name.clone(),
                session_mask: mask_of(format!("routine[{i}].sessions"), &r.sessions)?,
                security: level_of(format!("routine[{i}].security"), &r.security)?,
                parameters: r.parameters.clone(),
                description: r.description.clone(),
            });
        }
        for (i, id) in raw.fault_memory.snapshot_dids.iter().enumerate() {
            let d = dids.iter().find(|d| d.id == *id);
            if d.is_none_or(|d| d.data_type == DataType::Ascii) {
                return Err(bad(
                    format!("fault_memory.snapshot_dids[{i}]"),
                    format!("{id:#06x}"),
                    "a declared number DID",
                ));
            }
        }
        if raw.fault_memory.snapshot_dids.len() > 16 || raw.dtc.len() > 64 {
            return Err(bad(
                "fault_memory".into(),
                format!(
                    "{} snapshot DIDs, {} DTCs",
                    raw.fault_memory.snapshot_dids.len(),
                    raw.dtc.len()
                ),
                "at most 16 snapshot DIDs and 64 DTCs (the memory is bounded)",
            ));
        }
        let mut dtcs = Vec::with_capacity(raw.dtc.len());
        for (i, d) in raw.dtc.iter().enumerate() {
            if d.code > 0xFF_FFFF || d.code == 0 || d.code == 0xFF_FFFF {
                return Err(bad(
                    format!("dtc[{i}].code"),
                    format!("{:#x}", d.code),
                    "a 3-byte code other than 0x000000 and 0xFFFFFF",
                ));
            }
            if raw.dtc[..i]
                .iter()
                .any(|o| o.code == d.code || o.name == d.name)
            {
                return Err(bad(
                    format!("dtc[{i}].code"),
                    format!("{:#08x} {:?}", d.code, d.name),
                    "a unique code and name",
                ));
            }
            if !(1..=127).contains(&d.fail_step) || !(1..=128).contains(&d.pass_step) {
                return Err(bad(
                    format!("dtc[{i}].fail_step"),
                    format!("{} / {}", d.fail_step, d.pass_step),
                    "fail_step 1..=127 and pass_step 1..=128",
                ));
            }
            let condition = match d.condition.split_once(':') {
                Some(("reason", n)) => REASONS
                    .iter()
                    .find(|r| r.0 == n)
                    .map(|r| Condition::Reason(r.1)),
                Some(("flag", n)) => FLAGS
                    .iter()
                    .position(|f| *f == n)
                    .map(|b| Condition::Flag(b as u8)),
                Some(("memory", "corrupt")) => Some(Condition::MemoryCorrupt),
                _ => None,
            };
            let Some(condition) = condition else {
                return Err(bad(
                    format!("dtc[{i}].condition"),
                    d.condition.clone(),
                    "reason:<SafetyReason> (sensor_timeout, implausible_sensor, second_sender, state_flapping, bus_off, shutdown, non_finite), flag:<fault flag> or memory:corrupt",
                ));
            };
            dtcs.push(Dtc {
                code: d.code,
                name: d.name.clone(),
                condition,
                fail_step: d.fail_step,
                pass_step: d.pass_step,
                warning: d.warning,
                description: d.description.clone(),
            });
        }
        Ok(Self {
            isotp: raw.isotp,
            timing: raw.timing,
            sessions: raw.session,
            security_levels,
            dids,
            routines,
            fault_memory: raw.fault_memory,
            dtcs,
            crc32: crc32(text.as_bytes()),
        })
    }

    /// The routine with identifier `id`.
    pub fn routine(&self, id: u16) -> Option<&Routine> {
        self.routines.iter().find(|r| r.id == id)
    }

    /// The DID with identifier `id`.
    pub fn did(&self, id: u16) -> Option<&Did> {
        self.dids
            .binary_search_by_key(&id, |d| d.id)
            .ok()
            .map(|i| &self.dids[i])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_description_is_valid() {
        let d = Description::shipped().unwrap();
        assert_eq!(d.isotp.physical_request, 0x7E0);
        assert!(d.did(0xF195).is_some() && d.did(0x0100).is_some());
        assert_eq!(d.sessions[0].name, "default");
    }

    #[test]
    fn bad_descriptions_name_the_key_and_what_is_allowed() {
        let bad = |from: &str, to: &str| {
            let text = SHIPPED.replacen(from, to, 1);
            assert_ne!(text, SHIPPED, "{from}");
            Description::parse(&text, "t.toml").unwrap_err().to_string()
        };
        let e = bad("physical_request = 0x7E0", "physical_request = 0x800");
        assert!(e.contains("isotp.physical_request = 0x800"), "{e}");
        let e = bad("\nlength = 16", "\nlength = 0");
        assert!(e.contains("did[0].length") && e.contains("1..=64"), "{e}");
        let e = bad("sessions = [\"extended\"]", "sessions = [\"programming\"]");
        assert!(e.contains("sessions = programming"), "{e}");
        let e = bad("id = 0x0101", "id = 0x0100");
        assert!(e.contains("unique id"), "{e}");
        let e = bad("scale = 1e-6", "scale = -1.0");
        assert!(e.contains("scale = -1"), "{e}");
        let e = bad(
            "condition = \"reason:bus_off\"",
            "condition = \"reason:bus_of\"",
        );
        assert!(e.contains("dtc[4].condition = reason:bus_of"), "{e}");
        let e = bad("code = 0x500200", "code = 0x500100");
        assert!(e.contains("dtc[1].code") && e.contains("unique"), "{e}");
        let e = bad("snapshot_dids = [0x0100", "snapshot_dids = [0xF195");
        assert!(e.contains("snapshot_dids[0] = 0xf195"), "{e}");
        let e = bad("[timing]", "[timing]\nbogus = 1");
        assert!(e.contains("t.toml") && e.contains("bogus"), "{e}");
        let e = bad("level = 0x01", "level = 0x02");
        assert!(e.contains("security_level[0].level = 0x02"), "{e}");
        let e = bad("write = \"calibration\"", "write = \"programming\"");
        assert!(
            e.contains("did[") && e.contains("write = programming"),
            "{e}"
        );
        let e = bad("key = \"controller.S\"\n", "");
        assert!(
            e.contains(".key") && e.contains("required for a writable DID"),
            "{e}"
        );
        let e = bad("command_share = 0.1", "command_share = nan");
        assert!(
            e.contains("routine[0].parameters.command_share = NaN"),
            "{e}"
        );
    }
}
