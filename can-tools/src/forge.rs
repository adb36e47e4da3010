//! The pure part of `canproto forge`, a second-sender attack on an E2E-protected message:
//! a forged frame built from a genuine one (same layout, chosen signals replaced, alive
//! counter = genuine + 1, CRC recomputed), or from a template with the forger's own counter.
//! Layout, data id, CRC and counter all come from the message's [`MessageSpec`] (the DBC).

use can_protocol::e2e::protect;
use can_protocol::frame::CanFrame;
use can_protocol::spec::{spec_by_name, MessageSpec, SignalError};
use thiserror::Error;

/// Why a forge plan or a forged frame could not be made.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ForgeError {
    /// The message is not in the DBC.
    #[error("unknown message {0:?}")]
    UnknownMessage(String),
    /// The message has no alive counter to continue.
    #[error("message {0} has no alive counter (E2ECounterSignal): nothing to forge against")]
    NoCounter(&'static str),
    /// A `--set` is not of the form `Signal=value`.
    #[error("{0:?}: expected Signal=value")]
    BadAssignment(String),
    /// A `--set` names no signal of the message.
    #[error("message {message} has no signal {signal:?}")]
    UnknownSignal {
        /// Message name.
        message: &'static str,
        /// Signal name given.
        signal: String,
    },
    /// A `--set` names the CRC or the alive counter (the forger computes those).
    #[error("signal {0} is the E2E CRC or counter: it is computed, not set")]
    ProtectedSignal(&'static str),
    /// A `--set` value is not a number, or outside the DBC range.
    #[error("{0}")]
    BadValue(String),
    /// The genuine (template) frame does not have the message's DLC.
    #[error("template of {len} bytes, the DBC says {dlc}")]
    WrongLength {
        /// Bytes received.
        len: usize,
        /// DLC from the DBC.
        dlc: u8,
    },
}

impl From<SignalError> for ForgeError {
    fn from(e: SignalError) -> Self {
        ForgeError::BadValue(e.to_string())
    }
}

/// What to forge: the message and the signals to overwrite (raw values, checked against the
/// DBC range when the plan is made).
#[derive(Debug, Clone)]
pub struct ForgePlan {
    spec: &'static MessageSpec,
    sets: Vec<(usize, i64)>,
}

impl ForgePlan {
    /// A plan for `message` with `Signal=value` assignments (physical values).
    pub fn new(message: &str, sets: &[String]) -> Result<Self, ForgeError> {
        let spec =
            spec_by_name(message).ok_or_else(|| ForgeError::UnknownMessage(message.into()))?;
        if spec.counter_signal.is_none() {
            return Err(ForgeError::NoCounter(spec.name));
        }
        let mut out = Vec::with_capacity(sets.len());
        for a in sets {
            let (name, value) = a
                .split_once('=')
                .ok_or_else(|| ForgeError::BadAssignment(a.clone()))?;
            let (name, value) = (name.trim(), value.trim());
            let i = spec
                .signals
                .iter()
                .position(|s| s.name == name)
                .ok_or_else(|| ForgeError::UnknownSignal {
                    message: spec.name,
                    signal: name.into(),
                })?;
            if Some(i) == spec.crc_signal || Some(i) == spec.counter_signal {
                return Err(ForgeError::ProtectedSignal(spec.signals[i].name));
            }
            let s = &spec.signals[i];
            let raw = match value.parse::<f64>() {
                Ok(x) => s.to_raw(x)?,
                Err(_) => s
                    .values
                    .iter()
                    .find(|(_, l)| *l == value)
                    .map(|(v, _)| *v)
                    .ok_or_else(|| {
                        ForgeError::BadValue(format!("{name}={value}: not a number or VAL_ label"))
                    })?,
            };
            out.retain(|(j, _)| *j != i); // the last assignment of a signal wins
            out.push((i, raw));
        }
        Ok(Self { spec, sets: out })
    }

    /// The message.
    pub fn spec(&self) -> &'static MessageSpec {
        self.spec
    }

    /// The alive counter of a frame of this message (`None` if it cannot be read).
    pub fn counter_of(&self, data: &[u8]) -> Option<u8> {
        if data.len() != usize::from(self.spec.dlc) {
            return None;
        }
        self.spec.counter(data)
    }

    /// The forged answer to a genuine frame: its signals, the plan's overwritten, counter + 1
    /// (wrapping at the counter's width), CRC recomputed.
    pub fn answer(&self, genuine: &[u8]) -> Result<CanFrame, ForgeError> {
        let c = self.counter_of(genuine).ok_or(ForgeError::WrongLength {
            len: genuine.len(),
            dlc: self.spec.dlc,
        })?;
        self.with_counter(genuine, c.wrapping_add(1))
    }

    /// A forged frame from `template` (signals copied, the plan's overwritten) with `counter`.
    pub fn with_counter(&self, template: &[u8], counter: u8) -> Result<CanFrame, ForgeError> {
        let wrong = || ForgeError::WrongLength {
            len: template.len(),
            dlc: self.spec.dlc,
        };
        if template.len() != usize::from(self.spec.dlc) {
            return Err(wrong());
        }
        let mut f = CanFrame::zeroed(self.spec.can_id(), self.spec.dlc);
        let data = f.data_mut();
        data.copy_from_slice(template);
        for &(i, raw) in &self.sets {
            let ok = self
                .spec
                .signals
                .get(i)
                .is_some_and(|s| (s.set_raw)(data, raw));
            if !ok {
                return Err(wrong());
            }
        }
        if !protect(self.spec, data, counter) {
            return Err(wrong());
        }
        Ok(f)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use can_protocol::messages::SprungSensors;
    use can_protocol::{AppMessage, Receiver, Sender, SensorSample, Verdict};
    use embedded_can::Frame as _;

    fn genuine(n: usize) -> Vec<CanFrame> {
        let mut tx = Sender::<SensorSample>::new();
        (0..n)
            .map(|k| {
                tx.encode(&SensorSample {
                    position_m: -0.01 + 1e-4 * k as f64,
                    accel_mps2: 0.5,
                })
                .unwrap()
            })
            .collect()
    }

    fn plan() -> ForgePlan {
        ForgePlan::new(SprungSensors::SPEC.name, &["SprungPosition=0.02".into()]).unwrap()
    }

    #[test]
    fn forged_answer_is_accepted_after_the_genuine_frame_and_the_next_genuine_is_rejected() {
        let p = plan();
        let cycle = SensorSample::SPEC.cycle_time_us();
        let mut rx = Receiver::<SensorSample>::new();
        let g = genuine(40);
        let mut forged_accepted = 0;
        for (k, f) in g.iter().enumerate() {
            let t = k as u64 * cycle;
            let r = rx.receive(f.data(), t);
            if k > 0 {
                // the genuine frame repeats the forger's counter
                assert_eq!(r.check.verdict, Verdict::Repeated, "genuine frame {k}");
            }
            let forged = p.answer(f.data()).unwrap();
            assert_eq!(forged.id(), SensorSample::SPEC.can_id());
            let r = rx.receive(forged.data(), t + 100);
            if r.check.accepted {
                forged_accepted += 1;
                let v = r.value.unwrap();
                assert!((v.position_m - 0.02).abs() < 1e-9, "{v:?}");
                assert!(
                    (v.accel_mps2 - 0.5).abs() < 1e-9,
                    "unset signals are copied: {v:?}"
                );
            }
        }
        assert_eq!(forged_accepted, g.len(), "every forged frame is accepted");
    }

    #[test]
    fn forged_counter_wraps_at_the_counter_width() {
        let p = plan();
        let mask = SensorSample::SPEC.counter_mask();
        let g = genuine(usize::from(mask) + 1);
        let last = g.last().unwrap();
        assert_eq!(p.counter_of(last.data()), Some(mask));
        assert_eq!(p.counter_of(p.answer(last.data()).unwrap().data()), Some(0));
    }

    #[test]
    fn own_sequence_frames_are_in_sequence_for_a_fresh_receiver() {
        let p = plan();
        let g = genuine(1);
        let mut rx = Receiver::<SensorSample>::new();
        for c in 0..40u8 {
            let f = p.with_counter(g[0].data(), c).unwrap();
            let r = rx.receive(f.data(), u64::from(c) * SensorSample::SPEC.cycle_time_us());
            assert!(r.check.accepted, "counter {c}: {:?}", r.check);
        }
    }

    #[test]
    fn bad_plans_and_templates_are_errors() {
        let name = SprungSensors::SPEC.name;
        let e = |s: &str| ForgePlan::new(name, &[s.into()]).unwrap_err();
        assert!(matches!(e("SprungPosition"), ForgeError::BadAssignment(_)));
        assert!(matches!(e("Nope=1"), ForgeError::UnknownSignal { .. }));
        assert!(matches!(e("Crc=1"), ForgeError::ProtectedSignal(_)));
        assert!(matches!(
            e("AliveCounter=1"),
            ForgeError::ProtectedSignal(_)
        ));
        assert!(matches!(e("SprungPosition=1.0"), ForgeError::BadValue(_)));
        assert!(matches!(e("SprungPosition=x"), ForgeError::BadValue(_)));
        assert!(matches!(e("SprungPosition=NaN"), ForgeError::BadValue(_)));
        assert!(matches!(
            ForgePlan::new("Nope", &[]),
            Err(ForgeError::UnknownMessage(_))
        ));
        let p = plan();
        for len in [0usize, 5, 8] {
            let d = vec![0u8; len];
            if len != usize::from(SensorSample::SPEC.dlc) {
                assert!(matches!(p.answer(&d), Err(ForgeError::WrongLength { .. })));
            }
        }
    }
}
