//! E2E protection, AUTOSAR profile 1 style, parameterised by the DBC.
//!
//! The CRC algorithm is [`crate::messages::E2E_CRC_ALGORITHM`], generated from the DBC's
//! network attributes `E2ECrcPoly`, `E2ECrcInit`, `E2ECrcXorOut`, `E2ECrcRefIn`,
//! `E2ECrcRefOut` (its check value `E2ECrcCheck` is verified at compile time). The CRC lives in
//! the byte of the signal named by the message attribute `E2ECrcSignal` and covers
//! `[data_id & 0xFF, data_id >> 8]` followed by every other payload byte in order; the alive
//! counter is the signal named by `E2ECounterSignal` and wraps at its bit width. Messages with
//! `E2EDataId = 0` carry only an alive counter. Receiver tolerances (`E2EMaxDeltaCounter`,
//! `E2EMaxCounterErrors`, `E2EOkFramesToRecover`, `E2ETimeoutMs`) are message attributes too.
//!
//! The receiver side is [`E2eChecker`]: pure (told `now_us`, reads no clock), configured by the
//! generated [`MessageSpec`].

use crate::spec::MessageSpec;
use crc::Crc;

/// The CRC engine (table-driven, const), for the DBC's algorithm.
pub const CRC8: Crc<u8> = Crc::<u8>::new(&crate::messages::E2E_CRC_ALGORITHM);

/// CRC over data id (low byte, high byte) and every byte of `payload` except `crc_byte`.
#[inline]
pub fn e2e_crc(data_id: u16, crc_byte: usize, payload: &[u8]) -> u8 {
    let mut d = CRC8.digest();
    d.update(&data_id.to_le_bytes());
    let (head, tail) = payload.split_at(crc_byte.min(payload.len()));
    d.update(head);
    if let Some((_, rest)) = tail.split_first() {
        d.update(rest);
    }
    d.finalize()
}

/// The CRC `payload` should carry, or `None` if the message has no CRC.
#[inline]
pub fn spec_crc(spec: &MessageSpec, payload: &[u8]) -> Option<u8> {
    if !spec.has_crc() {
        return None;
    }
    spec.crc_byte()
        .map(|b| e2e_crc(spec.e2e_data_id, b, payload))
}

/// Write counter (raw value through the generated setter, wrapped to its width) and CRC (its
/// byte) into `payload`. `payload` must have the message's DLC; returns `false` otherwise.
pub fn protect(spec: &MessageSpec, payload: &mut [u8], counter: u8) -> bool {
    if payload.len() != usize::from(spec.dlc) {
        return false;
    }
    if let Some(s) = spec.counter_signal.and_then(|i| spec.signals.get(i)) {
        if !(s.set_raw)(payload, i64::from(counter & spec.counter_mask())) {
            return false;
        }
    }
    if let (Some(crc), Some(b)) = (spec_crc(spec, payload), spec.crc_byte()) {
        match payload.get_mut(b) {
            Some(slot) => *slot = crc,
            None => return false,
        }
    }
    true
}

/// Per-frame classification by the receiver.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// In sequence, CRC good, every signal in range.
    Ok,
    /// DLC differs from the DBC.
    WrongLength {
        /// DLC from the DBC.
        expected: u8,
        /// DLC received.
        got: u8,
    },
    /// CRC mismatch.
    CrcError,
    /// Same counter as the last accepted frame.
    Repeated,
    /// Counter advanced by more than `max_delta_counter` (modulo the counter's range), `by` =
    /// `max_delta_counter + 1 ..= counter_mask`.
    CounterJump {
        /// Counter increment (mod 16).
        by: u8,
    },
    /// A signal's raw value lies outside its DBC range.
    OutOfRange {
        /// DBC signal name.
        signal: &'static str,
    },
}

