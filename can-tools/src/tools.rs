//! Table-driven decoding/encoding of any DBC message and the bus-load figure, used by the
//! `canproto` binary (and usable by tests and tools). Everything is driven by
//! [`can_protocol::messages::ALL_SPECS`]; nothing here knows a particular message.

use crate::candump::LogEntry;
use can_protocol::e2e::{protect, CheckResult, E2eChecker};
use can_protocol::frame::CanFrame;
use can_protocol::spec::{spec_by_id, spec_by_name, MessageSpec, SignalSpec};
use embedded_can::Frame as _;
use serde_json::{json, Map, Value};
use std::collections::HashMap;
use thiserror::Error;

/// One decoded signal.
#[derive(Debug, Clone, Copy)]
pub struct SignalValue {
    /// The signal.
    pub spec: &'static SignalSpec,
    /// Raw value.
    pub raw: i64,
    /// Physical value, rounded to the signal's resolution (decimal digits of its factor).
    pub phys: f64,
}

/// Decimal digits needed to print a multiple of `factor` exactly.
fn decimals(factor: f64) -> usize {
    let mut d = 0;
    while d < 15 {
        let scaled = factor * 10f64.powi(d as i32);
        if (scaled - scaled.round()).abs() < 1e-9 * scaled.abs().max(1.0) {
            break;
        }
        d += 1;
    }
    d
}

/// Physical value of `raw`, rounded to the signal's resolution so it prints cleanly.
pub fn phys_value(s: &SignalSpec, raw: i64) -> f64 {
    let v = s.to_phys(raw);
    let d = decimals(s.factor).max(decimals(s.offset));
    format!("{v:.d$}").parse().unwrap_or(v)
}

/// Every signal of a payload; `None` if its length is not the message's DLC.
pub fn decode_signals(spec: &'static MessageSpec, data: &[u8]) -> Option<Vec<SignalValue>> {
    spec.signals
        .iter()
        .map(|s| {
            let raw = (s.get_raw)(data)?;
            Some(SignalValue {
                spec: s,
                raw,
                phys: phys_value(s, raw),
            })
        })
        .collect()
}

/// JSON number for a signal: an integer for unscaled signals, a float otherwise.
pub fn signal_json(v: &SignalValue) -> Value {
    if v.spec.is_integer() {
        json!(v.raw)
    } else {
        json!(v.phys)
    }
}

/// Decodes a candump log frame by frame, judging E2E per (channel, message) in order.
#[derive(Default)]
pub struct LogDecoder {
    checkers: HashMap<(String, u32, bool), E2eChecker>,
}

/// One decoded log entry.
#[derive(Debug, Clone)]
pub struct DecodedEntry {
    /// The message, if the id is in the DBC.
    pub message: Option<&'static MessageSpec>,
    /// Signals (empty if unknown id or wrong length).
    pub signals: Vec<SignalValue>,
    /// `ok`, a [`can_protocol::Verdict::kind`], or `unknown_id` for ids not in the DBC.
    pub e2e: &'static str,
    /// The checker's result (`None` for ids not in the DBC).
    pub check: Option<CheckResult>,
}

