//! `dbc/calibration.toml`: parsed and validated once, at construction; the virtual address
//! of every measurement and characteristic is assigned here.

use can_protocol::MessageSpec;
use serde::Deserialize;

/// The shipped description, `dbc/calibration.toml`.
pub const SHIPPED: &str = include_str!("../../dbc/calibration.toml");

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
        /// The key, e.g. `measurement[3].name`.
        key: String,
        /// The offending value.
        value: String,
        /// What is allowed.
        allowed: String,
    },
}

impl DescriptionError {
    /// `key = value` of `origin` is not `allowed`.
    pub(crate) fn invalid(
        origin: &str,
        key: String,
        value: &dyn std::fmt::Display,
        allowed: &str,
    ) -> Self {
        Self::Invalid {
            origin: origin.to_string(),
            key,
            value: value.to_string(),
            allowed: allowed.to_string(),
        }
    }
}

/// `text` as the TOML schema `T` (`origin` names the file in the error).
pub(crate) fn parse_toml<T: serde::de::DeserializeOwned>(
    text: &str,
    origin: &str,
) -> Result<T, DescriptionError> {
    toml::from_str(text).map_err(|e| DescriptionError::Parse {
        origin: origin.to_string(),
        message: e.to_string().trim_end().to_string(),
    })
}

/// Scalar encodings (little endian, the slave's byte order).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ScalarType {
    /// IEEE 754 single.
    F32,
    /// Unsigned 8 bit.
    U8,
    /// Unsigned 16 bit.
    U16,
    /// Unsigned 32 bit.
    U32,
}

impl ScalarType {
    /// Size in bytes.
    pub const fn size(self) -> u32 {
        match self {
            Self::U8 => 1,
            Self::U16 => 2,
            Self::F32 | Self::U32 => 4,
        }
    }
    /// `value` encoded (integers rounded and clamped to the type's range).
    pub fn encode(self, value: f64, out: &mut [u8]) {
        match self {
            Self::F32 => out[..4].copy_from_slice(&(value as f32).to_le_bytes()),
            Self::U8 => out[0] = value.round().clamp(0.0, 255.0) as u8,
            Self::U16 => {
                out[..2].copy_from_slice(&(value.round().clamp(0.0, 65535.0) as u16).to_le_bytes())
            }
            Self::U32 => out[..4]
                .copy_from_slice(&(value.round().clamp(0.0, 4_294_967_295.0) as u32).to_le_bytes()),
        }
    }
    /// The A2L data type name.
    pub const fn a2l(self) -> &'static str {
        match self {
            Self::F32 => "FLOAT32_IEEE",
            Self::U8 => "UBYTE",
            Self::U16 => "UWORD",
            Self::U32 => "ULONG",
        }
    }
}

/// When a characteristic may change.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WritableWhile {
    /// In any supervisor state.
    Active,
    /// Only while the supervisor is SAFE.
    Safe,
}

/// XCP transport and protocol parameters.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct XcpParams {
    /// Master -> slave CAN id (11 bit).
    pub master_id: u16,
    /// Slave -> master CAN id (11 bit).
    pub slave_id: u16,
    /// GET_ID type 1: the A2L file's name without extension.
    pub station: String,
    /// Worst-case bus share the running DAQ lists may take, 0..1.
    pub daq_bus_share: f64,
    /// Bus bit rate [bit/s].
    pub bitrate: u32,
    /// DAQ lists.
    pub max_daq: u16,
    /// ODTs over all DAQ lists.
    pub max_odt: u8,
    /// Entries per ODT.
    pub max_odt_entries: u8,
    /// Timestamp tick [us].
    pub timestamp_ticks_us: u16,
}

/// Base addresses of the virtual address space.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MemoryBases {
    /// First measurement.
    pub measurement_base: u32,
    /// First characteristic (both calibration pages).
    pub calibration_base: u32,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct EventToml {
    channel: u16,
    name: String,
    message: String,
}

