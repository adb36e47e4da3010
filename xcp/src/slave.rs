//! The XCP slave: command packets (CTO) in, response packets out; DAQ packets (DTO) out when
//! the shell fires an event with the latest measurement image. Time is passed in; the shell
//! owns the socket and the clock.
//!
//! The address space is virtual ([`crate::description`]): the measurement image, two
//! calibration pages, and read-only identification strings (GET_ID, event names). Every
//! access must lie inside mapped objects, else ERR_ACCESS_DENIED; nothing reaches raw memory.
//! A calibration write (DOWNLOAD, SET_CAL_PAGE, COPY_CAL_PAGE) goes through [`Calibrate`]:
//! the page changes only if the ECU accepts the values, so a refused value changes nothing.

use crate::description::{Characteristic, Description};
use crate::protocol::{cmd, ErrorCode, *};
use can_protocol::worst_case_frame_bits;

/// Why the ECU refused calibration values.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Refusal {
    /// The configuration validator refused them (range, discrete-time stability): the reason.
    Invalid(String),
    /// A value that may change only in SAFE, while the supervisor is not SAFE.
    NotSafe,
    /// The control loop did not take them in time.
    Busy,
}

impl Refusal {
    /// The XCP error code it is answered with.
    pub const fn code(&self) -> ErrorCode {
        match self {
            Self::Invalid(_) => ErrorCode::OutOfRange,
            Self::NotSafe => ErrorCode::WriteProtected,
            Self::Busy => ErrorCode::CmdBusy,
        }
    }
}

/// The ECU side of calibration.
pub trait Calibrate {
    /// Checks the whole page `values` (one per characteristic, in order); with `apply`, makes
    /// them the values the control loop runs with (between two cycles). On `Err` nothing changed.
    fn calibrate(&mut self, values: &[f32], apply: bool) -> Result<(), Refusal>;
}

/// Segment 0's pages.
const WORKING_PAGE: u8 = 0;
const REFERENCE_PAGE: u8 = 1;
/// Largest ODT entry [bytes] (GET_DAQ_RESOLUTION_INFO).
pub const MAX_ODT_ENTRY_SIZE: u8 = 4;
/// Timestamp bytes in the first ODT of a list with timestamps.
const TIMESTAMP_BYTES: usize = 4;
/// XCP on CAN: 8-byte CTO and DTO.
const MAX_CTO: usize = 8;
const MAX_DTO: usize = 8;
/// Where the read-only strings live: the GET_ID name, then the event names.
const INFO_BASE: u32 = 0xFFFF_0000;
const INFO_STRIDE: u32 = 0x100;

#[derive(Debug, Clone, Copy, PartialEq)]
struct OdtEntry {
    address: u32,
    size: u8,
}

#[derive(Debug, Clone, Default, PartialEq)]
struct Odt {
    entries: Vec<Option<OdtEntry>>,
}

impl Odt {
    fn data_bytes(&self) -> usize {
        self.entries
            .iter()
            .flatten()
            .map(|e| usize::from(e.size))
            .sum()
    }
}

#[derive(Debug, Clone, Default, PartialEq)]
struct DaqList {
    odts: Vec<Odt>,
    first_pid: u8,
    event: Option<u16>,
    prescaler: u8,
    timestamp: bool,
    selected: bool,
    running: bool,
    prescale_count: u8,
}

impl DaqList {
    /// DTO lengths of one event [bytes], PID and timestamp included.
    fn dto_lengths(&self) -> impl Iterator<Item = usize> + '_ {
        self.odts.iter().enumerate().map(|(i, o)| {
            1 + o.data_bytes()
                + if i == 0 && self.timestamp {
                    TIMESTAMP_BYTES
                } else {
                    0
                }
        })
    }
}

/// Where the DAQ allocation sequence stands (FREE_DAQ, ALLOC_DAQ, ALLOC_ODT, ALLOC_ODT_ENTRY).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum AllocStage {
    Freed,
    Daq,
    Odt,
    Entry,
}

/// DAQ transmission counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DaqCounters {
    /// Events fired.
    pub events: u64,
    /// DTOs handed to the transport.
    pub dtos: u64,
    /// DTOs the transport refused (counted, not retried: DAQ degrades, the loop does not wait).
    pub failed: u64,
}

/// The slave.
#[derive(Debug, Clone)]
pub struct XcpSlave {
    desc: Description,
    connected: bool,
    mta: u32,
    measurements: Vec<u8>,
    pages: [Vec<u8>; 2],
    ecu_page: u8,
    xcp_page: u8,
    lists: Vec<DaqList>,
    stage: AllocStage,
    daq_ptr: Option<(usize, usize, usize)>,
    counters: DaqCounters,
    refused_load: Option<f64>,
}

type Reply = Result<Vec<u8>, ErrorCode>;

fn le16(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}
fn le32(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}
fn need(cto: &[u8], len: usize) -> Result<(), ErrorCode> {
    if cto.len() < len {
        Err(ErrorCode::CmdSyntax)
    } else {
        Ok(())
    }
}

/// What an address range is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Area {
    Measurement,
    Calibration,
    Info,
}

impl XcpSlave {
    /// A disconnected slave; both calibration pages hold `initial` (one value per
    /// characteristic, the configuration the ECU started with).
    pub fn new(desc: Description, initial: &[f32]) -> Self {
        let mut page = vec![0u8; desc.calibration_size as usize];
        for (c, v) in desc.characteristics.iter().zip(initial) {
            let at = (c.address - desc.memory.calibration_base) as usize;
            page[at..at + 4].copy_from_slice(&v.to_le_bytes());
        }
        Self {
            measurements: vec![0; desc.measurement_size as usize],
            pages: [page.clone(), page],
            desc,
            connected: false,
            mta: 0,
            ecu_page: WORKING_PAGE,
            xcp_page: WORKING_PAGE,
            lists: Vec::new(),
            stage: AllocStage::Freed,
            daq_ptr: None,
            counters: DaqCounters::default(),
            refused_load: None,
        }
    }

    /// The description.
    pub fn description(&self) -> &Description {
        &self.desc
    }

    /// Whether a master is connected.
    pub fn is_connected(&self) -> bool {
        self.connected
    }

