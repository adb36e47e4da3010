//! The generated A2L read back by an independent parser (`a2lfile`, strict): no error, no
//! warning, its consistency check clean, and the parsed objects equal to the description,
//! the XCP IF_DATA included (parsed with the A2ML the file carries).

use a2lfile::{A2lFile, A2lObjectName, GenericIfData, GenericIfDataTaggedItem};
use xcp::a2l::{self, OPTIONAL_CMDS};
use xcp::Description;

fn load(desc: &Description) -> A2lFile {
    let text = a2l::generate(desc);
    let (file, log) =
        a2lfile::load_from_string(&text, None, true).unwrap_or_else(|e| panic!("{e}\n{text}"));
    for m in &log {
        eprintln!("a2lfile: {m}");
    }
    assert!(log.is_empty(), "{} warnings (above)", log.len());
    file
}

/// Tagged items called `tag` anywhere below `d`.
fn tagged<'a>(d: &'a GenericIfData, tag: &str, out: &mut Vec<&'a GenericIfDataTaggedItem>) {
    match d {
        GenericIfData::TaggedStruct(m) | GenericIfData::TaggedUnion(m) => {
            for (t, items) in m {
                for it in items {
                    if t == tag {
                        out.push(it);
                    }
                    tagged(&it.data, tag, out);
                }
            }
        }
        GenericIfData::Array(v) | GenericIfData::Sequence(v) | GenericIfData::Struct(_, _, v) => {
            v.iter().for_each(|x| tagged(x, tag, out));
        }
        GenericIfData::Block { items, .. } => items.iter().for_each(|x| tagged(x, tag, out)),
        _ => {}
    }
}

fn find<'a>(d: &'a GenericIfData, tag: &str) -> Vec<&'a GenericIfDataTaggedItem> {
    let mut out = Vec::new();
    tagged(d, tag, &mut out);
    out
}

/// The leaves of `d` in order, numbers and strings and enum names as text.
fn leaves(d: &GenericIfData, out: &mut Vec<String>) {
    match d {
        GenericIfData::UChar(_, (v, _)) => out.push(v.to_string()),
        GenericIfData::UInt(_, (v, _)) => out.push(v.to_string()),
        GenericIfData::ULong(_, (v, _)) => out.push(v.to_string()),
        GenericIfData::String(_, s) | GenericIfData::EnumItem(_, s) => out.push(s.clone()),
        GenericIfData::Array(v) | GenericIfData::Sequence(v) | GenericIfData::Struct(_, _, v) => {
            v.iter().for_each(|x| leaves(x, out));
        }
        GenericIfData::Block { items, .. } => items.iter().for_each(|x| leaves(x, out)),
        _ => {}
    }
}

fn leaves_of(d: &GenericIfData) -> Vec<String> {
    let mut out = Vec::new();
    leaves(d, &mut out);
    out
}

#[test]
fn the_generated_a2l_parses_strictly_and_matches_the_description() {
    let d = Description::shipped();
    let f = load(&d);
    assert_eq!(f.project.module.len(), 1);
    let m = &f.project.module[0];
    assert_eq!(m.get_name(), d.xcp.station);

    assert_eq!(m.measurement.len(), d.measurements.len());
    for dm in &d.measurements {
        let pm = m
            .measurement
            .get(&dm.name)
            .unwrap_or_else(|| panic!("MEASUREMENT {}", dm.name));
        assert_eq!(pm.datatype.to_string(), dm.ty.a2l(), "{}", dm.name);
        assert_eq!(
            pm.ecu_address.as_ref().map(|a| a.address),
            Some(dm.address),
            "{}",
            dm.name
        );
        assert_eq!(pm.long_identifier, dm.description, "{}", dm.name);
        assert_eq!(
            (pm.lower_limit, pm.upper_limit),
            a2l::type_limits(dm.ty),
            "{}",
            dm.name
        );
        let cm = m
            .compu_method
            .get(&pm.conversion)
            .unwrap_or_else(|| panic!("{} conversion", dm.name));
        assert_eq!(cm.unit, dm.unit, "{}", dm.name);
    }

    assert_eq!(m.characteristic.len(), d.characteristics.len());
    for dc in &d.characteristics {
        let pc = m
            .characteristic
            .get(&dc.name)
            .unwrap_or_else(|| panic!("CHARACTERISTIC {}", dc.name));
        assert_eq!(pc.address, dc.address, "{}", dc.name);
        assert_eq!(
            (pc.lower_limit, pc.upper_limit),
            (dc.min, dc.max),
            "{}",
            dc.name
        );
        let ext = pc.extended_limits.as_ref().expect("EXTENDED_LIMITS");
        assert!(
            ext.lower_limit <= dc.min && ext.upper_limit >= dc.max,
            "{}",
            dc.name
        );
        assert_eq!(
            m.record_layout
                .get(&pc.deposit)
                .and_then(|r| r.fnc_values.as_ref())
                .map(|v| v.datatype.to_string())
                .as_deref(),
            Some("FLOAT32_IEEE")
        );
        assert_eq!(
            m.compu_method.get(&pc.conversion).map(|c| c.unit.as_str()),
            Some(dc.unit.as_str()),
            "{}",
            dc.name
        );
        let state = match dc.writable {
            xcp::WritableWhile::Active => "ACTIVE",
            xcp::WritableWhile::Safe => "SAFE",
        };
        assert!(
            pc.long_identifier.contains(state),
            "{}: {}",
            dc.name,
            pc.long_identifier
        );
        let text = pc.annotation[0]
            .annotation_text
            .as_ref()
            .expect("ANNOTATION_TEXT")
            .annotation_text_list
            .join(" ");
        assert!(
            text.starts_with(state) && text.contains(&dc.key),
            "{}: {text}",
            dc.name
        );
    }
    // one method per distinct unit
    let units: std::collections::BTreeSet<&str> = d
        .measurements
        .iter()
        .map(|x| x.unit.as_str())
        .chain(d.characteristics.iter().map(|x| x.unit.as_str()))
        .collect();
    assert_eq!(m.compu_method.len(), units.len());

    let segs = &m.mod_par.as_ref().expect("MOD_PAR").memory_segment;
    let cal = segs.get("calibration").expect("calibration segment");
    assert_eq!(
        (cal.address, cal.size),
        (d.memory.calibration_base, d.calibration_size)
    );
    let meas = segs.get("measurement").expect("measurement segment");
    assert_eq!(
        (meas.address, meas.size),
        (d.memory.measurement_base, d.measurement_size)
    );
    assert!(
        cal.if_data[0].ifdata_valid,
        "segment IF_DATA matches the A2ML"
    );
    let seg = cal.if_data[0].ifdata_items.as_ref().unwrap();
    let pages: Vec<Vec<String>> = find(seg, "PAGE")
        .iter()
        .map(|p| leaves_of(&p.data))
        .collect();
    assert_eq!(pages.len(), 2, "{pages:?}");
    assert_eq!(
        pages[0][..4],
        [
            "0",
            "ECU_ACCESS_DONT_CARE",
            "XCP_READ_ACCESS_DONT_CARE",
            "XCP_WRITE_ACCESS_DONT_CARE"
        ]
    );
    assert_eq!(
        pages[1][..4],
        [
            "1",
            "ECU_ACCESS_DONT_CARE",
            "XCP_READ_ACCESS_DONT_CARE",
            "XCP_WRITE_ACCESS_NOT_ALLOWED"
        ]
    );
}