impl Verdict {
    /// Short machine name: `ok`, `wrong_length`, `crc_error`, `repeated`, `counter_jump`, `out_of_range`.
    pub fn kind(&self) -> &'static str {
        match self {
            Verdict::Ok => "ok",
            Verdict::WrongLength { .. } => "wrong_length",
            Verdict::CrcError => "crc_error",
            Verdict::Repeated => "repeated",
            Verdict::CounterJump { .. } => "counter_jump",
            Verdict::OutOfRange { .. } => "out_of_range",
        }
    }
    /// Whether this is a counter error (repeated or jump).
    pub fn is_counter_error(&self) -> bool {
        matches!(self, Verdict::Repeated | Verdict::CounterJump { .. })
    }
}

/// State of the received message stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MessageStatus {
    /// No good frame yet.
    NoData,
    /// Receiving good frames.
    Valid,
    /// More than `max_counter_errors` consecutive counter errors; frames are not accepted until
    /// `ok_frames_to_recover` consecutive in-sequence frames have been seen.
    Invalid,
    /// No good frame for longer than the timeout.
    TimedOut,
}

impl MessageStatus {
    /// Short machine name: `no_data`, `valid`, `invalid`, `timed_out`.
    pub fn kind(&self) -> &'static str {
        match self {
            MessageStatus::NoData => "no_data",
            MessageStatus::Valid => "valid",
            MessageStatus::Invalid => "invalid",
            MessageStatus::TimedOut => "timed_out",
        }
    }
}

/// Receiver tolerances.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CheckerConfig {
    /// Consecutive counter errors tolerated (each rejected) before the message is `Invalid`.
    pub max_counter_errors: u8,
    /// Consecutive in-sequence frames needed to leave `Invalid` (they are rejected meanwhile).
    pub ok_frames_to_recover: u8,
    /// Timeout (us); defaults to the DBC `E2ETimeoutMs` (0 = none).
    pub timeout_us: u64,
}

impl CheckerConfig {
    /// Defaults for a message, from its DBC attributes `E2EMaxCounterErrors`,
    /// `E2EOkFramesToRecover` and `E2ETimeoutMs`.
    pub fn for_spec(spec: &MessageSpec) -> Self {
        Self {
            max_counter_errors: spec.max_counter_errors,
            ok_frames_to_recover: spec.ok_frames_to_recover,
            timeout_us: u64::from(spec.timeout_ms) * 1000,
        }
    }
}

/// Result of checking one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CheckResult {
    /// Per-frame classification.
    pub verdict: Verdict,
    /// Stream status after this frame.
    pub status: MessageStatus,
    /// Whether the frame's data may be used (`verdict == Ok` and the stream is `Valid`).
    pub accepted: bool,
    /// Alive counter of the frame, if it could be read.
    pub counter: Option<u8>,
}

/// Counters kept by the checker.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CheckerStats {
    /// Frames accepted.
    pub accepted: u64,
    /// Frames rejected (any reason).
    pub rejected: u64,
    /// Wrong length.
    pub wrong_length: u64,
    /// CRC errors.
    pub crc_errors: u64,
    /// Repeated counters.
    pub repeated: u64,
    /// Counter jumps.
    pub counter_jumps: u64,
    /// Out-of-range signals.
    pub out_of_range: u64,
}

/// Pure receiver-side E2E checker for one message.
#[derive(Debug, Clone)]
pub struct E2eChecker {
    spec: &'static MessageSpec,
    cfg: CheckerConfig,
    last_counter: Option<u8>,
    last_good_us: Option<u64>,
    consecutive_counter_errors: u8,
    invalid: bool,
    recover_count: u8,
    stats: CheckerStats,
}

