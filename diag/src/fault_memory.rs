//! The fault memory: per DTC the ISO 14229-1 status byte (Annex D), a counter-based debounce
//! (the FaultDetectionCounter, jumping to 0 when the result turns), occurrence and aging counters and the first and most recent
//! snapshot records; operation cycles; serialisation with a checksum for the shell to persist.
//! Pure: the shell passes each live sample, starts the cycles and stores the bytes.

use serde::{Deserialize, Serialize};

use crate::description::{crc32, Condition, Description, Dtc};

/// Status bits (ISO 14229-1 D.2).
pub mod status {
    /// testFailed.
    pub const TF: u8 = 0x01;
    /// testFailedThisOperationCycle.
    pub const TFTOC: u8 = 0x02;
    /// pendingDTC.
    pub const PDTC: u8 = 0x04;
    /// confirmedDTC.
    pub const CDTC: u8 = 0x08;
    /// testNotCompletedSinceLastClear.
    pub const TNCSLC: u8 = 0x10;
    /// testFailedSinceLastClear.
    pub const TFSLC: u8 = 0x20;
    /// testNotCompletedThisOperationCycle.
    pub const TNCTOC: u8 = 0x40;
    /// warningIndicatorRequested.
    pub const WIR: u8 = 0x80;
    /// Every bit is supported (DTCStatusAvailabilityMask).
    pub const AVAILABILITY: u8 = 0xFF;
    /// After a clear, and for a DTC never tested.
    pub const CLEARED: u8 = TNCSLC | TNCTOC;
}
use status::*;

/// One DTC's stored state.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Record {
    /// The DTC.
    pub code: u32,
    /// Status byte.
    pub status: u8,
    /// FaultDetectionCounter, -128 (passed) ..= 127 (failed).
    pub fdc: i8,
    /// Failures (debounced) since the last clear, saturating.
    pub occurrences: u8,
    /// Operation cycles without a failure since it was last confirmed.
    pub aging: u8,
    /// Snapshot record 0x01: the snapshot DIDs' bytes at the first failure.
    pub first: Option<Vec<u8>>,
    /// Snapshot record 0x02: at the most recent failure.
    pub recent: Option<Vec<u8>>,
}

/// A persisted memory that cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MemoryError {
    /// Shorter than its checksum, or cut.
    #[error("fault memory truncated ({0} bytes)")]
    Truncated(usize),
    /// The checksum does not match.
    #[error("fault memory checksum {found:#010x}, expected {expected:#010x}")]
    Checksum {
        /// Stored.
        found: u32,
        /// Computed.
        expected: u32,
    },
    /// The checksum matches but the content is not a fault memory.
    #[error("fault memory unreadable: {0}")]
    Format(String),
}

#[derive(Serialize, Deserialize)]
struct Stored {
    version: u32,
    records: Vec<Record>,
}

const VERSION: u32 = 1;

/// The fault memory of the DTCs of a description.
#[derive(Debug, Clone, PartialEq)]
pub struct FaultMemory {
    dtcs: Vec<Dtc>,
    aging_cycles: u8,
    records: Vec<Record>,
    setting_on: bool,
    corrupt_at_start: bool,
    dirty: bool,
}

impl FaultMemory {
    /// An empty memory: every DTC never tested (status 0x50).
    pub fn new(desc: &Description) -> Self {
        Self {
            dtcs: desc.dtcs.clone(),
            aging_cycles: desc.fault_memory.aging_cycles,
            records: desc
                .dtcs
                .iter()
                .map(|d| Record {
                    code: d.code,
                    status: CLEARED,
                    ..Record::default()
                })
                .collect(),
            setting_on: true,
            corrupt_at_start: false,
            dirty: false,
        }
    }

    /// A memory restored from `bytes` ([`FaultMemory::to_bytes`]); records of codes the
    /// description no longer has are dropped, new codes start never tested.
    pub fn from_bytes(desc: &Description, bytes: &[u8]) -> Result<Self, MemoryError> {
        if bytes.len() < 4 {
            return Err(MemoryError::Truncated(bytes.len()));
        }
        let (body, tail) = bytes.split_at(bytes.len() - 4);
        let found = u32::from_be_bytes([tail[0], tail[1], tail[2], tail[3]]);
        let expected = crc32(body);
        if found != expected {
            return Err(MemoryError::Checksum { found, expected });
        }
        let stored: Stored =
            serde_json::from_slice(body).map_err(|e| MemoryError::Format(e.to_string()))?;
        if stored.version != VERSION {
            return Err(MemoryError::Format(format!("version {}", stored.version)));
        }
        let mut m = Self::new(desc);
        for r in stored.records {
            if let Some(slot) = m.records.iter_mut().find(|s| s.code == r.code) {
                *slot = r;
            }
        }
        Ok(m)
    }

