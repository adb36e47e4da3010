//! The DBC itself, checked through can-dbc (not by eye): every signal has a unit, a real range
//! and a comment; no two signals of a message overlap; every message fits its DLC and has a
//! cycle time; E2E messages name a one-byte CRC signal and a counter signal, and the CRC
//! parameters are network attributes.
use can_dbc::{AttributeValue, ByteOrder, Comment, Dbc, NumericValue};

fn dbc() -> Dbc {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../dbc/suspension.dbc"
    ))
    .unwrap();
    Dbc::try_from(text.as_str()).expect("can-dbc parses the DBC")
}

fn num(v: &NumericValue) -> f64 {
    match v {
        NumericValue::Uint(u) => *u as f64,
        NumericValue::Int(i) => *i as f64,
        NumericValue::Double(d) => *d,
    }
}

fn int_attr(d: &Dbc, m: &can_dbc::Message, name: &str) -> i64 {
    match d.resolved_message_attribute(m.id, name) {
        Some(AttributeValue::Uint(u)) => *u as i64,
        Some(AttributeValue::Int(i)) => *i,
        other => panic!("{}: attribute {name} = {other:?}", m.name),
    }
}

#[test]
fn every_signal_has_unit_range_and_comment() {
    let d = dbc();
    assert_eq!(d.messages.len(), 8);
    let mut n = 0;
    for m in &d.messages {
        for s in &m.signals {
            n += 1;
            let what = format!("{}.{}", m.name, s.name);
            assert!(!s.unit.trim().is_empty(), "{what}: no unit");
            let (lo, hi) = (num(&s.min), num(&s.max));
            assert!(lo < hi, "{what}: range [{lo}|{hi}]");
            assert!(s.factor != 0.0, "{what}: zero factor");
            let c = d.comments.iter().find_map(|c| match c {
                Comment::Signal {
                    message_id,
                    name,
                    comment,
                } if *message_id == m.id && *name == s.name => Some(comment.clone()),
                _ => None,
            });
            assert!(
                c.is_some_and(|c| !c.trim().is_empty()),
                "{what}: no comment"
            );
            // The range must be representable in the signal's bits.
            let (rmin, rmax) = if s.value_type == can_dbc::ValueType::Signed {
                (
                    -(1i64 << (s.size - 1)) as f64,
                    ((1i64 << (s.size - 1)) - 1) as f64,
                )
            } else {
                (0.0, ((1u64 << s.size) - 1) as f64)
            };
            let raw_lo = (lo - s.offset) / s.factor;
            let raw_hi = (hi - s.offset) / s.factor;
            assert!(
                raw_lo >= rmin - 1e-6 && raw_hi <= rmax + 1e-6,
                "{what}: range does not fit {} bits",
                s.size
            );
        }
        assert!(
            d.message_comment(m.id).is_some(),
            "{}: no message comment",
            m.name
        );
    }
    assert!(n > 30);
}

#[test]
fn no_overlaps_and_everything_fits_its_dlc() {
    let d = dbc();
    for m in &d.messages {
        assert!(m.size <= 8, "{}: DLC {}", m.name, m.size);
        let mut used = vec![None::<&str>; (m.size * 8) as usize];
        for s in &m.signals {
            assert_eq!(
                s.byte_order,
                ByteOrder::LittleEndian,
                "{}.{}",
                m.name,
                s.name
            );
            for b in s.start_bit..s.start_bit + s.size {
                let slot = used.get_mut(b as usize).unwrap_or_else(|| {
                    panic!("{}.{} bit {b} beyond DLC {}", m.name, s.name, m.size)
                });
                assert!(
                    slot.is_none(),
                    "{}.{} overlaps {} at bit {b}",
                    m.name,
                    s.name,
                    slot.unwrap()
                );
                *slot = Some(&s.name);
            }
        }
    }
}

#[test]
fn cycle_times_and_e2e_attributes() {
    let d = dbc();
    for m in &d.messages {
        assert!(
            int_attr(&d, m, "GenMsgCycleTime") > 0,
            "{}: no cycle time",
            m.name
        );
        let data_id = int_attr(&d, m, "E2EDataId");
        let named = |attr: &str| match d.resolved_message_attribute(m.id, attr) {
            Some(AttributeValue::String(s)) if s.is_empty() => None,
            Some(AttributeValue::String(s)) => Some(
                m.signals
                    .iter()
                    .find(|sig| sig.name == *s)
                    .unwrap_or_else(|| panic!("{}: {attr} {s:?} is not a signal", m.name)),
            ),
            other => panic!("{}: {attr} = {other:?}", m.name),
        };
        let ctr = named("E2ECounterSignal");
        let crc = named("E2ECrcSignal");
        if let Some(c) = ctr {
            assert!((1..=8).contains(&c.size), "{}", m.name);
            assert!(
                int_attr(&d, m, "E2EMaxDeltaCounter") < 1 << c.size,
                "{}",
                m.name
            );
        }
        assert_eq!(
            data_id != 0,
            crc.is_some(),
            "{}: E2EDataId vs E2ECrcSignal",
            m.name
        );
        if let Some(crc) = crc {
            assert!(ctr.is_some(), "{}: E2E message without counter", m.name);
            assert_eq!((crc.start_bit % 8, crc.size), (0, 8), "{}", m.name);
            assert!(
                int_attr(&d, m, "E2ETimeoutMs") > 0,
                "{}: E2E message without timeout",
                m.name
            );
        }
    }
    // The CRC parameters are stated as network attributes, not left to defaults.
    for name in [
        "E2ECrcPoly",
        "E2ECrcInit",
        "E2ECrcXorOut",
        "E2ECrcRefIn",
        "E2ECrcRefOut",
        "E2ECrcCheck",
    ] {
        assert!(
            d.attribute_values_database.iter().any(|a| a.name == name),
            "network attribute {name} not set"
        );
    }
    // Sensor and command frames are protected, with distinct data ids.
    let ids: Vec<i64> = ["SprungSensors", "ActuatorCommand"]
        .iter()
        .map(|n| {
            int_attr(
                &d,
                d.messages.iter().find(|m| m.name == *n).unwrap(),
                "E2EDataId",
            )
        })
        .collect();
    assert!(ids[0] != 0 && ids[1] != 0 && ids[0] != ids[1]);
}