impl E2eChecker {
    /// Checker with [`CheckerConfig::for_spec`] defaults.
    pub fn new(spec: &'static MessageSpec) -> Self {
        Self::with_config(spec, CheckerConfig::for_spec(spec))
    }
    /// Checker with explicit tolerances.
    pub fn with_config(spec: &'static MessageSpec, cfg: CheckerConfig) -> Self {
        Self {
            spec,
            cfg,
            last_counter: None,
            last_good_us: None,
            consecutive_counter_errors: 0,
            invalid: false,
            recover_count: 0,
            stats: CheckerStats::default(),
        }
    }
    /// The message spec.
    pub fn spec(&self) -> &'static MessageSpec {
        self.spec
    }
    /// The configuration.
    pub fn config(&self) -> CheckerConfig {
        self.cfg
    }
    /// Counters so far.
    pub fn stats(&self) -> CheckerStats {
        self.stats
    }
    /// Time since the last accepted frame (us); `None` if none yet.
    pub fn since_last_good_us(&self, now_us: u64) -> Option<u64> {
        self.last_good_us.map(|t| now_us.saturating_sub(t))
    }
    /// Stream status at `now_us` (accounts for the timeout).
    pub fn status(&self, now_us: u64) -> MessageStatus {
        match self.since_last_good_us(now_us) {
            None => MessageStatus::NoData,
            Some(dt) if self.cfg.timeout_us > 0 && dt > self.cfg.timeout_us => {
                MessageStatus::TimedOut
            }
            Some(_) if self.invalid => MessageStatus::Invalid,
            Some(_) => MessageStatus::Valid,
        }
    }
    /// Forget the counter history (the next frame resynchronises like the first).
    pub fn reset(&mut self) {
        let stats = self.stats;
        *self = Self::with_config(self.spec, self.cfg);
        self.stats = stats;
    }

    /// Classify one frame's payload received at `now_us`. Never panics, whatever `data` is.
    pub fn check(&mut self, data: &[u8], now_us: u64) -> CheckResult {
        let spec = self.spec;
        let dlc = usize::from(spec.dlc);
        let reject = |s: &mut Self, verdict: Verdict, counter: Option<u8>| {
            s.stats.rejected += 1;
            CheckResult {
                verdict,
                status: s.status(now_us),
                accepted: false,
                counter,
            }
        };
        if data.len() != dlc {
            self.stats.wrong_length += 1;
            let got = u8::try_from(data.len()).unwrap_or(u8::MAX);
            return reject(
                self,
                Verdict::WrongLength {
                    expected: spec.dlc,
                    got,
                },
                None,
            );
        }
        if spec.has_crc() {
            let got = spec.crc_byte().and_then(|b| data.get(b)).copied();
            if got.is_none() || got != spec_crc(spec, data) {
                self.stats.crc_errors += 1;
                return reject(self, Verdict::CrcError, None);
            }
        }
        let mask = spec.counter_mask();
        let counter = spec
            .counter_signal
            .and_then(|i| spec.signals.get(i))
            .and_then(|s| (s.get_raw)(data))
            .map(|c| (c as u8) & mask);
        // Range check before any state changes: a bad frame is rejected whole.
        for s in spec.signals.iter().filter(|s| s.needs_range_check) {
            match (s.get_raw)(data) {
                Some(raw) if raw >= s.raw_min && raw <= s.raw_max => {}
                _ => {
                    self.stats.out_of_range += 1;
                    return reject(self, Verdict::OutOfRange { signal: s.name }, counter);
                }
            }
        }
        // Counter: the first frame, or the first new counter after a timeout, resynchronises.
        // A repeated counter never does: a sender stuck for longer than the timeout stays
        // rejected (resynchronising on it would accept its frames as fresh).
        let timed_out = self.status(now_us) == MessageStatus::TimedOut;
        let seq = match (counter, self.last_counter) {
            (Some(c), Some(last)) => {
                let by = c.wrapping_sub(last) & mask;
                if by == 0 {
                    Verdict::Repeated
                } else if !timed_out && by > spec.max_delta_counter.max(1) {
                    Verdict::CounterJump { by }
                } else {
                    Verdict::Ok
                }
            }
            _ => Verdict::Ok,
        };
        match seq {
            Verdict::Repeated => {
                self.stats.repeated += 1;
                self.counter_error();
                reject(self, seq, counter)
            }
            Verdict::CounterJump { .. } => {
                self.stats.counter_jumps += 1;
                self.last_counter = counter; // resynchronise on the sender's sequence
                self.counter_error();
                reject(self, seq, counter)
            }
            _ => {
                self.last_counter = counter;
                self.consecutive_counter_errors = 0;
                if self.invalid {
                    self.recover_count = self.recover_count.saturating_add(1);
                    if self.recover_count >= self.cfg.ok_frames_to_recover {
                        self.invalid = false;
                    } else {
                        self.stats.rejected += 1;
                        return CheckResult {
                            verdict: Verdict::Ok,
                            status: MessageStatus::Invalid,
                            accepted: false,
                            counter,
                        };
                    }
                }
                self.last_good_us = Some(now_us);
                self.stats.accepted += 1;
                CheckResult {
                    verdict: Verdict::Ok,
                    status: self.status(now_us),
                    accepted: true,
                    counter,
                }
            }
        }
    }

    fn counter_error(&mut self) {
        self.consecutive_counter_errors = self.consecutive_counter_errors.saturating_add(1);
        if self.consecutive_counter_errors > self.cfg.max_counter_errors {
            self.invalid = true;
            self.recover_count = 0;
        }
    }
}

