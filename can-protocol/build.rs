//! Build script: generates the protocol code from `dbc/suspension.dbc`.
//!
//! 1. dbc-codegen 0.4 writes `messages.rs`: one struct per message with raw getters/setters,
//!    enums for VAL_ tables and `embedded_can::Frame` impls.
//! 2. This script then parses the same DBC with can-dbc and writes `messages_ext.rs`, which
//!    is included into the same module. Why the extension exists: dbc-codegen 0.4 scales
//!    signals in `f32` (a 2e-6 m signal loses precision well above one step) and its
//!    physical setters truncate toward zero instead of rounding to nearest; it also ignores
//!    custom attributes, so the E2E parameters (data id, timeout, max delta counter, CRC and
//!    counter signals, counter-error tolerance, the network-level CRC algorithm) and the
//!    raw ranges needed by the receiver-side out-of-range check are not available from it.
//!    The extension adds, for every signal, f64 physical getters and round-to-nearest setters
//!    that go through dbc-codegen's raw setters, raw min/max constants, a shift-and-mask raw
//!    getter `*_raw_i64` (dbc-codegen's bitvec loads cost about 20 ns each, too much on the
//!    1 kHz path; a test checks it equals `*_raw_val()` for every signal on random payloads), and one `MessageSpec` table per message built from the DBC
//!    attributes. Nothing here hard-codes a bit offset, scale or id: all of it is read from the
//!    DBC.
use std::{collections::BTreeMap, env, fmt::Write as _, fs, path::PathBuf};

use can_dbc::{
    AttributeValue, ByteOrder, Comment, Dbc, MessageId, Signal, ValueDescription, ValueType,
};
use heck::{ToPascalCase, ToShoutySnakeCase, ToSnakeCase};

fn attr_int(dbc: &Dbc, id: MessageId, name: &str) -> i64 {
    match dbc.resolved_message_attribute(id, name) {
        Some(AttributeValue::Uint(v)) => *v as i64,
        Some(AttributeValue::Int(v)) => *v,
        Some(AttributeValue::Double(v)) => *v as i64,
        Some(AttributeValue::String(s)) => {
            panic!("attribute {name} of message {id:?} is a string: {s}")
        }
        None => panic!("attribute {name} of message {id:?} is neither set nor defaulted"),
    }
}

fn attr_str(dbc: &Dbc, id: MessageId, name: &str) -> String {
    match dbc.resolved_message_attribute(id, name) {
        Some(AttributeValue::String(s)) => s.clone(),
        Some(other) => panic!("attribute {name} of message {id:?} is not a string: {other:?}"),
        None => panic!("attribute {name} of message {id:?} is neither set nor defaulted"),
    }
}

/// A network-level (`BA_ "name" value;`) integer attribute. Defaults are not used: every
/// CRC parameter must be stated explicitly.
fn network_int(dbc: &Dbc, name: &str, range: std::ops::RangeInclusive<i64>) -> i64 {
    let v = dbc
        .attribute_values_database
        .iter()
        .find(|a| a.name == name)
        .unwrap_or_else(|| {
            panic!("dbc: network attribute {name} is not set (BA_ \"{name}\" <value>;)")
        });
    let v = match &v.value {
        AttributeValue::Uint(u) => i64::try_from(*u).unwrap_or(i64::MAX),
        AttributeValue::Int(i) => *i,
        other => panic!("dbc: network attribute {name} is not an integer: {other:?}"),
    };
    assert!(
        range.contains(&v),
        "dbc: network attribute {name} = {v} outside {range:?}"
    );
    v
}

/// The E2E signal a message attribute names, checked for what the E2E code relies on.
fn e2e_signal(m: &can_dbc::Message, attr: &str, name: &str) -> Option<usize> {
    if name.is_empty() {
        return None;
    }
    let i = m
        .signals
        .iter()
        .position(|s| s.name == name)
        .unwrap_or_else(|| {
            panic!(
                "{}: {attr} names {name:?}, which is not a signal of it",
                m.name
            )
        });
    let s = &m.signals[i];
    assert!(
        s.byte_order == ByteOrder::LittleEndian && s.value_type == ValueType::Unsigned,
        "{}: {attr} signal {name} must be unsigned Intel",
        m.name
    );
    Some(i)
}

fn num(v: &can_dbc::NumericValue) -> f64 {
    match v {
        can_dbc::NumericValue::Uint(u) => *u as f64,
        can_dbc::NumericValue::Int(i) => *i as f64,
        can_dbc::NumericValue::Double(d) => *d,
    }
}