    /// DAQ counters since start.
    pub fn counters(&self) -> DaqCounters {
        self.counters
    }

    /// Whether any DAQ list runs.
    pub fn daq_running(&self) -> bool {
        self.lists.iter().any(|l| l.running)
    }

    /// The values of page `page` (0 working, 1 reference), one per characteristic.
    pub fn page_values(&self, page: u8) -> Vec<f32> {
        let p = &self.pages[usize::from(page.min(1))];
        self.desc
            .characteristics
            .iter()
            .map(|c| {
                let at = (c.address - self.desc.memory.calibration_base) as usize;
                f32::from_le_bytes([p[at], p[at + 1], p[at + 2], p[at + 3]])
            })
            .collect()
    }

    /// Sets the working page to `values` (one per characteristic, in order): the running
    /// values changed through another tool (a diagnostic write), so an upload shows them.
    pub fn set_working_values(&mut self, values: &[f32]) {
        let page = &mut self.pages[usize::from(WORKING_PAGE)];
        for (c, v) in self.desc.characteristics.iter().zip(values) {
            let at = (c.address - self.desc.memory.calibration_base) as usize;
            page[at..at + 4].copy_from_slice(&v.to_le_bytes());
        }
    }

    /// The page the ECU runs with.
    pub fn ecu_page(&self) -> u8 {
        self.ecu_page
    }

    /// Replaces the measurement image (`measurement_size` bytes, as
    /// [`Description::encode_measurements`] writes it).
    pub fn set_measurements(&mut self, image: &[u8]) {
        let n = self.measurements.len().min(image.len());
        self.measurements[..n].copy_from_slice(&image[..n]);
    }

    /// Worst-case bus load of the running DAQ lists [bit/s].
    pub fn daq_bits_per_s(&self) -> f64 {
        self.load_of(|l| l.running)
    }

    /// The DAQ budget [bit/s]: `daq_bus_share` of the bit rate.
    pub fn daq_budget_bits_per_s(&self) -> f64 {
        self.desc.xcp.daq_bus_share * f64::from(self.desc.xcp.bitrate)
    }

    fn load_of(&self, running: impl Fn(&DaqList) -> bool) -> f64 {
        self.lists
            .iter()
            .filter(|l| running(l))
            .filter_map(|l| {
                let ev = self.desc.events.get(usize::from(l.event?))?;
                Some(list_load_bits_per_s(
                    ev.period_us,
                    l.prescaler,
                    l.dto_lengths(),
                ))
            })
            .sum()
    }

    /// One command packet; `None` when nothing is to be answered (any command but CONNECT
    /// while disconnected, an empty packet).
    pub fn command(&mut self, cto: &[u8], cal: &mut dyn Calibrate, now_us: u64) -> Option<Vec<u8>> {
        let &code = cto.first()?;
        if !self.connected && code != cmd::CONNECT {
            return None;
        }
        let reply = if cto.len() > MAX_CTO {
            Err(ErrorCode::CmdSyntax)
        } else {
            self.dispatch(code, cto, cal, now_us)
        };
        Some(match reply {
            Ok(r) => r,
            Err(e) => vec![PID_ERR, e as u8],
        })
    }