impl LogDecoder {
    /// A decoder with no history.
    pub fn new() -> Self {
        Self::default()
    }
    /// Decode one entry.
    pub fn decode(&mut self, e: &LogEntry) -> DecodedEntry {
        let Some(spec) = spec_by_id(e.frame.id()) else {
            return DecodedEntry {
                message: None,
                signals: Vec::new(),
                e2e: "unknown_id",
                check: None,
            };
        };
        let ch = self
            .checkers
            .entry((e.channel.clone(), spec.id, spec.extended))
            .or_insert_with(|| E2eChecker::new(spec));
        let check = ch.check(e.frame.data(), e.timestamp_us);
        let signals = decode_signals(spec, e.frame.data()).unwrap_or_default();
        DecodedEntry {
            message: Some(spec),
            signals,
            e2e: check.verdict.kind(),
            check: Some(check),
        }
    }
    /// The JSON object `canproto decode --json` prints for one entry.
    pub fn decode_json(&mut self, e: &LogEntry) -> Value {
        let d = self.decode(e);
        let mut signals = Map::new();
        let mut labels = Map::new();
        for v in &d.signals {
            signals.insert(v.spec.name.to_string(), signal_json(v));
            if let Some(l) = v.spec.label(v.raw) {
                labels.insert(v.spec.name.to_string(), json!(l));
            }
        }
        let mut o = Map::new();
        o.insert("timestamp".into(), json!(e.timestamp_s()));
        o.insert("channel".into(), json!(e.channel));
        o.insert("id".into(), json!(e.frame.raw_id()));
        o.insert(
            "message".into(),
            d.message.map_or(Value::Null, |m| json!(m.name)),
        );
        o.insert("signals".into(), Value::Object(signals));
        o.insert("labels".into(), Value::Object(labels));
        o.insert("e2e".into(), json!(d.e2e));
        o.insert(
            "accepted".into(),
            json!(d.check.is_some_and(|c| c.accepted)),
        );
        o.insert(
            "status".into(),
            d.check.map_or(Value::Null, |c| json!(c.status.kind())),
        );
        Value::Object(o)
    }
}

/// Error encoding a JSON line.
#[derive(Debug, Error, PartialEq)]
pub enum EncodeError {
    /// Not JSON or not the expected shape.
    #[error("{0}")]
    Format(String),
    /// `message` is not in the DBC.
    #[error("unknown message {0:?}")]
    UnknownMessage(String),
    /// A signal named in the input is not in the message.
    #[error("message {message} has no signal {signal:?}")]
    UnknownSignal {
        /// Message name.
        message: &'static str,
        /// Signal name given.
        signal: String,
    },
    /// A signal of the message is missing from the input.
    #[error("message {message}: signal {signal} missing")]
    MissingSignal {
        /// Message name.
        message: &'static str,
        /// Signal name.
        signal: &'static str,
    },
    /// A value is not a number (or a VAL_ label) or lies outside the DBC range.
    #[error("message {message}: {detail}")]
    BadValue {
        /// Message name.
        message: &'static str,
        /// What is wrong.
        detail: String,
    },
}

/// One JSON line of `canproto encode`, parsed.
#[derive(Debug, Clone)]
pub struct EncodeRequest {
    /// The message.
    pub spec: &'static MessageSpec,
    /// Raw value per signal (index into `spec.signals`), `None` where the input left it out.
    pub raw: Vec<Option<i64>>,
    /// Timestamp (s), if given.
    pub timestamp: Option<f64>,
    /// Channel, if given.
    pub channel: Option<String>,
}