/// The Rust type dbc-codegen uses for `*_raw_val()` (its `ValType::from_signal_int`).
fn raw_type(s: &Signal) -> String {
    let bits = match s.size {
        0..=8 => 8,
        9..=16 => 16,
        17..=32 => 32,
        _ => 64,
    };
    let sign = if s.value_type == ValueType::Signed {
        "i"
    } else {
        "u"
    };
    format!("{sign}{bits}")
}

/// Range of the raw integer the signal's bits can hold.
fn bit_range(s: &Signal) -> (i64, i64) {
    if s.value_type == ValueType::Signed {
        (-(1i64 << (s.size - 1)), (1i64 << (s.size - 1)) - 1)
    } else {
        (0, ((1u64 << s.size) - 1) as i64)
    }
}

/// Raw range allowed by the DBC's physical [min|max], clipped to what the bits can hold.
fn raw_range(s: &Signal) -> (i64, i64) {
    let (bmin, bmax) = bit_range(s);
    let (pmin, pmax) = (num(&s.min), num(&s.max));
    if pmin == 0.0 && pmax == 0.0 {
        return (bmin, bmax);
    }
    let a = (pmin - s.offset) / s.factor;
    let b = (pmax - s.offset) / s.factor;
    let (lo, hi) = if a <= b { (a, b) } else { (b, a) };
    let lo = (lo - 1e-6).ceil() as i64;
    let hi = (hi + 1e-6).floor() as i64;
    (lo.max(bmin), hi.min(bmax))
}

fn lit_f64(v: f64) -> String {
    let s = format!("{v:?}");
    if s.contains('.') || s.contains('e') || s.contains("inf") || s.contains("NaN") {
        format!("{s}_f64")
    } else {
        format!("{s}.0_f64")
    }
}

fn main() {
    let dbc_path =
        PathBuf::from(env::var("CARGO_MANIFEST_DIR").unwrap()).join("../dbc/suspension.dbc");
    println!("cargo:rerun-if-changed={}", dbc_path.display());
    println!("cargo:rerun-if-changed=build.rs");
    let text = fs::read_to_string(&dbc_path).expect("read dbc");
    let out = PathBuf::from(env::var("OUT_DIR").unwrap());
    let cfg = dbc_codegen::Config::builder()
        .dbc_name("suspension.dbc")
        .dbc_content(&text)
        .build();
    cfg.write_to_file(out.join("messages.rs")).expect("codegen");

    let dbc = Dbc::try_from(text.as_str()).expect("parse dbc with can-dbc");
    fs::write(out.join("messages_ext.rs"), generate(&dbc)).expect("write messages_ext.rs");
}