    fn dispatch(&mut self, code: u8, c: &[u8], cal: &mut dyn Calibrate, now_us: u64) -> Reply {
        match code {
            cmd::CONNECT => {
                need(c, 2)?;
                if c[1] > 1 {
                    return Err(ErrorCode::OutOfRange);
                }
                self.connected = true;
                let dto = (MAX_DTO as u16).to_le_bytes();
                Ok(vec![
                    PID_RES,
                    RESOURCE_CAL_PAG | RESOURCE_DAQ,
                    COMM_MODE_OPTIONAL, // Intel byte order, byte granularity, no block mode
                    MAX_CTO as u8,
                    dto[0],
                    dto[1],
                    PROTOCOL_VERSION,
                    PROTOCOL_VERSION,
                ])
            }
            cmd::DISCONNECT => {
                self.connected = false;
                for l in &mut self.lists {
                    l.running = false;
                    l.selected = false;
                }
                Ok(vec![PID_RES])
            }
            cmd::GET_STATUS => {
                let status = if self.daq_running() {
                    STATUS_DAQ_RUNNING
                } else {
                    0
                };
                Ok(vec![PID_RES, status, 0, 0, 0, 0])
            }
            cmd::SYNCH => Err(ErrorCode::CmdSynch),
            cmd::GET_COMM_MODE_INFO => Ok(vec![PID_RES, 0, 0, 0, 0, 0, 0, PROTOCOL_VERSION]),
            cmd::GET_ID => {
                need(c, 2)?;
                let len = if c[1] == 1 {
                    self.desc.xcp.station.len() as u32
                } else {
                    0
                };
                self.mta = INFO_BASE;
                let mut r = vec![PID_RES, 0, 0, 0];
                r.extend_from_slice(&len.to_le_bytes());
                Ok(r)
            }
            cmd::SET_MTA => {
                need(c, 8)?;
                if c[3] != 0 {
                    return Err(ErrorCode::OutOfRange);
                }
                self.mta = le32(c, 4);
                Ok(vec![PID_RES])
            }
            cmd::UPLOAD => {
                need(c, 2)?;
                let data = self.read(self.mta, c[1])?;
                self.mta = self.mta.wrapping_add(u32::from(c[1]));
                Ok([&[PID_RES][..], &data].concat())
            }
            cmd::SHORT_UPLOAD => {
                need(c, 8)?;
                if c[3] != 0 {
                    return Err(ErrorCode::OutOfRange);
                }
                let addr = le32(c, 4);
                let data = self.read(addr, c[1])?;
                self.mta = addr.wrapping_add(u32::from(c[1]));
                Ok([&[PID_RES][..], &data].concat())
            }
            cmd::BUILD_CHECKSUM => {
                need(c, 8)?;
                let size = le32(c, 4);
                if size == 0
                    || size > 0x1_0000
                    || !self.mapped(self.mta, size).is_some_and(|a| a != Area::Info)
                {
                    return Err(if size == 0 || size > 0x1_0000 {
                        ErrorCode::OutOfRange
                    } else {
                        ErrorCode::AccessDenied
                    });
                }
                let bytes: Vec<u8> = (0..size).map(|i| self.byte(self.mta + i)).collect();
                let crc = crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC).checksum(&bytes);
                let mut r = vec![PID_RES, CHECKSUM_CRC_32, 0, 0];
                r.extend_from_slice(&crc.to_le_bytes());
                Ok(r)
            }
            cmd::DOWNLOAD => self.download(c, cal),
            cmd::GET_CAL_PAGE => {
                need(c, 3)?;
                if c[2] != 0 {
                    return Err(ErrorCode::SegmentNotValid);
                }
                let page = match c[1] {
                    0x01 => self.ecu_page,
                    0x02 => self.xcp_page,
                    _ => return Err(ErrorCode::ModeNotValid),
                };
                Ok(vec![PID_RES, 0, 0, page])
            }
            cmd::SET_CAL_PAGE => {
                need(c, 4)?;
                let (mode, seg, page) = (c[1], c[2], c[3]);
                if mode & 0x03 == 0 || mode & !0x83 != 0 {
                    return Err(ErrorCode::ModeNotValid);
                }
                if seg != 0 && mode & 0x80 == 0 {
                    return Err(ErrorCode::SegmentNotValid);
                }
                if page > REFERENCE_PAGE {
                    return Err(ErrorCode::PageNotValid);
                }
                if mode & 0x01 != 0 && page != self.ecu_page {
                    let values = self.page_values(page);
                    cal.calibrate(&values, true).map_err(|r| r.code())?;
                    self.ecu_page = page;
                }
                if mode & 0x02 != 0 {
                    self.xcp_page = page;
                }
                Ok(vec![PID_RES])
            }
            cmd::COPY_CAL_PAGE => {
                need(c, 5)?;
                let (src_seg, src, dst_seg, dst) = (c[1], c[2], c[3], c[4]);
                if src_seg != 0 || dst_seg != 0 {
                    return Err(ErrorCode::SegmentNotValid);
                }
                if src > REFERENCE_PAGE || dst > REFERENCE_PAGE {
                    return Err(ErrorCode::PageNotValid);
                }
                if dst == REFERENCE_PAGE {
                    return Err(ErrorCode::WriteProtected);
                }
                if src != dst {
                    let values = self.page_values(src);
                    cal.calibrate(&values, dst == self.ecu_page)
                        .map_err(|r| r.code())?;
                    self.pages[usize::from(dst)] = self.pages[usize::from(src)].clone();
                }
                Ok(vec![PID_RES])
            }
            cmd::GET_DAQ_CLOCK => {
                let ts = self.timestamp(now_us);
                let mut r = vec![PID_RES, 0, 0, 0];
                r.extend_from_slice(&ts.to_le_bytes());
                Ok(r)
            }
            cmd::GET_DAQ_PROCESSOR_INFO => {
                // dynamic configuration, prescaler, timestamps; absolute ODT numbers as PIDs
                let max = self.desc.xcp.max_daq.to_le_bytes();
                let ev = (self.desc.events.len() as u16).to_le_bytes();
                Ok(vec![PID_RES, 0x13, max[0], max[1], ev[0], ev[1], 0, 0x00])
            }
            cmd::GET_DAQ_RESOLUTION_INFO => {
                let ticks = self.desc.xcp.timestamp_ticks_us.to_le_bytes();
                // timestamp mode: 4 bytes, unit 1 us (0x3 << 4), not fixed
                Ok(vec![
                    PID_RES,
                    1,
                    MAX_ODT_ENTRY_SIZE,
                    1,
                    0,
                    0x34,
                    ticks[0],
                    ticks[1],
                ])
            }
            cmd::GET_DAQ_EVENT_INFO => {
                need(c, 4)?;
                let i = usize::from(le16(c, 2));
                let ev = self.desc.events.get(i).ok_or(ErrorCode::OutOfRange)?;
                let (cycle, unit) = time_cycle(ev.period_us);
                self.mta = INFO_BASE + INFO_STRIDE * (i as u32 + 1);
                Ok(vec![
                    PID_RES,
                    0x04,
                    0xFF,
                    ev.name.len() as u8,
                    cycle,
                    unit,
                    0,
                ])
            }
            cmd::FREE_DAQ => {
                self.no_daq_running()?;
                self.lists.clear();
                self.daq_ptr = None;
                self.stage = AllocStage::Freed;
                Ok(vec![PID_RES])
            }
            cmd::ALLOC_DAQ => {
                need(c, 4)?;
                self.no_daq_running()?;
                if self.stage != AllocStage::Freed {
                    return Err(ErrorCode::Sequence);
                }
                let n = le16(c, 2);
                if n > self.desc.xcp.max_daq {
                    return Err(ErrorCode::MemoryOverflow);
                }
                self.lists = vec![
                    DaqList {
                        prescaler: 1,
                        ..DaqList::default()
                    };
                    usize::from(n)
                ];
                self.stage = AllocStage::Daq;
                self.daq_ptr = None;
                Ok(vec![PID_RES])
            }
            cmd::ALLOC_ODT => {
                need(c, 5)?;
                self.no_daq_running()?;
                if !matches!(self.stage, AllocStage::Daq | AllocStage::Odt) {
                    return Err(ErrorCode::Sequence);
                }
                let (daq, n) = (usize::from(le16(c, 2)), usize::from(c[4]));
                let total: usize = self.lists.iter().map(|l| l.odts.len()).sum();
                let list = self.lists.get(daq).ok_or(ErrorCode::OutOfRange)?;
                if !list.odts.is_empty() {
                    return Err(ErrorCode::Sequence);
                }
                if total + n > usize::from(self.desc.xcp.max_odt) {
                    return Err(ErrorCode::MemoryOverflow);
                }
                self.lists[daq].odts = vec![Odt::default(); n];
                let mut pid = 0u8;
                for l in &mut self.lists {
                    l.first_pid = pid;
                    pid += l.odts.len() as u8;
                }
                self.stage = AllocStage::Odt;
                self.daq_ptr = None;
                Ok(vec![PID_RES])
            }
            cmd::ALLOC_ODT_ENTRY => {
                need(c, 6)?;
                self.no_daq_running()?;
                if !matches!(self.stage, AllocStage::Odt | AllocStage::Entry) {
                    return Err(ErrorCode::Sequence);
                }
                let (daq, odt, n) = (
                    usize::from(le16(c, 2)),
                    usize::from(c[4]),
                    usize::from(c[5]),
                );
                let o = self
                    .lists
                    .get_mut(daq)
                    .and_then(|l| l.odts.get_mut(odt))
                    .ok_or(ErrorCode::OutOfRange)?;
                if n > usize::from(self.desc.xcp.max_odt_entries) {
                    return Err(ErrorCode::MemoryOverflow);
                }
                o.entries = vec![None; n];
                self.stage = AllocStage::Entry;
                self.daq_ptr = None;
                Ok(vec![PID_RES])
            }
            cmd::SET_DAQ_PTR => {
                need(c, 6)?;
                let (daq, odt, entry) = (
                    usize::from(le16(c, 2)),
                    usize::from(c[4]),
                    usize::from(c[5]),
                );
                let l = self.lists.get(daq).ok_or(ErrorCode::OutOfRange)?;
                if l.running {
                    return Err(ErrorCode::DaqActive);
                }
                l.odts
                    .get(odt)
                    .and_then(|o| o.entries.get(entry))
                    .ok_or(ErrorCode::OutOfRange)?;
                self.daq_ptr = Some((daq, odt, entry));
                Ok(vec![PID_RES])
            }
            cmd::WRITE_DAQ => {
                need(c, 8)?;
                let (daq, odt, entry) = self.daq_ptr.ok_or(ErrorCode::Sequence)?;
                let (bit, size, ext, address) = (c[1], c[2], c[3], le32(c, 4));
                if bit != 0xFF || ext != 0 || size == 0 || size > MAX_ODT_ENTRY_SIZE {
                    return Err(ErrorCode::OutOfRange);
                }
                if self.mapped(address, u32::from(size)) != Some(Area::Measurement) {
                    return Err(ErrorCode::AccessDenied);
                }
                // the pointer is checked again: an allocation since SET_DAQ_PTR may have
                // changed the lists under it
                let l = self.lists.get_mut(daq).ok_or(ErrorCode::Sequence)?;
                if l.running {
                    return Err(ErrorCode::DaqActive);
                }
                let o = l.odts.get_mut(odt).ok_or(ErrorCode::Sequence)?;
                let old = o
                    .entries
                    .get(entry)
                    .ok_or(ErrorCode::Sequence)?
                    .map_or(0, |e| usize::from(e.size));
                if o.data_bytes() - old + usize::from(size) > MAX_DTO - 1 {
                    return Err(ErrorCode::DaqConfig);
                }
                o.entries[entry] = Some(OdtEntry { address, size });
                // the pointer moves to the next entry (none past the last)
                self.daq_ptr = (entry + 1 < o.entries.len()).then_some((daq, odt, entry + 1));
                Ok(vec![PID_RES])
            }
            cmd::SET_DAQ_LIST_MODE => {
                need(c, 8)?;
                let (mode, daq, event, prescaler) =
                    (c[1], usize::from(le16(c, 2)), le16(c, 4), c[6]);
                let n_events = self.desc.events.len();
                let l = self.lists.get_mut(daq).ok_or(ErrorCode::OutOfRange)?;
                if l.running {
                    return Err(ErrorCode::DaqActive);
                }
                if mode & (DAQ_MODE_PID_OFF | DAQ_MODE_DIRECTION_STIM | DAQ_MODE_ALTERNATING) != 0
                    || usize::from(event) >= n_events
                    || prescaler == 0
                {
                    return Err(ErrorCode::OutOfRange);
                }
                l.timestamp = mode & DAQ_MODE_TIMESTAMP != 0;
                l.event = Some(event);
                l.prescaler = prescaler;
                Ok(vec![PID_RES])
            }
            cmd::START_STOP_DAQ_LIST => {
                need(c, 4)?;
                let (mode, daq) = (c[1], usize::from(le16(c, 2)));
                if mode > 2 {
                    return Err(ErrorCode::OutOfRange);
                }
                let l = self.lists.get(daq).ok_or(ErrorCode::OutOfRange)?;
                let first_pid = l.first_pid;
                match mode {
                    0 => self.lists[daq].running = false,
                    1 => {
                        self.check_startable(&[daq])?;
                        self.lists[daq].running = true;
                        self.lists[daq].prescale_count = 0;
                    }
                    _ => {
                        self.check_startable(&[daq])?;
                        self.lists[daq].selected = true;
                    }
                }
                Ok(vec![PID_RES, first_pid])
            }
            cmd::START_STOP_SYNCH => {
                need(c, 2)?;
                match c[1] {
                    0 => self.lists.iter_mut().for_each(|l| l.running = false),
                    1 => {
                        let sel: Vec<usize> = (0..self.lists.len())
                            .filter(|&i| self.lists[i].selected)
                            .collect();
                        self.check_startable(&sel)?;
                        for &i in &sel {
                            self.lists[i].running = true;
                            self.lists[i].prescale_count = 0;
                        }
                    }
                    2 => self
                        .lists
                        .iter_mut()
                        .filter(|l| l.selected)
                        .for_each(|l| l.running = false),
                    _ => return Err(ErrorCode::OutOfRange),
                }
                self.lists.iter_mut().for_each(|l| l.selected = false);
                Ok(vec![PID_RES])
            }
            _ => Err(ErrorCode::CmdUnknown),
        }
    }

    fn no_daq_running(&self) -> Result<(), ErrorCode> {
        if self.daq_running() {
            Err(ErrorCode::DaqActive)
        } else {
            Ok(())
        }
    }

    /// Every list of `start` configured (event, every entry written, the first ODT fits its
    /// timestamp) and the running lists with them within the DAQ bus budget.
    fn check_startable(&mut self, start: &[usize]) -> Result<(), ErrorCode> {
        for &i in start {
            let l = &self.lists[i];
            if l.event.is_none()
                || l.odts.is_empty()
                || l.odts
                    .iter()
                    .any(|o| o.entries.is_empty() || o.entries.iter().any(Option::is_none))
                || l.dto_lengths().any(|n| n > MAX_DTO)
            {
                return Err(ErrorCode::DaqConfig);
            }
        }
        let load = self.load_if_started(start);
        if load > self.daq_budget_bits_per_s() {
            self.refused_load = Some(load);
            return Err(ErrorCode::DaqConfig);
        }
        Ok(())
    }

    /// The worst-case DAQ load [bit/s] of the last start refused for the bus budget, taken
    /// (the shell logs it: an error packet has no room for the figure).
    pub fn take_refused_load(&mut self) -> Option<f64> {
        self.refused_load.take()
    }

    /// Worst-case load [bit/s] that the running lists plus the lists in `start` would take;
    /// the figure a refused start names.
    pub fn load_if_started(&self, start: &[usize]) -> f64 {
        self.load_of(|l| l.running)
            + start
                .iter()
                .filter(|&&i| self.lists.get(i).is_some_and(|l| !l.running))
                .map(|&i| {
                    let l = &self.lists[i];
                    self.load_of(|x| std::ptr::eq(x, l))
                })
                .sum::<f64>()
    }

    fn download(&mut self, c: &[u8], cal: &mut dyn Calibrate) -> Reply {
        need(c, 2)?;
        let n = c[1];
        if n == 0 || usize::from(n) > MAX_CTO - 2 {
            return Err(ErrorCode::OutOfRange);
        }
        need(c, 2 + usize::from(n))?;
        match self.mapped(self.mta, u32::from(n)) {
            None => return Err(ErrorCode::AccessDenied),
            Some(Area::Measurement | Area::Info) => return Err(ErrorCode::WriteProtected),
            Some(Area::Calibration) => {}
        }
        if self.xcp_page != WORKING_PAGE {
            return Err(ErrorCode::WriteProtected);
        }
        let base = self.desc.memory.calibration_base;
        let first = (self.mta - base) / Characteristic::SIZE;
        if !(self.mta - base).is_multiple_of(Characteristic::SIZE)
            || !u32::from(n).is_multiple_of(Characteristic::SIZE)
        {
            return Err(ErrorCode::OutOfRange); // no partly written value
        }
        let mut values = self.page_values(WORKING_PAGE);
        for (k, chunk) in c[2..2 + usize::from(n)].chunks(4).enumerate() {
            let v = f32::from_le_bytes([chunk[0], chunk[1], chunk[2], chunk[3]]);
            if !v.is_finite() {
                return Err(ErrorCode::OutOfRange);
            }
            values[first as usize + k] = v;
        }
        cal.calibrate(&values, self.ecu_page == WORKING_PAGE)
            .map_err(|r| r.code())?;
        let at = (self.mta - base) as usize;
        self.pages[usize::from(WORKING_PAGE)][at..at + usize::from(n)]
            .copy_from_slice(&c[2..2 + usize::from(n)]);
        self.mta += u32::from(n);
        Ok(vec![PID_RES])
    }

    /// Whether `[addr, addr + len)` is covered by mapped objects of one area.
    fn mapped(&self, addr: u32, len: u32) -> Option<Area> {
        let end = u64::from(addr) + u64::from(len);
        let mut pos = u64::from(addr);
        let mut area = None;
        while pos < end {
            let (a, obj_end) = self.object_at(pos as u32)?;
            if area.is_some_and(|x| x != a) {
                return None;
            }
            area = Some(a);
            pos = obj_end;
        }
        area
    }

    /// The area and end address of the object containing `addr`.
    fn object_at(&self, addr: u32) -> Option<(Area, u64)> {
        let a = u64::from(addr);
        let inside =
            |start: u32, size: u32| a >= u64::from(start) && a < u64::from(start) + u64::from(size);
        if let Some(m) = self
            .desc
            .measurements
            .iter()
            .find(|m| inside(m.address, m.ty.size()))
        {
            return Some((
                Area::Measurement,
                u64::from(m.address) + u64::from(m.ty.size()),
            ));
        }
        if let Some(c) = self
            .desc
            .characteristics
            .iter()
            .find(|c| inside(c.address, Characteristic::SIZE))
        {
            return Some((
                Area::Calibration,
                u64::from(c.address) + u64::from(Characteristic::SIZE),
            ));
        }
        self.info_string(addr)
            .map(|(start, s)| (Area::Info, u64::from(start) + s.len() as u64))
    }

    fn info_string(&self, addr: u32) -> Option<(u32, &str)> {
        let strings = std::iter::once(self.desc.xcp.station.as_str())
            .chain(self.desc.events.iter().map(|e| e.name.as_str()));
        strings.enumerate().find_map(|(i, s)| {
            let start = INFO_BASE + INFO_STRIDE * i as u32;
            (addr >= start && u64::from(addr) < u64::from(start) + s.len() as u64)
                .then_some((start, s))
        })
    }

    /// One mapped byte (the caller checked the mapping).
    fn byte(&self, addr: u32) -> u8 {
        let d = &self.desc;
        if addr >= d.memory.measurement_base
            && addr < d.memory.measurement_base + d.measurement_size
        {
            return self.measurements[(addr - d.memory.measurement_base) as usize];
        }
        if addr >= d.memory.calibration_base
            && addr < d.memory.calibration_base + d.calibration_size
        {
            return self.pages[usize::from(self.xcp_page)]
                [(addr - d.memory.calibration_base) as usize];
        }
        self.info_string(addr)
            .map_or(0, |(start, s)| s.as_bytes()[(addr - start) as usize])
    }

    fn read(&self, addr: u32, n: u8) -> Result<Vec<u8>, ErrorCode> {
        if n == 0 || usize::from(n) > MAX_CTO - 1 {
            return Err(ErrorCode::OutOfRange);
        }
        self.mapped(addr, u32::from(n))
            .ok_or(ErrorCode::AccessDenied)?;
        Ok((0..u32::from(n)).map(|i| self.byte(addr + i)).collect())
    }

    fn timestamp(&self, now_us: u64) -> u32 {
        (now_us / u64::from(self.desc.xcp.timestamp_ticks_us)) as u32
    }

    /// Event `channel` fired at `now_us` on the measurement image set last: every running
    /// list on it (after its prescaler) is sent, one DTO per ODT, through `send` (false: the
    /// transport refused it, counted in [`DaqCounters::failed`]).
    pub fn fire_event(&mut self, channel: u16, now_us: u64, send: &mut dyn FnMut(&[u8]) -> bool) {
        if !self.connected {
            return;
        }
        self.counters.events += 1;
        let ts = self.timestamp(now_us).to_le_bytes();
        let mut dto = [0u8; MAX_DTO];
        for li in 0..self.lists.len() {
            let l = &mut self.lists[li];
            if !l.running || l.event != Some(channel) {
                continue;
            }
            l.prescale_count += 1;
            if l.prescale_count < l.prescaler {
                continue;
            }
            l.prescale_count = 0;
            let l = &self.lists[li];
            for (oi, odt) in l.odts.iter().enumerate() {
                dto[0] = l.first_pid + oi as u8;
                let mut n = 1;
                if oi == 0 && l.timestamp {
                    dto[1..5].copy_from_slice(&ts);
                    n = 5;
                }
                for e in odt.entries.iter().flatten() {
                    for k in 0..u32::from(e.size) {
                        dto[n] = self.byte(e.address + k);
                        n += 1;
                    }
                }
                if send(&dto[..n]) {
                    self.counters.dtos += 1;
                } else {
                    self.counters.failed += 1;
                }
            }
        }
    }
}

