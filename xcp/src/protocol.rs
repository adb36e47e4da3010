//! Protocol constants of ASAM MCD-1 XCP 1.x (command codes, packet identifiers, error codes),
//! with the standard's names.

/// Positive response packet identifier.
pub const PID_RES: u8 = 0xFF;
/// Error packet identifier.
pub const PID_ERR: u8 = 0xFE;
/// Event packet identifier.
pub const PID_EV: u8 = 0xFD;

/// Command codes.
#[allow(missing_docs)]
pub mod cmd {
    pub const CONNECT: u8 = 0xFF;
    pub const DISCONNECT: u8 = 0xFE;
    pub const GET_STATUS: u8 = 0xFD;
    pub const SYNCH: u8 = 0xFC;
    pub const GET_COMM_MODE_INFO: u8 = 0xFB;
    pub const GET_ID: u8 = 0xFA;
    pub const SET_MTA: u8 = 0xF6;
    pub const UPLOAD: u8 = 0xF5;
    pub const SHORT_UPLOAD: u8 = 0xF4;
    pub const BUILD_CHECKSUM: u8 = 0xF3;
    pub const DOWNLOAD: u8 = 0xF0;
    pub const SET_CAL_PAGE: u8 = 0xEB;
    pub const GET_CAL_PAGE: u8 = 0xEA;
    pub const COPY_CAL_PAGE: u8 = 0xE4;
    pub const SET_DAQ_PTR: u8 = 0xE2;
    pub const WRITE_DAQ: u8 = 0xE1;
    pub const SET_DAQ_LIST_MODE: u8 = 0xE0;
    pub const START_STOP_DAQ_LIST: u8 = 0xDE;
    pub const START_STOP_SYNCH: u8 = 0xDD;
    pub const GET_DAQ_CLOCK: u8 = 0xDC;
    pub const GET_DAQ_PROCESSOR_INFO: u8 = 0xDA;
    pub const GET_DAQ_RESOLUTION_INFO: u8 = 0xD9;
    pub const GET_DAQ_EVENT_INFO: u8 = 0xD7;
    pub const FREE_DAQ: u8 = 0xD6;
    pub const ALLOC_DAQ: u8 = 0xD5;
    pub const ALLOC_ODT: u8 = 0xD4;
    pub const ALLOC_ODT_ENTRY: u8 = 0xD3;
}

/// Error codes (the second byte of an error packet).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum ErrorCode {
    /// The answer to SYNCH.
    CmdSynch = 0x00,
    /// Command processor busy.
    CmdBusy = 0x10,
    /// DAQ running: the configuration cannot change.
    DaqActive = 0x11,
    /// Unknown command or not implemented optional command.
    CmdUnknown = 0x20,
    /// Command syntax invalid (length).
    CmdSyntax = 0x21,
    /// A parameter out of range (and: the validator refused a calibration value).
    OutOfRange = 0x22,
    /// The memory location is write protected (the reference page; a SAFE-only value while
    /// not SAFE).
    WriteProtected = 0x23,
    /// The memory location is not accessible (outside every mapped object).
    AccessDenied = 0x24,
    /// Selected page not available.
    PageNotValid = 0x26,
    /// Selected page mode not available.
    ModeNotValid = 0x27,
    /// Selected segment not valid.
    SegmentNotValid = 0x28,
    /// Sequence error (DAQ allocation order).
    Sequence = 0x29,
    /// DAQ configuration not valid (and: beyond the DAQ bus budget).
    DaqConfig = 0x2A,
    /// Memory overflow (DAQ allocation beyond the limits).
    MemoryOverflow = 0x30,
    /// Generic error.
    Generic = 0x31,
}

/// CONNECT resource bits.
pub const RESOURCE_CAL_PAG: u8 = 0x01;
/// CONNECT resource bits.
pub const RESOURCE_DAQ: u8 = 0x04;
/// COMM_MODE_BASIC: GET_COMM_MODE_INFO available.
pub const COMM_MODE_OPTIONAL: u8 = 0x80;
/// GET_STATUS session status: DAQ running.
pub const STATUS_DAQ_RUNNING: u8 = 0x40;
/// DAQ list mode: timestamp on.
pub const DAQ_MODE_TIMESTAMP: u8 = 0x10;
/// DAQ list mode: PID off (not supported).
pub const DAQ_MODE_PID_OFF: u8 = 0x20;
/// DAQ list mode: direction STIM (not supported).
pub const DAQ_MODE_DIRECTION_STIM: u8 = 0x02;
/// DAQ list mode: alternating (not supported).
pub const DAQ_MODE_ALTERNATING: u8 = 0x01;
/// BUILD_CHECKSUM type XCP_CRC_32.
pub const CHECKSUM_CRC_32: u8 = 0x09;
/// XCP protocol layer version (major) and transport layer version.
pub const PROTOCOL_VERSION: u8 = 0x01;
