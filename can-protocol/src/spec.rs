//! Protocol parameters as data: the per-message and per-signal tables generated from the DBC
//! (`messages::ALL_SPECS`, `messages::<Msg>::SPEC`), and the f64 <-> raw conversion they use.

use thiserror::Error;

/// Error setting a signal from a physical value.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum SignalError {
    /// The value was NaN or infinite.
    #[error("signal {signal}: value {value} is not finite")]
    NonFinite {
        /// DBC signal name.
        signal: &'static str,
        /// The offending value.
        value: f64,
    },
    /// The value, rounded to the nearest step, lies outside the DBC range.
    #[error("signal {signal}: value {value} is outside the DBC range")]
    OutOfRange {
        /// DBC signal name.
        signal: &'static str,
        /// The offending value.
        value: f64,
    },
}

/// One signal of a message, from the DBC.
#[derive(Debug, Clone, Copy)]
pub struct SignalSpec {
    /// DBC signal name.
    pub name: &'static str,
    /// Unit string.
    pub unit: &'static str,
    /// DBC comment (CM_ SG_).
    pub comment: &'static str,
    /// Start bit (Intel byte order).
    pub start_bit: u64,
    /// Length in bits.
    pub size: u64,
    /// Two's-complement signed raw value.
    pub signed: bool,
    /// Scale: physical = raw * factor + offset.
    pub factor: f64,
    /// Offset: physical = raw * factor + offset.
    pub offset: f64,
    /// DBC physical minimum.
    pub min: f64,
    /// DBC physical maximum.
    pub max: f64,
    /// Smallest raw value inside the DBC range.
    pub raw_min: i64,
    /// Largest raw value inside the DBC range.
    pub raw_max: i64,
    /// Whether the DBC range is narrower than what the bits can hold (else no check is needed).
    pub needs_range_check: bool,
    /// VAL_ table (raw value, label); empty if none.
    pub values: &'static [(i64, &'static str)],
    /// Raw value read through the dbc-codegen getter; `None` if `data` has the wrong length.
    pub get_raw: fn(&[u8]) -> Option<i64>,
    /// Raw value written through the dbc-codegen setter; `false` if `data` has the wrong length.
    pub set_raw: fn(&mut [u8], i64) -> bool,
}

impl SignalSpec {
    /// Physical value of a raw value.
    pub fn to_phys(&self, raw: i64) -> f64 {
        raw as f64 * self.factor + self.offset
    }
    /// Raw value of a physical value, rounded to nearest; errors if non-finite or out of range.
    pub fn to_raw(&self, value: f64) -> Result<i64, SignalError> {
        phys_to_raw(
            self.name,
            value,
            self.factor,
            self.offset,
            self.raw_min,
            self.raw_max,
        )
    }
    /// Whether the signal's scaling is the identity (an integer signal).
    pub fn is_integer(&self) -> bool {
        self.factor == 1.0 && self.offset == 0.0
    }
    /// Label of a raw value from the VAL_ table.
    pub fn label(&self, raw: i64) -> Option<&'static str> {
        self.values.iter().find(|(v, _)| *v == raw).map(|(_, l)| *l)
    }
}

/// One message of the DBC with its E2E parameters (from BA_ attributes).
#[derive(Debug, Clone, Copy)]
pub struct MessageSpec {
    /// DBC message name.
    pub name: &'static str,
    /// CAN identifier (11-bit unless `extended`).
    pub id: u32,
    /// 29-bit identifier.
    pub extended: bool,
    /// Data length in bytes.
    pub dlc: u8,
    /// Transmitting node (BO_ line).
    pub transmitter: &'static str,
    /// Nominal period, `GenMsgCycleTime` (ms).
    pub cycle_time_ms: u32,
    /// `E2EDataId`; 0 = no CRC (alive counter only).
    pub e2e_data_id: u16,
    /// `E2ETimeoutMs`; 0 = no timeout supervision.
    pub timeout_ms: u32,
    /// `E2EMaxDeltaCounter`: largest counter increment that is still in sequence.
    pub max_delta_counter: u8,
    /// `E2EMaxCounterErrors`: consecutive counter errors the receiver tolerates (each rejected).
    pub max_counter_errors: u8,
    /// `E2EOkFramesToRecover`: consecutive in-sequence frames that end the `Invalid` state.
    pub ok_frames_to_recover: u8,
    /// Index in `signals` of the alive counter named by `E2ECounterSignal` (unsigned Intel,
    /// 1..=8 bits; build.rs checks).
    pub counter_signal: Option<usize>,
    /// Index in `signals` of the CRC named by `E2ECrcSignal` (one whole byte; build.rs checks).
    pub crc_signal: Option<usize>,
    /// Signals in DBC order.
    pub signals: &'static [SignalSpec],
}