#[test]
fn the_xcp_if_data_parses_with_the_a2ml_and_carries_the_slave_parameters() {
    let d = Description::shipped();
    let f = load(&d);
    let m = &f.project.module[0];
    assert!(m.a2ml.is_some());
    assert_eq!(m.if_data.len(), 1);
    assert!(m.if_data[0].ifdata_valid, "module IF_DATA matches the A2ML");
    let x = m.if_data[0].ifdata_items.as_ref().unwrap();

    let one = |tag: &str| {
        let v = find(x, tag);
        assert_eq!(v.len(), 1, "{tag}");
        leaves_of(&v[0].data)
    };
    assert_eq!(one("CAN_ID_MASTER"), [d.xcp.master_id.to_string()]);
    assert_eq!(one("CAN_ID_SLAVE"), [d.xcp.slave_id.to_string()]);
    assert_eq!(one("BAUDRATE"), [d.xcp.bitrate.to_string()]);

    let pl = one("PROTOCOL_LAYER");
    assert_eq!(
        pl[8..],
        ["8", "8", "BYTE_ORDER_MSB_LAST", "ADDRESS_GRANULARITY_BYTE"],
        "MAX_CTO MAX_DTO, Intel, byte"
    );
    let cmds: Vec<String> = find(x, "OPTIONAL_CMD")
        .iter()
        .flat_map(|c| leaves_of(&c.data))
        .collect();
    assert_eq!(cmds, OPTIONAL_CMDS.map(|(n, _)| n.to_string()));

    let daq = one("DAQ");
    assert_eq!(
        daq[..3],
        [
            "DYNAMIC".to_string(),
            d.xcp.max_daq.to_string(),
            d.events.len().to_string()
        ]
    );
    assert_eq!(daq[6], "IDENTIFICATION_FIELD_TYPE_ABSOLUTE");
    assert_eq!(daq[8], "4", "MAX_ODT_ENTRY_SIZE_DAQ");
    assert_eq!(find(x, "PRESCALER_SUPPORTED").len(), 1);
    assert_eq!(
        one("TIMESTAMP_SUPPORTED"),
        [
            d.xcp.timestamp_ticks_us.to_string(),
            "SIZE_DWORD".into(),
            "UNIT_1US".into()
        ]
    );
    assert!(find(x, "TIMESTAMP_FIXED").is_empty());
    let events: Vec<Vec<String>> = find(x, "EVENT")
        .iter()
        .map(|e| leaves_of(&e.data))
        .collect();
    assert_eq!(events.len(), d.events.len());
    for (pe, de) in events.iter().zip(&d.events) {
        assert_eq!(pe[0], de.name);
        assert_eq!(pe[2], de.channel.to_string());
        assert_eq!(pe[3], "DAQ");
        // cycle in 1 ms units (both shipped periods are whole milliseconds)
        assert_eq!(
            (pe[5].as_str(), pe[6].as_str()),
            ((de.period_us / 1000).to_string().as_str(), "6"),
            "{}",
            de.name
        );
    }
}

#[test]
fn the_consistency_check_reports_nothing() {
    let f = load(&Description::shipped());
    let msgs = f.check();
    for m in &msgs {
        eprintln!("check: {m}");
    }
    assert!(msgs.is_empty(), "{} findings (above)", msgs.len());
}

#[test]
fn quotes_and_backslashes_in_descriptions_survive_the_round_trip() {
    let mut d = Description::shipped();
    // unescaped, `\n` would read as a newline and the final `\"` would not close the string
    let tricky = r#"Estimated "sprung" velocity in C:\new\"#;
    d.measurements[1].description = tricky.into();
    let f = load(&d);
    let pm = f.project.module[0]
        .measurement
        .get(&d.measurements[1].name)
        .unwrap();
    assert_eq!(pm.long_identifier, tricky);
}