/// Sender side of one message: owns the alive counter.
#[derive(Debug, Clone)]
pub struct E2eSender {
    spec: &'static MessageSpec,
    counter: u8,
}

impl E2eSender {
    /// Sender starting at counter 0.
    pub fn new(spec: &'static MessageSpec) -> Self {
        Self { spec, counter: 0 }
    }
    /// The message spec.
    pub fn spec(&self) -> &'static MessageSpec {
        self.spec
    }
    /// Counter the next frame will carry.
    pub fn next_counter(&self) -> u8 {
        self.counter
    }
    /// Advance the counter without sending (e.g. after encoding with [`protect`]); it wraps at
    /// the counter signal's width.
    pub fn advance(&mut self) {
        self.counter = self.counter.wrapping_add(1) & self.spec.counter_mask();
    }
    /// Protect `payload` (counter + CRC) and advance the counter; returns the counter used,
    /// or `None` (counter not advanced) if `payload` has the wrong length.
    pub fn protect(&mut self, payload: &mut [u8]) -> Option<u8> {
        let c = self.counter;
        if protect(self.spec, payload, c) {
            self.advance();
            Some(c)
        } else {
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::{ActuatorCommand, EcuStatus, SprungSensors};
    use crate::views::{AppMessage, Command, EcuMode, SensorSample};

    #[test]
    fn crc_is_sae_j1850_with_check_value_0x4b() {
        assert_eq!(CRC8.checksum(b"123456789"), 0x4B);
        assert_eq!(crate::messages::E2E_CRC_ALGORITHM, crc::CRC_8_SAE_J1850);
    }

    #[test]
    fn crc_position_and_counter_width_come_from_the_spec() {
        for spec in crate::messages::ALL_SPECS {
            if let Some(i) = spec.counter_signal {
                let s = &spec.signals[i];
                assert_eq!(u32::from(spec.counter_mask()), (1u32 << s.size) - 1);
            }
            if spec.has_crc() {
                let b = spec.crc_byte().unwrap();
                let mut p = [0u8; 8];
                let p = &mut p[..usize::from(spec.dlc)];
                assert!(protect(spec, p, 1));
                assert_eq!(p[b], e2e_crc(spec.e2e_data_id, b, p));
                // Flipping the CRC byte's own bits changes only that byte: the CRC excludes it.
                p[b] ^= 0xFF;
                assert_eq!(
                    p[b] ^ 0xFF,
                    e2e_crc(spec.e2e_data_id, b, p),
                    "{}",
                    spec.name
                );
            }
        }
    }

    #[test]
    fn known_answer_frames() {
        // Bytes computed independently (bitwise CRC-8/SAE-J1850 and manual packing in Python).
        let s = SensorSample {
            position_m: 0.012346,
            accel_mps2: -1.5,
        };
        let f = s.encode_with_counter(3).unwrap();
        assert_eq!(f.raw_id(), 0x110);
        assert_eq!(
            embedded_can::Frame::data(&f),
            &[0xd4, 0xd3, 0x81, 0x01, 0x5a, 0xf1]
        );
        let c = Command {
            mode: EcuMode::Active,
            sensor_counter_echo: 3,
            v: -123.456,
        };
        let f = c.encode_with_counter(5).unwrap();
        assert_eq!(
            embedded_can::Frame::data(&f),
            &[0x53, 0x95, 0x01, 0x77, 0xf8]
        );
    }

    fn sensor_payload(counter: u8) -> [u8; 6] {
        let f = SensorSample {
            position_m: 0.01,
            accel_mps2: 0.5,
        }
        .encode_with_counter(counter)
        .unwrap();
        let mut p = [0u8; 6];
        p.copy_from_slice(embedded_can::Frame::data(&f));
        p
    }

    #[test]
    fn checker_classifies() {
        let mut ch = E2eChecker::new(SprungSensors::SPEC);
        assert_eq!(ch.status(0), MessageStatus::NoData);
        let r = ch.check(&sensor_payload(14), 1000);
        assert!(r.accepted && r.verdict == Verdict::Ok);
        // Wrap 14 -> 15 -> 0 -> 1 is in sequence.
        for (i, c) in [15u8, 0, 1].into_iter().enumerate() {
            let r = ch.check(&sensor_payload(c), 2000 + i as u64 * 1000);
            assert_eq!(r.verdict, Verdict::Ok, "counter {c}");
            assert!(r.accepted);
        }
        assert_eq!(
            ch.check(&sensor_payload(1), 5000).verdict,
            Verdict::Repeated
        );
        // Up to E2EMaxDeltaCounter = 5 (4 frames lost) is in sequence; 6 is a jump.
        assert_eq!(SprungSensors::SPEC.max_delta_counter, 5);
        assert_eq!(ch.check(&sensor_payload(6), 5500).verdict, Verdict::Ok);
        assert_eq!(
            ch.check(&sensor_payload(12), 6000).verdict,
            Verdict::CounterJump { by: 6 }
        );
        assert_eq!(
            ch.check(&sensor_payload(13), 7000).verdict,
            Verdict::Ok,
            "resynchronised after a jump"
        );
        let mut bad = sensor_payload(14);
        bad[3] ^= 0x10;
        assert_eq!(ch.check(&bad, 8000).verdict, Verdict::CrcError);
        assert_eq!(
            ch.check(&bad[..5], 8000).verdict,
            Verdict::WrongLength {
                expected: 6,
                got: 5
            }
        );
        assert_eq!(
            ch.check(&[0u8; 300], 8000).verdict,
            Verdict::WrongLength {
                expected: 6,
                got: 255
            }
        );
        assert_eq!(ch.check(&sensor_payload(14), 9000).verdict, Verdict::Ok);
        assert_eq!(ch.since_last_good_us(9500), Some(500));
        assert_eq!(ch.status(9000 + 5000), MessageStatus::Valid);
        assert_eq!(ch.status(9000 + 5001), MessageStatus::TimedOut);
        // After a timeout the counter resynchronises.
        let r = ch.check(&sensor_payload(12), 20_000);
        assert!(r.accepted, "{r:?}");
        assert_eq!(r.status, MessageStatus::Valid);
    }

    #[test]
    fn stuck_counter_is_never_accepted_even_after_a_timeout() {
        let mut ch = E2eChecker::new(SprungSensors::SPEC);
        assert!(ch.check(&sensor_payload(3), 0).accepted);
        // The sender's counter freezes at 3 for 30 ms (frames every 1 ms, 6x the timeout).
        for t_ms in 1..=30u64 {
            let r = ch.check(&sensor_payload(3), t_ms * 1000);
            assert_eq!(r.verdict, Verdict::Repeated, "at {t_ms} ms: {r:?}");
            assert!(!r.accepted, "stuck frame accepted at {t_ms} ms");
        }
        // The counter moves again: the first new counter after the timeout resynchronises and
        // the stream recovers after `ok_frames_to_recover` good frames.
        let got: Vec<bool> = (4..8u8)
            .map(|c| {
                ch.check(&sensor_payload(c), 31_000 + u64::from(c) * 1000)
                    .accepted
            })
            .collect();
        assert_eq!(got, [false, true, true, true]);
    }

    #[test]
    fn out_of_range_is_rejected_whole() {
        let mut m = SprungSensors::zeroed();
        m.set_sprung_position_raw_val(125_001); // beyond +0.25 m, fits 18 bits
        let mut p = *m.raw();
        protect(SprungSensors::SPEC, &mut p, 0);
        let mut ch = E2eChecker::new(SprungSensors::SPEC);
        let r = ch.check(&p, 0);
        assert_eq!(
            r.verdict,
            Verdict::OutOfRange {
                signal: "SprungPosition"
            }
        );
        assert!(!r.accepted);
        assert_eq!(ch.since_last_good_us(10), None);
        let mut a = ActuatorCommand::zeroed();
        a.set_ecu_mode_raw_val(7);
        let mut p = *a.raw();
        protect(ActuatorCommand::SPEC, &mut p, 0);
        let r = E2eChecker::new(ActuatorCommand::SPEC).check(&p, 0);
        assert_eq!(r.verdict, Verdict::OutOfRange { signal: "EcuMode" });
    }

    #[test]
    fn tolerated_counter_errors_then_invalid_then_recovery() {
        let cfg = CheckerConfig {
            max_counter_errors: 2,
            ok_frames_to_recover: 2,
            timeout_us: 0,
        };
        let mut ch = E2eChecker::with_config(SprungSensors::SPEC, cfg);
        assert!(ch.check(&sensor_payload(0), 0).accepted);
        // Two repeats tolerated: still Valid.
        assert_eq!(ch.check(&sensor_payload(0), 1).status, MessageStatus::Valid);
        assert_eq!(ch.check(&sensor_payload(0), 2).status, MessageStatus::Valid);
        // The third consecutive counter error makes it Invalid.
        let r = ch.check(&sensor_payload(0), 3);
        assert_eq!(
            (r.verdict, r.status),
            (Verdict::Repeated, MessageStatus::Invalid)
        );
        // First in-sequence frame: verdict Ok but not accepted while recovering.
        let r = ch.check(&sensor_payload(1), 4);
        assert_eq!(
            (r.verdict, r.status, r.accepted),
            (Verdict::Ok, MessageStatus::Invalid, false)
        );
        let r = ch.check(&sensor_payload(2), 5);
        assert_eq!(
            (r.verdict, r.status, r.accepted),
            (Verdict::Ok, MessageStatus::Valid, true)
        );
        // An error followed by a good frame resets the consecutive count.
        assert!(!ch.check(&sensor_payload(2), 6).accepted);
        assert!(ch.check(&sensor_payload(3), 7).accepted);
        let s = ch.stats();
        assert_eq!((s.accepted, s.repeated), (3, 4));
    }

    #[test]
    fn status_messages_have_counter_but_no_crc() {
        assert!(!EcuStatus::SPEC.has_crc());
        assert!(EcuStatus::SPEC.counter_signal.is_some());
        let mut ch = E2eChecker::new(EcuStatus::SPEC);
        let mk = |c: u8| {
            let mut m = EcuStatus::zeroed();
            m.set_alive_counter_raw_val(c);
            *m.raw()
        };
        assert!(ch.check(&mk(15), 0).accepted);
        assert!(ch.check(&mk(0), 10_000).accepted);
        assert_eq!(ch.check(&mk(0), 20_000).verdict, Verdict::Repeated);
    }

    #[test]
    fn sender_counts_and_wraps() {
        let mut s = E2eSender::new(SprungSensors::SPEC);
        let mut p = [0u8; 6];
        let got: Vec<u8> = (0..18).map(|_| s.protect(&mut p).unwrap()).collect();
        assert_eq!(&got[..3], &[0, 1, 2]);
        assert_eq!(&got[15..], &[15, 0, 1]);
        assert_eq!(s.protect(&mut [0u8; 5]), None);
    }
}