/// Worst-case bus load [bit/s] of one DAQ list: DTOs of `dto_lengths` bytes (PID and
/// timestamp included) each at worst-case bit stuffing, on an event every `period_us`, sent
/// every `prescaler`-th time. The slave's budget check and `canproto busload --daq` use it.
pub fn list_load_bits_per_s(
    period_us: u64,
    prescaler: u8,
    dto_lengths: impl Iterator<Item = usize>,
) -> f64 {
    let per_s = 1e6 / (period_us as f64 * f64::from(prescaler.max(1)));
    let bits: u32 = dto_lengths.map(|n| worst_case_frame_bits(n as u32)).sum();
    per_s * f64::from(bits)
}

/// GET_DAQ_EVENT_INFO's time cycle and unit (6 = 1 ms, 3 = 1 us) for a period.
pub fn time_cycle(period_us: u64) -> (u8, u8) {
    if period_us.is_multiple_of(1000) && period_us / 1000 <= 255 {
        ((period_us / 1000) as u8, 6)
    } else {
        (period_us.min(255) as u8, 3)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Accepts values whose first characteristic (S) is at most 50, records what it applied.
    #[derive(Default)]
    struct Ecu {
        applied: Vec<Vec<f32>>,
    }
    impl Calibrate for Ecu {
        fn calibrate(&mut self, values: &[f32], apply: bool) -> Result<(), Refusal> {
            if values[0] > 50.0 {
                return Err(Refusal::Invalid("S too large".into()));
            }
            if apply {
                self.applied.push(values.to_vec());
            }
            Ok(())
        }
    }

    fn slave() -> (XcpSlave, Ecu) {
        let d = Description::shipped();
        let init: Vec<f32> = (0..d.characteristics.len())
            .map(|i| i as f32 + 1.0)
            .collect();
        let mut s = XcpSlave::new(d, &init);
        let mut e = Ecu::default();
        assert_eq!(
            s.command(&[cmd::CONNECT, 0], &mut e, 0).unwrap()[0],
            PID_RES
        );
        (s, e)
    }

    fn run(s: &mut XcpSlave, e: &mut Ecu, c: &[u8]) -> Vec<u8> {
        s.command(c, e, 0).expect("an answer")
    }

    fn set_mta(s: &mut XcpSlave, e: &mut Ecu, a: u32) {
        let b = a.to_le_bytes();
        assert_eq!(
            run(s, e, &[cmd::SET_MTA, 0, 0, 0, b[0], b[1], b[2], b[3]]),
            [PID_RES]
        );
    }

    #[test]
    fn a_disconnected_slave_answers_only_connect() {
        let d = Description::shipped();
        let mut s = XcpSlave::new(d, &[0.0; 8]);
        let mut e = Ecu::default();
        assert_eq!(s.command(&[cmd::GET_STATUS], &mut e, 0), None);
        let r = s.command(&[cmd::CONNECT, 0], &mut e, 0).unwrap();
        assert_eq!(r, [PID_RES, 0x05, 0x80, 8, 8, 0, 1, 1]);
    }

    #[test]
    fn get_id_then_upload_reads_the_station_name() {
        let (mut s, mut e) = slave();
        let r = run(&mut s, &mut e, &[cmd::GET_ID, 1]);
        assert_eq!(r[..4], [PID_RES, 0, 0, 0]);
        assert_eq!(le32(&r, 4), 14);
        let a = run(&mut s, &mut e, &[cmd::UPLOAD, 7]);
        let b = run(&mut s, &mut e, &[cmd::UPLOAD, 7]);
        assert_eq!([&a[1..], &b[1..]].concat(), b"suspension_ecu");
        // one byte past the name is not mapped
        assert_eq!(
            run(&mut s, &mut e, &[cmd::UPLOAD, 1]),
            [PID_ERR, ErrorCode::AccessDenied as u8]
        );
    }

    #[test]
    fn unknown_short_and_unmapped_commands_get_their_error_codes() {
        let (mut s, mut e) = slave();
        assert_eq!(run(&mut s, &mut e, &[0xC0]), [PID_ERR, 0x20]);
        assert_eq!(run(&mut s, &mut e, &[cmd::SET_MTA, 0, 0]), [PID_ERR, 0x21]);
        assert_eq!(
            run(&mut s, &mut e, &[cmd::SHORT_UPLOAD, 4, 0, 0, 0, 0, 0, 0]),
            [PID_ERR, 0x24]
        );
        assert_eq!(run(&mut s, &mut e, &[cmd::UPLOAD, 8]), [PID_ERR, 0x22]);
        assert_eq!(run(&mut s, &mut e, &[cmd::SYNCH]), [PID_ERR, 0x00]);
    }

    #[test]
    fn a_refused_download_changes_nothing_and_an_accepted_one_is_applied() {
        let (mut s, mut e) = slave();
        let base = s.description().memory.calibration_base;
        set_mta(&mut s, &mut e, base);
        let v = 60.0f32.to_le_bytes();
        assert_eq!(
            run(&mut s, &mut e, &[cmd::DOWNLOAD, 4, v[0], v[1], v[2], v[3]]),
            [PID_ERR, 0x22]
        );
        assert_eq!(s.page_values(0)[0], 1.0);
        let mut other = s.clone();
        let mut vals = other.page_values(0);
        vals[0] = 3.25;
        other.set_working_values(&vals);
        assert_eq!(
            (other.page_values(0)[0], other.page_values(1)[0]),
            (3.25, 1.0)
        );
        assert!(e.applied.is_empty());
        let v = 7.5f32.to_le_bytes();
        assert_eq!(
            run(&mut s, &mut e, &[cmd::DOWNLOAD, 4, v[0], v[1], v[2], v[3]]),
            [PID_RES]
        );
        assert_eq!(s.page_values(0)[0], 7.5);
        assert_eq!(e.applied.last().unwrap()[0], 7.5);
        // half a value, NaN, a measurement: refused, unchanged
        set_mta(&mut s, &mut e, base);
        assert_eq!(
            run(&mut s, &mut e, &[cmd::DOWNLOAD, 2, 0, 0]),
            [PID_ERR, 0x22]
        );
        let nan = f32::NAN.to_le_bytes();
        assert_eq!(
            run(
                &mut s,
                &mut e,
                &[cmd::DOWNLOAD, 4, nan[0], nan[1], nan[2], nan[3]]
            ),
            [PID_ERR, 0x22]
        );
        let mb = s.description().memory.measurement_base;
        set_mta(&mut s, &mut e, mb);
        assert_eq!(
            run(&mut s, &mut e, &[cmd::DOWNLOAD, 4, 0, 0, 0, 0]),
            [PID_ERR, 0x23]
        );
        assert_eq!(s.page_values(0)[0], 7.5);
        assert_eq!(e.applied.len(), 1);
    }

    #[test]
    fn the_reference_page_is_read_only_and_switching_to_it_applies_its_values() {
        let (mut s, mut e) = slave();
        let base = s.description().memory.calibration_base;
        set_mta(&mut s, &mut e, base);
        let v = 9.0f32.to_le_bytes();
        run(&mut s, &mut e, &[cmd::DOWNLOAD, 4, v[0], v[1], v[2], v[3]]);
        assert_eq!(
            run(&mut s, &mut e, &[cmd::COPY_CAL_PAGE, 0, 0, 0, 1]),
            [PID_ERR, 0x23]
        );
        assert_eq!(
            run(&mut s, &mut e, &[cmd::SET_CAL_PAGE, 0x03, 0, 1]),
            [PID_RES]
        );
        assert_eq!(
            e.applied.last().unwrap()[0],
            1.0,
            "the reference value runs"
        );
        assert_eq!(
            run(&mut s, &mut e, &[cmd::GET_CAL_PAGE, 0x01, 0]),
            [PID_RES, 0, 0, 1]
        );
        set_mta(&mut s, &mut e, base);
        assert_eq!(
            run(&mut s, &mut e, &[cmd::DOWNLOAD, 4, v[0], v[1], v[2], v[3]]),
            [PID_ERR, 0x23]
        );
        assert_eq!(
            run(
                &mut s,
                &mut e,
                &[
                    cmd::SHORT_UPLOAD,
                    4,
                    0,
                    0,
                    base as u8,
                    (base >> 8) as u8,
                    (base >> 16) as u8,
                    0
                ]
            )[1..],
            1.0f32.to_le_bytes()
        );
        assert_eq!(
            run(&mut s, &mut e, &[cmd::SET_CAL_PAGE, 0x03, 0, 2]),
            [PID_ERR, 0x26]
        );
    }

    /// FREE_DAQ, one list of `odts` ODTs on event 0 with `entries` entries of 4 bytes each
    /// (the f32 measurements from x1_hat on), mode with timestamp.
    fn configure(s: &mut XcpSlave, e: &mut Ecu, odts: u8, entries: u8, prescaler: u8) -> Vec<u8> {
        assert_eq!(run(s, e, &[cmd::FREE_DAQ]), [PID_RES]);
        assert_eq!(run(s, e, &[cmd::ALLOC_DAQ, 0, 1, 0]), [PID_RES]);
        let r = run(s, e, &[cmd::ALLOC_ODT, 0, 0, 0, odts]);
        if r != [PID_RES] {
            return r;
        }
        let base = s.description().memory.measurement_base;
        for o in 0..odts {
            assert_eq!(
                run(s, e, &[cmd::ALLOC_ODT_ENTRY, 0, 0, 0, o, entries]),
                [PID_RES]
            );
        }
        for o in 0..odts {
            assert_eq!(run(s, e, &[cmd::SET_DAQ_PTR, 0, 0, 0, o, 0]), [PID_RES]);
            for k in 0..entries {
                let a = (base + 4 * u32::from(k)).to_le_bytes();
                let r = run(
                    s,
                    e,
                    &[
                        cmd::WRITE_DAQ,
                        0xFF,
                        if o == 0 { 2 } else { 4 },
                        0,
                        a[0],
                        a[1],
                        a[2],
                        a[3],
                    ],
                );
                if r != [PID_RES] {
                    return r;
                }
            }
        }
        run(
            s,
            e,
            &[
                cmd::SET_DAQ_LIST_MODE,
                DAQ_MODE_TIMESTAMP,
                0,
                0,
                0,
                0,
                prescaler,
                0,
            ],
        )
    }

    #[test]
    fn a_daq_list_sends_one_dto_per_odt_with_pid_timestamp_and_values() {
        let (mut s, mut e) = slave();
        assert_eq!(configure(&mut s, &mut e, 2, 1, 2), [PID_RES]);
        assert_eq!(
            run(&mut s, &mut e, &[cmd::START_STOP_DAQ_LIST, 1, 0, 0]),
            [PID_RES, 0]
        );
        let d = s.description().clone();
        let mut img = vec![0u8; d.measurement_size as usize];
        let mut values = vec![0.0; d.measurements.len()];
        values[0] = 1.5;
        d.encode_measurements(&values, &mut img);
        s.set_measurements(&img);
        let mut got = Vec::new();
        for t in [1000u64, 2000, 3000, 4000] {
            s.fire_event(0, t, &mut |f: &[u8]| {
                got.push(f.to_vec());
                true
            });
        }
        // prescaler 2: events 2 and 4 sent; ODT 0 = PID, timestamp, 2 bytes; ODT 1 = PID, 4 bytes
        assert_eq!(got.len(), 4);
        assert_eq!(got[0][..5], [0, 0xD0, 0x07, 0, 0]);
        assert_eq!(got[0][5..], 1.5f32.to_le_bytes()[..2]);
        assert_eq!(got[1], [&[1u8][..], &1.5f32.to_le_bytes()].concat());
        assert_eq!(s.counters().dtos, 4);
        s.fire_event(0, 5000, &mut |_: &[u8]| false);
        s.fire_event(0, 6000, &mut |_: &[u8]| false);
        assert_eq!(s.counters().failed, 2);
        // running: the configuration cannot change
        assert_eq!(run(&mut s, &mut e, &[cmd::FREE_DAQ]), [PID_ERR, 0x11]);
        assert_eq!(
            run(&mut s, &mut e, &[cmd::GET_STATUS])[1],
            STATUS_DAQ_RUNNING
        );
    }

    #[test]
    fn daq_allocation_beyond_the_limits_or_out_of_sequence_is_refused() {
        let (mut s, mut e) = slave();
        let max_odt = s.description().xcp.max_odt;
        assert_eq!(
            run(&mut s, &mut e, &[cmd::ALLOC_ODT, 0, 0, 0, 1]),
            [PID_ERR, 0x29]
        );
        assert_eq!(run(&mut s, &mut e, &[cmd::FREE_DAQ]), [PID_RES]);
        assert_eq!(
            run(&mut s, &mut e, &[cmd::ALLOC_DAQ, 0, 200, 0]),
            [PID_ERR, 0x30]
        );
        assert_eq!(
            configure(&mut s, &mut e, max_odt + 1, 1, 1),
            [PID_ERR, 0x30]
        );
        assert_eq!(
            run(&mut s, &mut e, &[cmd::ALLOC_ODT_ENTRY, 0, 0, 0, 0, 8]),
            [PID_ERR, 0x29]
        );
        // entries that overflow an 8-byte DTO, an entry outside every measurement
        assert_eq!(configure(&mut s, &mut e, 1, 2, 1), [PID_RES]);
        assert_eq!(
            run(&mut s, &mut e, &[cmd::SET_DAQ_PTR, 0, 0, 0, 0, 0]),
            [PID_RES]
        );
        assert_eq!(
            run(&mut s, &mut e, &[cmd::WRITE_DAQ, 0xFF, 4, 0, 0, 0, 0, 0]),
            [PID_ERR, 0x24]
        );
        // with the timestamp, 2 + 4 data bytes do not fit the first DTO: refused at start
        let base = s.description().memory.measurement_base.to_le_bytes();
        let next = (s.description().memory.measurement_base + 4).to_le_bytes();
        run(&mut s, &mut e, &[cmd::SET_DAQ_PTR, 0, 0, 0, 0, 0]);
        run(
            &mut s,
            &mut e,
            &[
                cmd::WRITE_DAQ,
                0xFF,
                4,
                0,
                base[0],
                base[1],
                base[2],
                base[3],
            ],
        );
        run(
            &mut s,
            &mut e,
            &[
                cmd::WRITE_DAQ,
                0xFF,
                2,
                0,
                next[0],
                next[1],
                next[2],
                next[3],
            ],
        );
        assert_eq!(
            run(&mut s, &mut e, &[cmd::START_STOP_DAQ_LIST, 1, 0, 0]),
            [PID_ERR, 0x2A]
        );
        assert!(!s.daq_running());
    }

    #[test]
    fn write_daq_after_a_reallocation_under_the_pointer_is_a_sequence_error() {
        // found by the xcp_slave fuzz target: SET_DAQ_PTR, then ALLOC_ODT_ENTRY shrank the ODT
        let (mut s, mut e) = slave();
        run(&mut s, &mut e, &[cmd::FREE_DAQ]);
        run(&mut s, &mut e, &[cmd::ALLOC_DAQ, 0, 1, 0]);
        run(&mut s, &mut e, &[cmd::ALLOC_ODT, 0, 0, 0, 1]);
        run(&mut s, &mut e, &[cmd::ALLOC_ODT_ENTRY, 0, 0, 0, 0, 2]);
        assert_eq!(
            run(&mut s, &mut e, &[cmd::SET_DAQ_PTR, 0, 0, 0, 0, 1]),
            [PID_RES]
        );
        assert_eq!(
            run(&mut s, &mut e, &[cmd::ALLOC_ODT_ENTRY, 0, 0, 0, 0, 0]),
            [PID_RES]
        );
        let a = s.description().memory.measurement_base.to_le_bytes();
        assert_eq!(
            run(
                &mut s,
                &mut e,
                &[cmd::WRITE_DAQ, 0xFF, 4, 0, a[0], a[1], a[2], a[3]]
            ),
            [PID_ERR, ErrorCode::Sequence as u8]
        );
    }

    #[test]
    fn a_daq_configuration_beyond_the_bus_budget_is_refused() {
        let (mut s, mut e) = slave();
        // 16 ODTs every 1 ms: 16 x ~130 bit x 1000/s ~ 2 Mbit/s, far above 30 % of 500 kbit/s
        let max_odt = s.description().xcp.max_odt;
        assert_eq!(configure(&mut s, &mut e, max_odt, 1, 1), [PID_RES]);
        let over = s.load_if_started(&[0]);
        assert!(over > s.daq_budget_bits_per_s(), "{over}");
        assert_eq!(
            run(&mut s, &mut e, &[cmd::START_STOP_DAQ_LIST, 1, 0, 0]),
            [PID_ERR, 0x2A]
        );
        assert_eq!(
            s.take_refused_load(),
            Some(over),
            "the figure the shell logs"
        );
        // the same every 20th cycle fits (16 DTOs of 5-7 bytes, 100-119 bit, at 50/s)
        assert_eq!(configure(&mut s, &mut e, max_odt, 1, 20), [PID_RES]);
        assert_eq!(
            run(&mut s, &mut e, &[cmd::START_STOP_DAQ_LIST, 1, 0, 0]),
            [PID_RES, 0]
        );
        assert!(s.daq_bits_per_s() <= s.daq_budget_bits_per_s());
    }
}