/// A DAQ event channel: fires each time the ECU sends `message`.
#[derive(Debug, Clone)]
pub struct Event {
    /// Channel number.
    pub channel: u16,
    /// Name.
    pub name: String,
    /// The DBC message whose transmission fires it.
    pub message: &'static MessageSpec,
    /// Its period [us] (the message's DBC cycle time).
    pub period_us: u64,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct MeasurementToml {
    name: String,
    #[serde(rename = "type")]
    ty: ScalarType,
    unit: String,
    description: String,
}

/// A measurement: a value the control thread samples every cycle.
#[derive(Debug, Clone, PartialEq)]
pub struct Measurement {
    /// Name (the ECU's source of the value).
    pub name: String,
    /// Encoding.
    pub ty: ScalarType,
    /// Unit.
    pub unit: String,
    /// Description.
    pub description: String,
    /// Virtual address.
    pub address: u32,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CharacteristicToml {
    name: String,
    key: String,
    unit: String,
    min: f64,
    max: f64,
    #[serde(rename = "while")]
    writable: WritableWhile,
    description: String,
}

/// A characteristic: a calibration value (f32), a key of the ECU's configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct Characteristic {
    /// Name.
    pub name: String,
    /// Configuration key, `section.key`.
    pub key: String,
    /// Unit.
    pub unit: String,
    /// Lower limit the tool offers.
    pub min: f64,
    /// Upper limit the tool offers.
    pub max: f64,
    /// When it may change.
    pub writable: WritableWhile,
    /// Description.
    pub description: String,
    /// Virtual address (the same on both pages).
    pub address: u32,
}

impl Characteristic {
    /// Size in bytes (every characteristic is an f32).
    pub const SIZE: u32 = 4;
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct DescriptionToml {
    xcp: XcpParams,
    memory: MemoryBases,
    event: Vec<EventToml>,
    measurement: Vec<MeasurementToml>,
    characteristic: Vec<CharacteristicToml>,
}

/// The validated description.
#[derive(Debug, Clone)]
pub struct Description {
    /// Transport and protocol parameters.
    pub xcp: XcpParams,
    /// Address bases.
    pub memory: MemoryBases,
    /// Event channels, by channel number (0, 1, ...).
    pub events: Vec<Event>,
    /// Measurements, in address order.
    pub measurements: Vec<Measurement>,
    /// Characteristics, in address order.
    pub characteristics: Vec<Characteristic>,
    /// Bytes of the measurement area.
    pub measurement_size: u32,
    /// Bytes of one calibration page.
    pub calibration_size: u32,
}

/// Most measurements a description may declare (the control thread's sample is a fixed array).
pub const MAX_MEASUREMENTS: usize = 32;
/// Most characteristics a description may declare.
pub const MAX_CHARACTERISTICS: usize = 32;

fn align(a: u32, to: u32) -> u32 {
    a.div_ceil(to) * to
}

fn is_identifier(s: &str) -> bool {
    !s.is_empty()
        && s.len() <= 64
        && s.starts_with(|c: char| c.is_ascii_alphabetic() || c == '_')
        && s.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
}

impl Description {
    /// The shipped `dbc/calibration.toml`.
    pub fn shipped() -> Self {
        Self::parse(SHIPPED, "dbc/calibration.toml")
            .expect("the shipped description is valid (unit test)")
    }