/// Parse `{"message": "<name>", "signals": {...}, "timestamp"?: s, "channel"?: "..."}`.
/// Physical values are rounded to the nearest raw step; a VAL_ label string is accepted for
/// enumerations.
pub fn parse_encode_line(line: &str) -> Result<EncodeRequest, EncodeError> {
    let v: Value = serde_json::from_str(line)
        .map_err(|e| EncodeError::Format(format!("invalid JSON: {e}")))?;
    let o = v
        .as_object()
        .ok_or_else(|| EncodeError::Format("expected a JSON object".into()))?;
    let name = o
        .get("message")
        .and_then(Value::as_str)
        .ok_or_else(|| EncodeError::Format("missing string field \"message\"".into()))?;
    let spec = spec_by_name(name).ok_or_else(|| EncodeError::UnknownMessage(name.into()))?;
    let sigs = o
        .get("signals")
        .and_then(Value::as_object)
        .ok_or_else(|| EncodeError::Format("missing object field \"signals\"".into()))?;
    let mut raw = vec![None; spec.signals.len()];
    for (k, val) in sigs {
        let i = spec
            .signals
            .iter()
            .position(|s| s.name == k)
            .ok_or_else(|| EncodeError::UnknownSignal {
                message: spec.name,
                signal: k.clone(),
            })?;
        let s = &spec.signals[i];
        let bad = |detail: String| EncodeError::BadValue {
            message: spec.name,
            detail,
        };
        let r = match val {
            Value::Number(n) => {
                let x = n
                    .as_f64()
                    .ok_or_else(|| bad(format!("signal {k}: {n} is not representable")))?;
                s.to_raw(x).map_err(|e| bad(e.to_string()))?
            }
            Value::String(label) => s
                .values
                .iter()
                .find(|(_, l)| l == label)
                .map(|(v, _)| *v)
                .ok_or_else(|| bad(format!("signal {k}: {label:?} is not a VAL_ label")))?,
            Value::Bool(b) => i64::from(*b),
            other => return Err(bad(format!("signal {k}: {other} is not a number"))),
        };
        raw[i] = Some(r);
    }
    let timestamp = match o.get("timestamp") {
        None | Some(Value::Null) => None,
        Some(t) => Some(
            t.as_f64()
                .filter(|t| t.is_finite() && *t >= 0.0)
                .ok_or_else(|| {
                    EncodeError::Format("\"timestamp\" must be a non-negative number".into())
                })?,
        ),
    };
    let channel = match o.get("channel") {
        None | Some(Value::Null) => None,
        Some(c) => Some(
            c.as_str()
                .ok_or_else(|| EncodeError::Format("\"channel\" must be a string".into()))?
                .to_string(),
        ),
    };
    Ok(EncodeRequest {
        spec,
        raw,
        timestamp,
        channel,
    })
}

impl EncodeRequest {
    /// Build the frame. Without `protect` every signal must be given (counter and CRC
    /// included) and is written as given. With `protect` the CRC is computed and the alive
    /// counter is taken from the input or, if absent, `next_counter`.
    pub fn to_frame(&self, protect_with: Option<u8>) -> Result<CanFrame, EncodeError> {
        let spec = self.spec;
        let mut frame = CanFrame::zeroed(spec.can_id(), spec.dlc);
        let data = frame.data_mut();
        for (i, s) in spec.signals.iter().enumerate() {
            let auto = protect_with.is_some()
                && (Some(i) == spec.crc_signal || Some(i) == spec.counter_signal);
            match self.raw[i] {
                Some(r) => {
                    (s.set_raw)(data, r);
                }
                None if auto => {}
                None => {
                    return Err(EncodeError::MissingSignal {
                        message: spec.name,
                        signal: s.name,
                    })
                }
            }
        }
        if let Some(next) = protect_with {
            let counter = spec
                .counter_signal
                .and_then(|i| self.raw[i])
                .map_or(next, |c| c as u8);
            protect(spec, data, counter);
        }
        Ok(frame)
    }
}

pub use can_protocol::worst_case_frame_bits;

/// Bus load of one message.
#[derive(Debug, Clone, Copy)]
pub struct MessageLoad {
    /// The message.
    pub spec: &'static MessageSpec,
    /// Worst-case frame length (bits).
    pub bits: u32,
    /// Bits per second at the nominal cycle time.
    pub bits_per_s: f64,
}

/// Worst-case bus load at the nominal cycle times of the DBC.
#[derive(Debug, Clone)]
pub struct BusLoad {
    /// Per message (messages without a cycle time are left out).
    pub messages: Vec<MessageLoad>,
    /// Sum (bit/s).
    pub bits_per_s: f64,
    /// Bit rate used (bit/s).
    pub bitrate: f64,
    /// Load in percent of `bitrate`.
    pub percent: f64,
}