fn generate(dbc: &Dbc) -> String {
    let mut comments: BTreeMap<(u32, String), String> = BTreeMap::new();
    for c in &dbc.comments {
        if let Comment::Signal {
            message_id,
            name,
            comment,
        } = c
        {
            comments.insert((message_id.raw(), name.clone()), comment.clone());
        }
    }
    let mut values: BTreeMap<(u32, String), Vec<(i64, String)>> = BTreeMap::new();
    for v in &dbc.value_descriptions {
        if let ValueDescription::Signal {
            message_id,
            name,
            value_descriptions,
        } = v
        {
            values.insert(
                (message_id.raw(), name.clone()),
                value_descriptions
                    .iter()
                    .map(|d| (d.id, d.description.clone()))
                    .collect(),
            );
        }
    }

    let mut o = String::new();
    o.push_str(
        "// @generated by can-protocol/build.rs from dbc/suspension.dbc (see build.rs for why).\n",
    );
    o.push_str("use crate::spec::{MessageSpec, SignalSpec, SignalError};\n\n");
    let mut all = Vec::new();
    let mut codegen_getters = Vec::new();
    let mut codegen_setters = Vec::new();
    for m in &dbc.messages {
        let ty = m.name.to_pascal_case();
        let (id_raw, extended) = match m.id {
            MessageId::Standard(i) => (u32::from(i), false),
            MessageId::Extended(i) => (i, true),
        };
        assert!(
            m.size <= 8,
            "{}: classic CAN frames only (DLC <= 8)",
            m.name
        );
        let cycle = attr_int(dbc, m.id, "GenMsgCycleTime");
        let data_id = attr_int(dbc, m.id, "E2EDataId");
        let timeout = attr_int(dbc, m.id, "E2ETimeoutMs");
        let max_delta = attr_int(dbc, m.id, "E2EMaxDeltaCounter");
        assert!(
            (0..=0xFFFF).contains(&data_id),
            "E2EDataId of {} out of range",
            m.name
        );
        let crc_idx = e2e_signal(m, "E2ECrcSignal", &attr_str(dbc, m.id, "E2ECrcSignal"));
        let counter_idx = e2e_signal(
            m,
            "E2ECounterSignal",
            &attr_str(dbc, m.id, "E2ECounterSignal"),
        );
        let max_counter_errors = attr_int(dbc, m.id, "E2EMaxCounterErrors");
        let ok_frames_to_recover = attr_int(dbc, m.id, "E2EOkFramesToRecover");
        for (name, v) in [
            ("E2EMaxCounterErrors", max_counter_errors),
            ("E2EOkFramesToRecover", ok_frames_to_recover),
        ] {
            assert!(
                (0..=255).contains(&v),
                "{}: {name} = {v} outside 0..=255",
                m.name
            );
        }
        match (data_id != 0, crc_idx) {
            (true, Some(i)) => {
                // The CRC is one whole byte; every other byte is covered by it.
                let crc = &m.signals[i];
                assert!(
                    crc.size == 8 && crc.start_bit % 8 == 0,
                    "{}: E2ECrcSignal {} must be 8 bits on a byte boundary (the CRC is 8 bits wide), not {}|{}",
                    m.name,
                    crc.name,
                    crc.start_bit,
                    crc.size
                );
                assert!(
                    counter_idx.is_some(),
                    "{}: E2EDataId set but no E2ECounterSignal",
                    m.name
                );
            }
            (true, None) => panic!("{}: E2EDataId set but no E2ECrcSignal", m.name),
            (false, Some(_)) => panic!("{}: E2ECrcSignal set but E2EDataId = 0", m.name),
            (false, None) => {}
        }
        if let Some(i) = counter_idx {
            let ctr = &m.signals[i];
            assert!(
                (1..=8).contains(&ctr.size),
                "{}: E2ECounterSignal {} must be 1..=8 bits, not {}",
                m.name,
                ctr.name,
                ctr.size
            );
            assert!(
                Some(i) != crc_idx,
                "{}: E2ECounterSignal and E2ECrcSignal name the same signal",
                m.name
            );
            assert!(
                (1..(1i64 << ctr.size)).contains(&max_delta),
                "{}: E2EMaxDeltaCounter {max_delta} must be below the counter's modulus {}",
                m.name,
                1u32 << ctr.size
            );
        }

        // Accessors.
        writeln!(o, "impl {ty} {{").unwrap();
        writeln!(o, "    /// An all-zero payload (every raw value 0).").unwrap();
        writeln!(
            o,
            "    pub const fn zeroed() -> Self {{ Self {{ raw: [0u8; {}] }} }}",
            m.size
        )
        .unwrap();
        writeln!(
            o,
            "    /// Protocol parameters of this message (from the DBC and its attributes)."
        )
        .unwrap();
        writeln!(
            o,
            "    pub const SPEC: &'static MessageSpec = &{}_SPEC;",
            m.name.to_shouty_snake_case()
        )
        .unwrap();
        writeln!(o, "    #[inline(always)]").unwrap();
        writeln!(o, "    fn payload_u64(&self) -> u64 {{ let mut b = [0u8; 8]; b[..{n}].copy_from_slice(&self.raw); u64::from_le_bytes(b) }}", n = m.size).unwrap();
        for s in &m.signals {
            assert!(
                s.byte_order == ByteOrder::LittleEndian,
                "{}.{}: only Intel byte order is supported",
                m.name,
                s.name
            );
            let f = s.name.to_snake_case();
            let k = s.name.to_shouty_snake_case();
            let (rmin, rmax) = raw_range(s);
            let unit = &s.unit;
            assert!(
                s.start_bit + s.size <= m.size * 8 && s.size >= 1 && s.size <= 63,
                "{}.{}: outside the payload",
                m.name,
                s.name
            );
            let mask = (1u64 << s.size) - 1;
            writeln!(o, "    /// Raw value of `{}` as i64 by shift and mask of the little-endian payload (equals dbc-codegen's `{f}_raw_val()`; its bitvec load is about 20x slower).", s.name).unwrap();
            writeln!(o, "    #[inline(always)]").unwrap();
            if s.value_type == ValueType::Signed {
                let sh = 64 - s.size;
                writeln!(o, "    pub fn {f}_raw_i64(&self) -> i64 {{ ((((self.payload_u64() >> {}) & {mask:#x}) << {sh}) as i64) >> {sh} }}", s.start_bit).unwrap();
            } else {
                writeln!(o, "    pub fn {f}_raw_i64(&self) -> i64 {{ ((self.payload_u64() >> {}) & {mask:#x}) as i64 }}", s.start_bit).unwrap();
            }
            writeln!(
                o,
                "    /// Smallest raw value of `{}` allowed by the DBC range.",
                s.name
            )
            .unwrap();
            writeln!(o, "    pub const {k}_RAW_MIN: i64 = {rmin};").unwrap();
            writeln!(
                o,
                "    /// Largest raw value of `{}` allowed by the DBC range.",
                s.name
            )
            .unwrap();
            writeln!(o, "    pub const {k}_RAW_MAX: i64 = {rmax};").unwrap();
            writeln!(
                o,
                "    /// Physical value of `{}` (unit `{unit}`) in f64 (raw * factor + offset).",
                s.name
            )
            .unwrap();
            writeln!(o, "    #[inline]").unwrap();
            writeln!(
                o,
                "    pub fn {f}_phys(&self) -> f64 {{ (self.{f}_raw_i64() as f64) * {} + {} }}",
                lit_f64(s.factor),
                lit_f64(s.offset)
            )
            .unwrap();
            writeln!(o, "    /// Set the raw value of `{}` by shift and mask of the little-endian payload (equals dbc-codegen's `set_{f}_raw_val()` for raw values in range; its bitvec store is several times slower, and this is the ECU's reaction path).", s.name).unwrap();
            writeln!(o, "    #[inline(always)]").unwrap();
            writeln!(o, "    pub fn set_{f}_raw_i64(&mut self, raw: i64) {{ let v = self.payload_u64() & !({mask:#x}u64 << {st}) | (((raw as u64) & {mask:#x}) << {st}); self.raw.copy_from_slice(&v.to_le_bytes()[..{n}]); }}", st = s.start_bit, n = m.size).unwrap();
            writeln!(o, "    /// Set `{}` (unit `{unit}`), rounded to the nearest step; errors if non-finite or outside the DBC range.", s.name).unwrap();
            writeln!(o, "    #[inline]").unwrap();
            writeln!(
                o,
                "    pub fn set_{f}_phys(&mut self, value: f64) -> Result<(), SignalError> {{"
            )
            .unwrap();
            writeln!(o, "        let raw = crate::spec::phys_to_raw(\"{}\", value, {}, {}, {rmin}, {rmax})?;", s.name, lit_f64(s.factor), lit_f64(s.offset)).unwrap();
            writeln!(o, "        self.set_{f}_raw_i64(raw);").unwrap();
            writeln!(o, "        Ok(())").unwrap();
            writeln!(o, "    }}").unwrap();
            writeln!(o, "    /// Set `{}` (unit `{unit}`), rounded to the nearest step and clamped to the DBC range; returns whether it was clamped. Errors only if non-finite.", s.name).unwrap();
            writeln!(o, "    #[inline]").unwrap();
            writeln!(o, "    pub fn set_{f}_phys_saturating(&mut self, value: f64) -> Result<bool, SignalError> {{").unwrap();
            writeln!(o, "        let (raw, clamped) = crate::spec::phys_to_raw_saturating(\"{}\", value, {}, {}, {rmin}, {rmax})?;", s.name, lit_f64(s.factor), lit_f64(s.offset)).unwrap();
            writeln!(o, "        self.set_{f}_raw_i64(raw);").unwrap();
            writeln!(o, "        Ok(clamped)").unwrap();
            writeln!(o, "    }}").unwrap();
        }
        writeln!(o, "}}\n").unwrap();

        // Type-erased raw accessors for the signal table.
        for s in &m.signals {
            let f = s.name.to_snake_case();
            let rt = raw_type(s);
            writeln!(o, "fn get_{}_{f}(data: &[u8]) -> Option<i64> {{ {ty}::try_from(data).ok().map(|m| m.{f}_raw_i64()) }}", m.name.to_snake_case()).unwrap();
            writeln!(o, "fn codegen_get_{}_{f}(data: &[u8]) -> Option<i64> {{ {ty}::try_from(data).ok().map(|m| m.{f}_raw_val() as i64) }}", m.name.to_snake_case()).unwrap();
            writeln!(o, "fn codegen_set_{}_{f}(data: &mut [u8], raw: i64) -> bool {{ match {ty}::try_from(&*data) {{ Ok(mut m) => {{ m.set_{f}_raw_val(raw as {rt}); data.copy_from_slice(m.raw()); true }} Err(_) => false }} }}", m.name.to_snake_case()).unwrap();
            writeln!(o, "fn set_{}_{f}(data: &mut [u8], raw: i64) -> bool {{ match {ty}::try_from(&*data) {{ Ok(mut m) => {{ m.set_{f}_raw_i64(raw); data.copy_from_slice(m.raw()); true }} Err(_) => false }} }}", m.name.to_snake_case()).unwrap();
        }

        // Spec table.
        let opt = |v: Option<usize>| v.map_or("None".to_string(), |i| format!("Some({i})"));
        writeln!(o, "/// Protocol parameters of `{}`.", m.name).unwrap();
        writeln!(
            o,
            "pub const {}_SPEC: MessageSpec = MessageSpec {{",
            m.name.to_shouty_snake_case()
        )
        .unwrap();
        writeln!(o, "    name: {:?},", m.name).unwrap();
        writeln!(o, "    id: {id_raw:#x},").unwrap();
        writeln!(o, "    extended: {extended},").unwrap();
        writeln!(o, "    dlc: {},", m.size).unwrap();
        writeln!(
            o,
            "    transmitter: {:?},",
            m.transmitter.clone().unwrap_or_default()
        )
        .unwrap();
        writeln!(o, "    cycle_time_ms: {cycle},").unwrap();
        writeln!(o, "    e2e_data_id: {data_id},").unwrap();
        writeln!(o, "    timeout_ms: {timeout},").unwrap();
        writeln!(o, "    max_delta_counter: {max_delta},").unwrap();
        writeln!(o, "    max_counter_errors: {max_counter_errors},").unwrap();
        writeln!(o, "    ok_frames_to_recover: {ok_frames_to_recover},").unwrap();
        writeln!(o, "    counter_signal: {},", opt(counter_idx)).unwrap();
        writeln!(o, "    crc_signal: {},", opt(crc_idx)).unwrap();
        writeln!(o, "    signals: &[").unwrap();
        for s in &m.signals {
            let (rmin, rmax) = raw_range(s);
            let key = (id_raw | if extended { 1 << 31 } else { 0 }, s.name.clone());
            let comment = comments.get(&key).cloned().unwrap_or_default();
            let vals = values.get(&key).cloned().unwrap_or_default();
            let vals: Vec<String> = vals.iter().map(|(v, d)| format!("({v}, {d:?})")).collect();
            writeln!(o, "        SignalSpec {{").unwrap();
            writeln!(o, "            name: {:?},", s.name).unwrap();
            writeln!(o, "            unit: {:?},", s.unit).unwrap();
            writeln!(o, "            comment: {comment:?},").unwrap();
            writeln!(o, "            start_bit: {},", s.start_bit).unwrap();
            writeln!(o, "            size: {},", s.size).unwrap();
            writeln!(
                o,
                "            signed: {},",
                s.value_type == ValueType::Signed
            )
            .unwrap();
            writeln!(o, "            factor: {},", lit_f64(s.factor)).unwrap();
            writeln!(o, "            offset: {},", lit_f64(s.offset)).unwrap();
            writeln!(o, "            min: {},", lit_f64(num(&s.min))).unwrap();
            writeln!(o, "            max: {},", lit_f64(num(&s.max))).unwrap();
            writeln!(o, "            raw_min: {rmin},").unwrap();
            writeln!(o, "            raw_max: {rmax},").unwrap();
            writeln!(
                o,
                "            needs_range_check: {},",
                (rmin, rmax) != bit_range(s)
            )
            .unwrap();
            writeln!(o, "            values: &[{}],", vals.join(", ")).unwrap();
            writeln!(
                o,
                "            get_raw: get_{}_{},",
                m.name.to_snake_case(),
                s.name.to_snake_case()
            )
            .unwrap();
            writeln!(
                o,
                "            set_raw: set_{}_{},",
                m.name.to_snake_case(),
                s.name.to_snake_case()
            )
            .unwrap();
            writeln!(o, "        }},").unwrap();
        }
        writeln!(o, "    ],").unwrap();
        writeln!(o, "}};\n").unwrap();
        all.push(format!("&{}_SPEC", m.name.to_shouty_snake_case()));
        let getters: Vec<String> = m
            .signals
            .iter()
            .map(|s| {
                format!(
                    "codegen_get_{}_{}",
                    m.name.to_snake_case(),
                    s.name.to_snake_case()
                )
            })
            .collect();
        codegen_getters.push(format!("&[{}]", getters.join(", ")));
        let setters: Vec<String> = m
            .signals
            .iter()
            .map(|s| {
                format!(
                    "codegen_set_{}_{}",
                    m.name.to_snake_case(),
                    s.name.to_snake_case()
                )
            })
            .collect();
        codegen_setters.push(format!("&[{}]", setters.join(", ")));
    }
    writeln!(o, "/// dbc-codegen's own raw getters (bitvec), per message and signal in `ALL_SPECS` order; the").unwrap();
    writeln!(
        o,
        "/// tests compare them with the shift-and-mask getters used everywhere else."
    )
    .unwrap();
    writeln!(o, "#[doc(hidden)]").unwrap();
    writeln!(
        o,
        "pub const CODEGEN_RAW_GETTERS: &[&[fn(&[u8]) -> Option<i64>]] = &[{}];",
        codegen_getters.join(", ")
    )
    .unwrap();
    writeln!(
        o,
        "/// dbc-codegen's own raw setters, like `CODEGEN_RAW_GETTERS`."
    )
    .unwrap();
    writeln!(o, "#[doc(hidden)]").unwrap();
    writeln!(
        o,
        "pub const CODEGEN_RAW_SETTERS: &[&[fn(&mut [u8], i64) -> bool]] = &[{}];",
        codegen_setters.join(", ")
    )
    .unwrap();
    generate_crc(dbc, &mut o);
    writeln!(o, "/// Every message of the DBC, in DBC order.").unwrap();
    writeln!(
        o,
        "pub const ALL_SPECS: &[&MessageSpec] = &[{}];",
        all.join(", ")
    )
    .unwrap();
    o
}