    /// The bytes to persist: JSON, then its CRC-32 (big endian).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut b = serde_json::to_vec(&Stored {
            version: VERSION,
            records: self.records.clone(),
        })
        .expect("records serialise");
        let c = crc32(&b);
        b.extend_from_slice(&c.to_be_bytes());
        b
    }

    /// The persisted memory was corrupt at this start: its own DTC fails this cycle.
    pub fn set_corrupt_at_start(&mut self) {
        self.corrupt_at_start = true;
    }

    /// A new operation cycle (the ECU started): pending and aging from the last cycle, then
    /// testFailedThisOperationCycle cleared and testNotCompletedThisOperationCycle set.
    pub fn start_cycle(&mut self) {
        for r in &mut self.records {
            let tested = r.status & TNCTOC == 0;
            let failed = r.status & TFTOC != 0;
            if tested && !failed {
                r.status &= !PDTC;
                if r.status & CDTC != 0 {
                    r.aging = r.aging.saturating_add(1);
                    if r.aging >= self.aging_cycles {
                        r.status &= !CDTC;
                        r.aging = 0;
                        r.first = None;
                        r.recent = None;
                    }
                }
            }
            r.status = (r.status & !TFTOC) | TNCTOC;
        }
        self.dirty = true;
    }

    /// Runs every DTC's test on one live sample: `reason` the supervisor's SAFE reason (raw),
    /// `flags` the live fault flags; `snapshot` gives the snapshot DIDs' bytes. Nothing changes
    /// while DTC setting is off (0x85).
    pub fn sample(&mut self, reason: u8, flags: u16, snapshot: impl Fn() -> Vec<u8>) {
        if !self.setting_on {
            return;
        }
        for (d, r) in self.dtcs.iter().zip(self.records.iter_mut()) {
            let failed = match d.condition {
                Condition::Reason(v) => reason == v,
                Condition::Flag(b) => flags & (1 << b) != 0,
                Condition::MemoryCorrupt => self.corrupt_at_start,
            };
            let before = r.status;
            if failed {
                // Jump to 0 from the passed side, then count up (ISO 14229-1 D.6).
                r.fdc = (i16::from(r.fdc.max(0)) + i16::from(d.fail_step)).min(127) as i8;
                if r.fdc == 127 {
                    if r.status & TF == 0 {
                        // A new failure (TF 0 -> 1): counted, snapshot taken.
                        r.occurrences = r.occurrences.saturating_add(1);
                        let snap = snapshot();
                        if r.first.is_none() {
                            r.first = Some(snap.clone());
                        }
                        r.recent = Some(snap);
                    }
                    r.aging = 0;
                    r.status |= TF | TFTOC | PDTC | CDTC | TFSLC;
                    r.status &= !(TNCSLC | TNCTOC);
                    if d.warning {
                        r.status |= WIR;
                    }
                }
            } else {
                r.fdc = (i16::from(r.fdc.min(0)) - i16::from(d.pass_step)).max(-128) as i8;
                if r.fdc == -128 {
                    r.status &= !(TF | WIR | TNCSLC | TNCTOC);
                }
            }
            self.dirty |= r.status != before;
        }
    }

    /// 0x14: every DTC back to never tested, its records erased.
    pub fn clear(&mut self) {
        for r in &mut self.records {
            *r = Record {
                code: r.code,
                status: CLEARED,
                ..Record::default()
            };
        }
        self.dirty = true;
    }

    /// 0x14 for one DTC.
    pub fn clear_one(&mut self, code: u32) {
        if let Some(r) = self.records.iter_mut().find(|r| r.code == code) {
            *r = Record {
                code,
                status: CLEARED,
                ..Record::default()
            };
            self.dirty = true;
        }
    }

    /// 0x85: DTC status updates on (`true`) or frozen.
    pub fn set_dtc_setting(&mut self, on: bool) {
        self.setting_on = on;
    }

    /// Whether the status updates are on.
    pub fn dtc_setting(&self) -> bool {
        self.setting_on
    }

    /// Whether something changed that is not persisted yet.
    pub fn is_dirty(&self) -> bool {
        self.dirty
    }

    /// Whether something changed since the last [`FaultMemory::take_dirty`].
    pub fn take_dirty(&mut self) -> bool {
        std::mem::take(&mut self.dirty)
    }

    /// Every DTC with its record, in the description's order.
    pub fn iter(&self) -> impl Iterator<Item = (&Dtc, &Record)> {
        self.dtcs.iter().zip(self.records.iter())
    }

    /// The record of `code`.
    pub fn record(&self, code: u32) -> Option<&Record> {
        self.records.iter().find(|r| r.code == code)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mem() -> FaultMemory {
        FaultMemory::new(&Description::shipped().unwrap())
    }
    const TIMEOUT: u32 = 0x500100;
    const INVALID: u32 = 0x501000;

    #[test]
    fn a_sensor_timeout_sets_failed_pending_confirmed_and_the_warning_at_once() {
        let mut m = mem();
        m.start_cycle();
        m.sample(0, 0, Vec::new);
        assert_eq!(m.record(TIMEOUT).unwrap().status, 0x00); // tested, passed
        m.sample(1, 0, || vec![7]);
        let r = m.record(TIMEOUT).unwrap();
        assert_eq!(r.status, TF | TFTOC | PDTC | CDTC | TFSLC | WIR);
        assert_eq!(
            (r.occurrences, r.first.as_deref(), r.recent.as_deref()),
            (1, Some(&[7u8][..]), Some(&[7u8][..]))
        );
        m.sample(0, 0, || vec![8]);
        let r = m.record(TIMEOUT).unwrap();
        assert_eq!(
            r.status,
            TFTOC | PDTC | CDTC | TFSLC,
            "passed again: TF and WIR clear"
        );
    }

    #[test]
    fn debounce_needs_four_failed_samples_for_the_e2e_dtc() {
        let mut m = mem();
        m.start_cycle();
        for k in 0..3 {
            m.sample(0, 1 << 1, || vec![k]);
            assert_eq!(m.record(INVALID).unwrap().status & TF, 0, "sample {k}");
        }
        m.sample(0, 1 << 1, || vec![3]);
        assert_ne!(m.record(INVALID).unwrap().status & TF, 0);
        assert_eq!(m.record(INVALID).unwrap().first, Some(vec![3]));
    }

    #[test]
    fn pending_clears_after_a_clean_cycle_and_aging_erases_a_confirmed_dtc() {
        let desc = Description::shipped().unwrap();
        let mut m = FaultMemory::new(&desc);
        m.start_cycle();
        m.sample(1, 0, || vec![1]);
        m.sample(0, 0, Vec::new);
        m.start_cycle(); // failed last cycle: stays pending
        assert_ne!(m.record(TIMEOUT).unwrap().status & PDTC, 0);
        m.sample(0, 0, Vec::new);
        m.start_cycle(); // clean cycle: pending cleared, aging 1
        let r = m.record(TIMEOUT).unwrap();
        assert_eq!((r.status & PDTC, r.status & CDTC, r.aging), (0, CDTC, 1));
        for _ in 1..desc.fault_memory.aging_cycles {
            m.sample(0, 0, Vec::new);
            m.start_cycle();
        }
        let r = m.record(TIMEOUT).unwrap();
        assert_eq!((r.status & CDTC, r.first.clone()), (0, None), "aged out");
        assert_ne!(r.status & TFSLC, 0, "still failed since last clear");
    }

    #[test]
    fn a_fault_that_lasts_into_the_next_cycle_fails_that_cycle_without_a_new_occurrence() {
        let mut m = mem();
        m.start_cycle();
        m.sample(1, 0, || vec![1]);
        m.start_cycle();
        assert_eq!(m.record(TIMEOUT).unwrap().status & (TFTOC | TNCTOC), TNCTOC);
        m.sample(1, 0, || vec![2]);
        let r = m.record(TIMEOUT).unwrap();
        assert_eq!(r.status & (TF | TFTOC | TNCTOC), TF | TFTOC);
        assert_eq!((r.occurrences, r.recent.clone()), (1, Some(vec![1])));
    }

    #[test]
    fn clear_and_dtc_setting_off() {
        let mut m = mem();
        m.start_cycle();
        m.set_dtc_setting(false);
        m.sample(1, 0, Vec::new);
        assert_eq!(m.record(TIMEOUT).unwrap().status, CLEARED);
        m.set_dtc_setting(true);
        m.sample(1, 0, Vec::new);
        assert_ne!(m.record(TIMEOUT).unwrap().status & CDTC, 0);
        m.clear();
        assert!(m
            .iter()
            .all(|(_, r)| r.status == CLEARED && r.occurrences == 0));
    }

    #[test]
    fn persisted_bytes_round_trip_and_damage_is_detected() {
        let desc = Description::shipped().unwrap();
        let mut m = FaultMemory::new(&desc);
        m.start_cycle();
        m.sample(1, 0, || vec![1, 2, 3]);
        let b = m.to_bytes();
        let back = FaultMemory::from_bytes(&desc, &b).unwrap();
        assert_eq!(back.record(TIMEOUT), m.record(TIMEOUT));
        for cut in [0, 3, b.len() / 2, b.len() - 1] {
            assert!(
                FaultMemory::from_bytes(&desc, &b[..cut]).is_err(),
                "cut at {cut}"
            );
        }
        let mut flipped = b.clone();
        flipped[10] ^= 0x20;
        assert!(matches!(
            FaultMemory::from_bytes(&desc, &flipped),
            Err(MemoryError::Checksum { .. })
        ));
    }

    #[test]
    fn a_corrupt_memory_sets_its_own_dtc_for_that_cycle() {
        let mut m = mem();
        m.set_corrupt_at_start();
        m.start_cycle();
        m.sample(0, 0, Vec::new);
        assert_ne!(m.record(0x50F000).unwrap().status & CDTC, 0);
    }
}