    /// Parses and validates `text` (`origin` names it in errors).
    pub fn parse(text: &str, origin: &str) -> Result<Self, DescriptionError> {
        let raw: DescriptionToml = parse_toml(text, origin)?;
        let bad = |key: String, value: &dyn std::fmt::Display, allowed: &str| {
            DescriptionError::invalid(origin, key, value, allowed)
        };
        let x = &raw.xcp;
        for (k, id) in [("xcp.master_id", x.master_id), ("xcp.slave_id", x.slave_id)] {
            if id > 0x7FF {
                return Err(bad(k.into(), &format_args!("{id:#x}"), "an 11-bit id"));
            }
            if can_protocol::spec_by_id(embedded_can::Id::Standard(
                embedded_can::StandardId::new(id).expect("checked"),
            ))
            .is_some()
            {
                return Err(bad(
                    k.into(),
                    &format_args!("{id:#x}"),
                    "an id the DBC does not use",
                ));
            }
        }
        if x.master_id == x.slave_id {
            return Err(bad(
                "xcp.slave_id".into(),
                &x.slave_id,
                "different from master_id",
            ));
        }
        if !is_identifier(&x.station) {
            return Err(bad("xcp.station".into(), &x.station, "an A2L identifier"));
        }
        if !(x.daq_bus_share > 0.0 && x.daq_bus_share < 1.0) {
            return Err(bad(
                "xcp.daq_bus_share".into(),
                &x.daq_bus_share,
                "0 < share < 1",
            ));
        }
        if !(10_000..=1_000_000).contains(&x.bitrate) {
            return Err(bad("xcp.bitrate".into(), &x.bitrate, "10000..=1000000"));
        }
        if !(1..=64).contains(&x.max_daq) {
            return Err(bad("xcp.max_daq".into(), &x.max_daq, "1..=64"));
        }
        if !(1..=0xFB).contains(&x.max_odt) {
            return Err(bad(
                "xcp.max_odt".into(),
                &x.max_odt,
                "1..=251 (PIDs 0..0xFB)",
            ));
        }
        if !(1..=7).contains(&x.max_odt_entries) {
            return Err(bad(
                "xcp.max_odt_entries".into(),
                &x.max_odt_entries,
                "1..=7",
            ));
        }
        if x.timestamp_ticks_us == 0 {
            return Err(bad("xcp.timestamp_ticks_us".into(), &0, ">= 1"));
        }
        let mut events = Vec::new();
        for (i, e) in raw.event.iter().enumerate() {
            if usize::from(e.channel) != i {
                return Err(bad(
                    format!("event[{i}].channel"),
                    &e.channel,
                    &format!("{i} (channels numbered from 0 in order)"),
                ));
            }
            if !is_identifier(&e.name) {
                return Err(bad(
                    format!("event[{i}].name"),
                    &e.name,
                    "an A2L identifier",
                ));
            }
            let spec = can_protocol::spec_by_name(&e.message).ok_or_else(|| {
                bad(
                    format!("event[{i}].message"),
                    &e.message,
                    "a message of dbc/suspension.dbc",
                )
            })?;
            if spec.cycle_time_ms == 0 {
                return Err(bad(
                    format!("event[{i}].message"),
                    &e.message,
                    "a cyclic message (GenMsgCycleTime > 0)",
                ));
            }
            events.push(Event {
                channel: e.channel,
                name: e.name.clone(),
                message: spec,
                period_us: spec.cycle_time_us(),
            });
        }
        if events.is_empty() {
            return Err(bad("event".into(), &"[]", "at least one event channel"));
        }
        let mut names = std::collections::BTreeSet::new();
        let mut addr = raw.memory.measurement_base;
        let mut measurements = Vec::new();
        for (i, m) in raw.measurement.into_iter().enumerate() {
            if !is_identifier(&m.name) || !names.insert(m.name.clone()) {
                return Err(bad(
                    format!("measurement[{i}].name"),
                    &m.name,
                    "a unique A2L identifier",
                ));
            }
            addr = align(addr, m.ty.size());
            measurements.push(Measurement {
                name: m.name,
                ty: m.ty,
                unit: m.unit,
                description: m.description,
                address: addr,
            });
            addr += m.ty.size();
        }
        if measurements.is_empty() || measurements.len() > MAX_MEASUREMENTS {
            return Err(bad(
                "measurement".into(),
                &measurements.len(),
                &format!("1..={MAX_MEASUREMENTS} measurements"),
            ));
        }
        let measurement_size = addr - raw.memory.measurement_base;
        let cal_base = raw.memory.calibration_base;
        let cal_end = u64::from(cal_base) + 4 * raw.characteristic.len() as u64;
        if u64::from(cal_base) < u64::from(addr) && cal_end > u64::from(raw.memory.measurement_base)
        {
            return Err(bad(
                "memory.calibration_base".into(),
                &format_args!("{cal_base:#x}"),
                "clear of the measurement area",
            ));
        }
        if cal_end > u64::from(u32::MAX) || u64::from(addr) >= u64::from(u32::MAX) {
            return Err(bad(
                "memory".into(),
                &format_args!("{cal_end:#x}"),
                "inside the 32-bit address space",
            ));
        }
        let mut characteristics = Vec::new();
        for (i, c) in raw.characteristic.into_iter().enumerate() {
            if !is_identifier(&c.name) || !names.insert(c.name.clone()) {
                return Err(bad(
                    format!("characteristic[{i}].name"),
                    &c.name,
                    "a unique A2L identifier",
                ));
            }
            if !(c.min.is_finite() && c.max.is_finite() && c.min < c.max) {
                return Err(bad(
                    format!("characteristic[{i}].max"),
                    &c.max,
                    "finite, above min",
                ));
            }
            if c.key.split('.').count() != 2 {
                return Err(bad(
                    format!("characteristic[{i}].key"),
                    &c.key,
                    "section.key",
                ));
            }
            let address = cal_base + Characteristic::SIZE * i as u32;
            characteristics.push(Characteristic {
                name: c.name,
                key: c.key,
                unit: c.unit,
                min: c.min,
                max: c.max,
                writable: c.writable,
                description: c.description,
                address,
            });
        }
        if characteristics.is_empty() || characteristics.len() > MAX_CHARACTERISTICS {
            return Err(bad(
                "characteristic".into(),
                &characteristics.len(),
                &format!("1..={MAX_CHARACTERISTICS} characteristics"),
            ));
        }
        let calibration_size = Characteristic::SIZE * characteristics.len() as u32;
        Ok(Self {
            xcp: raw.xcp,
            memory: raw.memory,
            events,
            measurements,
            characteristics,
            measurement_size,
            calibration_size,
        })
    }

