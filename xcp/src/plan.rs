//! A DAQ configuration as a tool sets it up, in a file: lists on named events, each ODT a list
//! of measurement names (e.g. `tests/python/scenarios/xcp-daq-1khz.toml`, which the XCP test
//! configures). Checked against the description as the slave would check it, and its
//! worst-case bus load computed as the slave computes it ([`list_load_bits_per_s`]).

use crate::description::{parse_toml, Description, DescriptionError};
use crate::slave::{list_load_bits_per_s, MAX_ODT_ENTRY_SIZE};
use serde::Deserialize;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ListToml {
    event: String,
    #[serde(default = "one")]
    prescaler: u8,
    #[serde(default)]
    timestamp: bool,
    odts: Vec<Vec<String>>,
}

fn one() -> u8 {
    1
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct PlanToml {
    list: Vec<ListToml>,
}

/// One list of a plan.
#[derive(Debug, Clone, PartialEq)]
pub struct PlannedList {
    /// Event channel.
    pub event: u16,
    /// Prescaler (>= 1).
    pub prescaler: u8,
    /// Timestamp in the first ODT.
    pub timestamp: bool,
    /// Per ODT: (measurement name, address, size).
    pub odts: Vec<Vec<(String, u32, u8)>>,
    /// Its worst-case load [bit/s].
    pub bits_per_s: f64,
}

/// A checked DAQ configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct DaqPlan {
    /// The lists, in order (DAQ list numbers 0, 1, ...).
    pub lists: Vec<PlannedList>,
}

impl DaqPlan {
    /// Parses `text` (`origin` names it in errors) against `desc`: known events and
    /// measurements, the description's DAQ limits, every ODT within one 8-byte DTO.
    pub fn parse(text: &str, origin: &str, desc: &Description) -> Result<Self, DescriptionError> {
        let raw: PlanToml = parse_toml(text, origin)?;
        let bad = |key: String, value: &dyn std::fmt::Display, allowed: &str| {
            DescriptionError::invalid(origin, key, value, allowed)
        };
        let x = &desc.xcp;
        if raw.list.is_empty() || raw.list.len() > usize::from(x.max_daq) {
            return Err(bad(
                "list".into(),
                &raw.list.len(),
                &format!("1..={} lists (xcp.max_daq)", x.max_daq),
            ));
        }
        let odts: usize = raw.list.iter().map(|l| l.odts.len()).sum();
        if odts > usize::from(x.max_odt) {
            return Err(bad(
                "list[].odts".into(),
                &odts,
                &format!("at most {} ODTs in all (xcp.max_odt)", x.max_odt),
            ));
        }
        let mut lists = Vec::new();
        for (i, l) in raw.list.into_iter().enumerate() {
            let ev = desc
                .events
                .iter()
                .find(|e| e.name == l.event)
                .ok_or_else(|| {
                    bad(
                        format!("list[{i}].event"),
                        &l.event,
                        "an event of dbc/calibration.toml",
                    )
                })?;
            if l.prescaler == 0 {
                return Err(bad(format!("list[{i}].prescaler"), &0, ">= 1"));
            }
            if l.odts.is_empty() {
                return Err(bad(format!("list[{i}].odts"), &"[]", "at least one ODT"));
            }
            let mut odts = Vec::new();
            for (k, names) in l.odts.iter().enumerate() {
                if names.is_empty() || names.len() > usize::from(x.max_odt_entries) {
                    return Err(bad(
                        format!("list[{i}].odts[{k}]"),
                        &names.len(),
                        &format!("1..={} entries (xcp.max_odt_entries)", x.max_odt_entries),
                    ));
                }
                let mut entries = Vec::new();
                for n in names {
                    let m = desc.measurement(n).ok_or_else(|| {
                        bad(
                            format!("list[{i}].odts[{k}]"),
                            n,
                            "a measurement of dbc/calibration.toml",
                        )
                    })?;
                    let size = m.ty.size() as u8;
                    debug_assert!(size <= MAX_ODT_ENTRY_SIZE);
                    entries.push((n.clone(), m.address, size));
                }
                let room = 7 - if k == 0 && l.timestamp { 4 } else { 0 };
                let bytes: usize = entries.iter().map(|e| usize::from(e.2)).sum();
                if bytes > room {
                    return Err(bad(
                        format!("list[{i}].odts[{k}]"),
                        &format!("{bytes} bytes"),
                        &format!(
                            "at most {room} data bytes (an 8-byte DTO with its PID{})",
                            if room == 3 { " and timestamp" } else { "" }
                        ),
                    ));
                }
                odts.push(entries);
            }
            let lengths = odts.iter().enumerate().map(|(k, o)| {
                1 + o.iter().map(|e| usize::from(e.2)).sum::<usize>()
                    + if k == 0 && l.timestamp { 4 } else { 0 }
            });
            let bits_per_s = list_load_bits_per_s(ev.period_us, l.prescaler, lengths);
            lists.push(PlannedList {
                event: ev.channel,
                prescaler: l.prescaler,
                timestamp: l.timestamp,
                odts,
                bits_per_s,
            });
        }
        Ok(Self { lists })
    }

    /// Worst-case load of all lists [bit/s].
    pub fn bits_per_s(&self) -> f64 {
        self.lists.iter().map(|l| l.bits_per_s).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TEST_PLAN: &str = include_str!("../../tests/python/scenarios/xcp-daq-1khz.toml");

    #[test]
    fn the_test_plan_fits_the_budget_and_names_its_load() {
        let d = Description::shipped();
        let p = DaqPlan::parse(TEST_PLAN, "xcp-daq-1khz.toml", &d).unwrap();
        // 5-byte DTO (105 bit) at 1 kHz + four 5-byte DTOs at 100 Hz
        assert_eq!(p.bits_per_s(), 105_000.0 + 4.0 * 10_500.0);
        assert!(p.bits_per_s() <= d.xcp.daq_bus_share * f64::from(d.xcp.bitrate));
    }

    #[test]
    fn an_odt_beyond_one_dto_is_refused_naming_it() {
        let d = Description::shipped();
        let t = "[[list]]\nevent = \"control\"\ntimestamp = true\nodts = [[\"cycle\"]]\n";
        let e = DaqPlan::parse(t, "p.toml", &d).unwrap_err();
        assert!(
            e.to_string()
                .contains("list[0].odts[0] = 4 bytes: at most 3 data bytes"),
            "{e}"
        );
    }
}