impl MessageSpec {
    /// Whether frames carry a CRC (E2EDataId != 0; build.rs checks that `crc_signal` is then set).
    pub fn has_crc(&self) -> bool {
        self.e2e_data_id != 0
    }
    /// Payload byte holding the CRC (its signal's start bit / 8), if the message has one.
    pub fn crc_byte(&self) -> Option<usize> {
        let s = self.signals.get(self.crc_signal?)?;
        usize::try_from(s.start_bit / 8).ok()
    }
    /// Mask of the alive counter's bits (`2^size - 1`; the counter wraps at `mask + 1`), 0 if
    /// the message has no counter.
    pub fn counter_mask(&self) -> u8 {
        match self.counter_signal.and_then(|i| self.signals.get(i)) {
            Some(s) if s.size < 8 => (1u8 << s.size) - 1,
            Some(_) => u8::MAX,
            None => 0,
        }
    }
    /// The alive counter of `payload` (`None`: no counter, or the wrong length).
    pub fn counter(&self, payload: &[u8]) -> Option<u8> {
        let s = self.signals.get(self.counter_signal?)?;
        u8::try_from((s.get_raw)(payload)?).ok()
    }
    /// The identifier as an `embedded_can::Id`.
    pub fn can_id(&self) -> embedded_can::Id {
        crate::frame::make_id(self.id, self.extended)
            .unwrap_or(embedded_can::Id::Standard(embedded_can::StandardId::ZERO))
    }
    /// Signal by DBC name.
    pub fn signal(&self, name: &str) -> Option<&'static SignalSpec> {
        self.signals.iter().find(|s| s.name == name)
    }
    /// Nominal period, `GenMsgCycleTime`, in microseconds.
    pub const fn cycle_time_us(&self) -> u64 {
        self.cycle_time_ms as u64 * 1000
    }
    /// `E2ETimeoutMs` in microseconds; 0 = no timeout supervision.
    pub const fn timeout_us(&self) -> u64 {
        self.timeout_ms as u64 * 1000
    }
}

/// Message spec by identifier.
pub fn spec_by_id(id: embedded_can::Id) -> Option<&'static MessageSpec> {
    let (raw, ext) = crate::frame::id_parts(id);
    crate::messages::ALL_SPECS
        .iter()
        .copied()
        .find(|s| s.id == raw && s.extended == ext)
}

/// Message spec by DBC name.
pub fn spec_by_name(name: &str) -> Option<&'static MessageSpec> {
    crate::messages::ALL_SPECS
        .iter()
        .copied()
        .find(|s| s.name == name)
}

/// Round-to-nearest physical -> raw conversion with a range check (used by generated setters).
#[inline]
pub fn phys_to_raw(
    signal: &'static str,
    value: f64,
    factor: f64,
    offset: f64,
    raw_min: i64,
    raw_max: i64,
) -> Result<i64, SignalError> {
    if !value.is_finite() {
        return Err(SignalError::NonFinite { signal, value });
    }
    let raw = libm::round((value - offset) / factor); // f64::round needs std
    if raw < raw_min as f64 || raw > raw_max as f64 {
        return Err(SignalError::OutOfRange { signal, value });
    }
    Ok(raw as i64)
}

/// Like [`phys_to_raw`] but clamps to the range; returns (raw, clamped).
#[inline]
pub fn phys_to_raw_saturating(
    signal: &'static str,
    value: f64,
    factor: f64,
    offset: f64,
    raw_min: i64,
    raw_max: i64,
) -> Result<(i64, bool), SignalError> {
    if !value.is_finite() {
        return Err(SignalError::NonFinite { signal, value });
    }
    let raw = libm::round((value - offset) / factor); // f64::round needs std
    if raw < raw_min as f64 {
        Ok((raw_min, true))
    } else if raw > raw_max as f64 {
        Ok((raw_max, true))
    } else {
        Ok((raw as i64, false))
    }
}