/// The E2E CRC algorithm from the network attributes `E2ECrcPoly`, `E2ECrcInit`,
/// `E2ECrcXorOut`, `E2ECrcRefIn`, `E2ECrcRefOut` and `E2ECrcCheck`. The width is 8 (every CRC
/// signal is checked to be 8 bits). The check value is verified at compile time by the crc
/// crate itself; the residue is derived from the check value the same way.
fn generate_crc(dbc: &Dbc, o: &mut String) {
    let poly = network_int(dbc, "E2ECrcPoly", 0..=255);
    let init = network_int(dbc, "E2ECrcInit", 0..=255);
    let xorout = network_int(dbc, "E2ECrcXorOut", 0..=255);
    let refin = network_int(dbc, "E2ECrcRefIn", 0..=1) == 1;
    let refout = network_int(dbc, "E2ECrcRefOut", 0..=1) == 1;
    let check = network_int(dbc, "E2ECrcCheck", 0..=255);
    writeln!(o, "const E2E_CRC_PARAMETERS: crc::Algorithm<u8> = crc::Algorithm {{ width: 8, poly: {poly:#04x}, init: {init:#04x}, refin: {refin}, refout: {refout}, xorout: {xorout:#04x}, check: {check:#04x}, residue: 0x00 }};").unwrap();
    writeln!(o, "const E2E_CRC_RESIDUE: u8 = crc::Crc::<u8>::new(&E2E_CRC_PARAMETERS).checksum(&[b'1', b'2', b'3', b'4', b'5', b'6', b'7', b'8', b'9', {check:#04x}]) ^ {xorout:#04x};").unwrap();
    writeln!(o, "/// The E2E CRC (network attributes `E2ECrcPoly`, `E2ECrcInit`, `E2ECrcXorOut`, `E2ECrcRefIn`, `E2ECrcRefOut`, `E2ECrcCheck`).").unwrap();
    writeln!(o, "pub const E2E_CRC_ALGORITHM: crc::Algorithm<u8> = crc::Algorithm {{ residue: E2E_CRC_RESIDUE, ..E2E_CRC_PARAMETERS }};").unwrap();
    writeln!(o, "const _: () = assert!(crc::Crc::<u8>::new(&E2E_CRC_ALGORITHM).checksum(b\"123456789\") == {check:#04x}, \"dbc: E2ECrcCheck is not the CRC of 123456789 with E2ECrcPoly/Init/XorOut/RefIn/RefOut\");").unwrap();
}