    /// The measurement called `name`.
    pub fn measurement(&self, name: &str) -> Option<&Measurement> {
        self.measurements.iter().find(|m| m.name == name)
    }

    /// The characteristic called `name`.
    pub fn characteristic(&self, name: &str) -> Option<&Characteristic> {
        self.characteristics.iter().find(|c| c.name == name)
    }

    /// Encodes `values` (one per measurement, in order) into the measurement image `out`
    /// (`measurement_size` bytes).
    pub fn encode_measurements(&self, values: &[f64], out: &mut [u8]) {
        let base = self.memory.measurement_base;
        for (m, &v) in self.measurements.iter().zip(values) {
            let at = (m.address - base) as usize;
            m.ty.encode(v, &mut out[at..]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_description_parses_with_packed_aligned_addresses() {
        let d = Description::shipped();
        assert_eq!(d.xcp.master_id, 0x7F0);
        let mut end = d.memory.measurement_base;
        for m in &d.measurements {
            assert_eq!(m.address % m.ty.size(), 0, "{} aligned", m.name);
            assert!(m.address >= end, "{} after the previous one", m.name);
            end = m.address + m.ty.size();
        }
        assert_eq!(end - d.memory.measurement_base, d.measurement_size);
        assert_eq!(
            d.events[0].period_us, 1000,
            "control event at the command's period"
        );
    }

    #[test]
    fn an_id_of_the_dbc_is_refused() {
        let t = SHIPPED.replace("master_id = 0x7F0", "master_id = 0x110");
        let e = Description::parse(&t, "t.toml").unwrap_err();
        assert!(e.to_string().contains("xcp.master_id = 0x110"), "{e}");
    }

    #[test]
    fn a_duplicate_name_is_refused_naming_it() {
        let t = SHIPPED.replace("name = \"k1\"", "name = \"S\"");
        let e = Description::parse(&t, "t.toml").unwrap_err();
        assert!(e.to_string().contains("characteristic[1].name = S"), "{e}");
    }
}