/// Compute the worst-case load of all cyclic messages of the DBC on a `bitrate` bus.
pub fn bus_load(bitrate: f64) -> BusLoad {
    let messages: Vec<MessageLoad> = can_protocol::messages::ALL_SPECS
        .iter()
        .filter(|s| s.cycle_time_ms > 0)
        .map(|&spec| {
            let bits = worst_case_frame_bits(u32::from(spec.dlc));
            MessageLoad {
                spec,
                bits,
                bits_per_s: f64::from(bits) * 1000.0 / f64::from(spec.cycle_time_ms),
            }
        })
        .collect();
    let bits_per_s: f64 = messages.iter().map(|m| m.bits_per_s).sum();
    BusLoad {
        messages,
        bits_per_s,
        bitrate,
        percent: 100.0 * bits_per_s / bitrate,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::candump::parse_line;

    #[test]
    fn bus_load_is_at_most_half_of_500k() {
        assert_eq!(worst_case_frame_bits(8), 135);
        assert_eq!(worst_case_frame_bits(0), 55);
        let l = bus_load(500_000.0);
        assert_eq!(l.messages.len(), can_protocol::messages::ALL_SPECS.len());
        println!("worst-case bus load {:.2} % of 500 kbit/s", l.percent);
        assert!(l.percent <= 50.0, "{}", l.percent);
        assert!(l.percent > 1.0);
    }

    #[test]
    fn decimals_of_factors() {
        assert_eq!(decimals(2e-6), 6);
        assert_eq!(decimals(0.002), 3);
        assert_eq!(decimals(1e-4), 4);
        assert_eq!(decimals(1.0), 0);
    }

    #[test]
    fn decode_and_encode_json_lines() {
        let mut d = LogDecoder::new();
        let e = parse_line("(1.000000) vcan0 110#D4D381015AF1", 1).unwrap();
        let j = d.decode_json(&e);
        assert_eq!(j["message"], "SprungSensors");
        assert_eq!(j["e2e"], "ok");
        assert_eq!(
            (&j["accepted"], &j["status"]),
            (&json!(true), &json!("valid"))
        );
        assert_eq!(j["signals"]["AliveCounter"], 3);
        assert_eq!(j["signals"]["SprungPosition"], 0.012346);
        assert_eq!(j["signals"]["SprungAccel"], -1.5);
        assert_eq!(j["signals"]["Crc"], 0xD4);
        // Same frame again on the same channel: repeated; on another channel: ok.
        let r = d.decode_json(&e);
        assert_eq!(
            (&r["e2e"], &r["accepted"]),
            (&json!("repeated"), &json!(false))
        );
        let e2 = LogEntry {
            channel: "vcan1".into(),
            ..e.clone()
        };
        assert_eq!(d.decode_json(&e2)["e2e"], "ok");
        let u = parse_line("(1.000000) vcan0 7FF#00", 1).unwrap();
        let u = d.decode_json(&u);
        assert_eq!((&u["message"], &u["status"]), (&Value::Null, &Value::Null));

        let r = parse_encode_line(r#"{"message": "SprungSensors", "signals": {"SprungPosition": 0.012346, "SprungAccel": -1.5}}"#).unwrap();
        assert!(matches!(
            r.to_frame(None),
            Err(EncodeError::MissingSignal { signal: "Crc", .. })
        ));
        assert_eq!(r.to_frame(Some(3)).unwrap().data(), e.frame.data());
        let r = parse_encode_line(r#"{"message": "ActuatorCommand", "signals": {"Crc": 1, "AliveCounter": 2, "EcuMode": "SAFE", "SensorCounterEcho": 4, "ControlInput": 0.0031}}"#).unwrap();
        let f = r.to_frame(None).unwrap();
        let m = can_protocol::messages::ActuatorCommand::try_from(f.data()).unwrap();
        assert_eq!(
            (
                m.crc_raw_val(),
                m.alive_counter_raw_val(),
                m.ecu_mode_raw_val(),
                m.control_input_raw_val()
            ),
            (1, 2, 3, 2)
        );
        assert!(matches!(
            parse_encode_line(r#"{"message": "Nope", "signals": {}}"#),
            Err(EncodeError::UnknownMessage(_))
        ));
        assert!(matches!(
            parse_encode_line(r#"{"message": "EcuStats", "signals": {"X": 1}}"#),
            Err(EncodeError::UnknownSignal { .. })
        ));
        assert!(matches!(
            parse_encode_line(r#"{"message": "EcuStats", "signals": {"TxDropped": 70000}}"#),
            Err(EncodeError::BadValue { .. })
        ));
    }
}

/// A frame schedule against absolute time, for load generation (`canproto flood`).
///
/// can-utils' `cangen` sleeps a fixed gap after each burst, so every late wake-up lowers its
/// rate for good (in the emulated VM, well below the asked load). This schedule
/// counts from the start instead: at each wake-up the frames due by then are sent (at most
/// `max_burst`, so a long stall does not turn into an unbounded burst), and the average rate
/// holds whenever the sender is not starved for longer than `max_burst` frames' worth.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FloodSchedule {
    /// Frames per second.
    pub rate_hz: f64,
    /// Frames in all.
    pub total: u64,
    /// Most frames sent in one wake-up.
    pub max_burst: u64,
}

impl FloodSchedule {
    /// A schedule for `load` (fraction of `bitrate`, e.g. 0.95) of `dlc`-byte standard frames
    /// for `duration_s`, or `None` if a value is not positive and finite.
    pub fn for_load(load: f64, bitrate: f64, dlc: u8, duration_s: f64) -> Option<Self> {
        let ok = |x: f64| x.is_finite() && x > 0.0;
        if !(ok(load) && ok(bitrate) && ok(duration_s)) || dlc > 8 {
            return None;
        }
        let rate_hz = load * bitrate / f64::from(worst_case_frame_bits(u32::from(dlc)));
        Some(Self {
            rate_hz,
            total: (rate_hz * duration_s).round() as u64,
            max_burst: (rate_hz * 0.005).ceil().max(1.0) as u64, // 5 ms worth
        })
    }

    /// Frames to send now, `elapsed_s` after the start with `sent` already sent.
    pub fn due(&self, elapsed_s: f64, sent: u64) -> u64 {
        let target = ((elapsed_s.max(0.0) * self.rate_hz).floor() as u64).min(self.total);
        target.saturating_sub(sent).min(self.max_burst)
    }

    /// Time [s] at which frame number `n` (0-based) is due.
    pub fn due_at_s(&self, n: u64) -> f64 {
        n as f64 / self.rate_hz
    }
}

#[cfg(test)]
mod flood_tests {
    use super::*;

    #[test]
    fn a_95_percent_load_of_8_byte_frames() {
        // 8-byte worst-case frame: 64 + 47 + 24 = 135 bits; 0.95 * 500 kbit/s / 135 = 3518.5/s
        let s = FloodSchedule::for_load(0.95, 500_000.0, 8, 1.0).unwrap();
        assert!((s.rate_hz - 3518.52).abs() < 0.01, "{}", s.rate_hz);
        assert_eq!(s.total, 3519);
        assert_eq!(s.max_burst, 18);
    }

    #[test]
    fn catches_up_after_a_late_wake_but_bounded() {
        let s = FloodSchedule {
            rate_hz: 1000.0,
            total: 1000,
            max_burst: 10,
        };
        assert_eq!(s.due(0.0, 0), 0);
        assert_eq!(s.due(0.0035, 0), 3);
        assert_eq!(s.due(0.0035, 3), 0);
        assert_eq!(s.due(0.5, 3), 10, "a 0.5 s stall is capped at one burst");
        assert_eq!(s.due(5.0, 995), 5, "never beyond the total");
        assert_eq!(s.due(5.0, 1000), 0);
        assert!((s.due_at_s(4) - 0.004).abs() < 1e-12);
    }

    #[test]
    fn bad_inputs_are_refused() {
        assert!(FloodSchedule::for_load(f64::NAN, 500e3, 8, 1.0).is_none());
        assert!(FloodSchedule::for_load(0.9, 0.0, 8, 1.0).is_none());
        assert!(FloodSchedule::for_load(0.9, 500e3, 9, 1.0).is_none());
        assert!(FloodSchedule::for_load(0.9, 500e3, 8, -1.0).is_none());
    }
}
