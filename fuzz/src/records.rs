//! The input format of the frame-sequence targets (`frame_decode`, `ecu_node`, `plant_node`):
//! records read from the fuzzer's bytes, and the same records written from a candump capture
//! (`fuzz/seeds/captures/`) to seed their corpora.
//!
//! ```text
//! record   := head:u8 dt:u16le body
//! dt       := bit 15 clear: receive time dt us after the previous record's time;
//!             bit 15 set: a stamp (dt & 0x7fff) us *before* it (a backdated or reordered
//!             stamp; the timeline itself does not go back)
//! head     := kind (bits 0-1) | lag (bits 2-7, processing delay after receipt, 64 us units)
//! kind 0   := a frame as given:          id:u16le len:u8 data[len % 9]
//! kind 1   := a frame a correct sender protects (the target writes counter and CRC):  same body
//! kind 2   := time passes (no body)
//! kind 3   := a CAN error report:        class:u16le data[8]
//! id       := bit 15 set: the 29-bit id (id & 0x7fff); else the 11-bit id (id & 0x7ff)
//! ```
//! A record cut short by the end of the input ends the sequence. Written by hand: a fixed
//! byte layout is what lets a real capture become a seed (`arbitrary`'s layout is not stable).

use can_protocol::frame::{id_parts, make_id, CanFrame};
use can_protocol::BusErrorReport;
use can_tools::candump::LogEntry;
use embedded_can::Frame as _;

/// What one record asks the target to do.
#[derive(Debug, Clone, Copy)]
pub enum Event {
    /// A received frame; `protect`: the target writes counter and CRC as a correct sender.
    Frame {
        /// The frame as received.
        frame: CanFrame,
        /// Whether to protect it first.
        protect: bool,
    },
    /// Only time passes.
    Tick,
    /// The controller reports an error.
    BusError(BusErrorReport),
}

/// One record: its time against the previous one, the processing delay, the event.
#[derive(Debug, Clone, Copy)]
pub struct Record {
    /// Receive time after the previous record's [us] (0 when `back_us` is set).
    pub dt_us: u64,
    /// Receive stamp this much before the previous record's time [us]; the timeline stays.
    pub back_us: u64,
    /// Processing time after receipt [us] (a stale frame when above the node's limit).
    pub lag_us: u64,
    /// The event.
    pub event: Event,
}

/// The SocketCAN error-frame flag (`CAN_ERR_FLAG`).
const CAN_ERR_FLAG: u32 = 0x2000_0000;

/// Reads records until the input runs out.
pub fn parse(mut data: &[u8]) -> Vec<Record> {
    let mut out = Vec::new();
    while let Some(r) = next(&mut data) {
        out.push(r);
    }
    out
}

fn take<'a>(data: &mut &'a [u8], n: usize) -> Option<&'a [u8]> {
    if data.len() < n {
        return None;
    }
    let (head, rest) = data.split_at(n);
    *data = rest;
    Some(head)
}

fn next(data: &mut &[u8]) -> Option<Record> {
    let h = take(data, 3)?;
    let (head, dt) = (h[0], u16::from_le_bytes([h[1], h[2]]));
    let (dt_us, back_us) = if dt & 0x8000 != 0 {
        (0, u64::from(dt & 0x7fff))
    } else {
        (u64::from(dt), 0)
    };
    let lag_us = u64::from(head >> 2) * 64;
    let event = match head & 3 {
        kind @ (0 | 1) => {
            let b = take(data, 3)?;
            let raw = u16::from_le_bytes([b[0], b[1]]);
            let len = usize::from(b[2]) % 9;
            let payload = take(data, len)?;
            let id = if raw & 0x8000 != 0 {
                make_id(u32::from(raw & 0x7fff), true)
            } else {
                make_id(u32::from(raw & 0x7ff), false)
            }?;
            Event::Frame {
                frame: CanFrame::new_data(id, payload)?,
                protect: kind == 1,
            }
        }
        2 => Event::Tick,
        _ => {
            let b = take(data, 10)?;
            let class = u32::from(u16::from_le_bytes([b[0], b[1]]));
            Event::BusError(BusErrorReport::decode(CAN_ERR_FLAG | class, &b[2..]).ok()?)
        }
    };
    Some(Record {
        dt_us,
        back_us,
        lag_us,
        event,
    })
}

/// The records of a capture's data frames on `channel`, as received (kind 0, no lag), with the
/// capture's own spacing (clamped to 32,767 us); remote frames are left out.
pub fn from_capture(entries: &[LogEntry], channel: &str) -> Vec<u8> {
    let mut out = Vec::new();
    let mut last: Option<u64> = None;
    for e in entries.iter().filter(|e| e.channel == channel) {
        if e.frame.is_remote_frame() {
            continue;
        }
        let dt = last
            .map_or(0, |t| e.timestamp_us.saturating_sub(t))
            .min(0x7fff) as u16;
        last = Some(e.timestamp_us);
        let (raw, extended) = id_parts(e.frame.id());
        let id = if extended {
            if raw > 0x7fff {
                continue; // beyond the format's 15 bits of extended id
            }
            raw as u16 | 0x8000
        } else {
            raw as u16
        };
        out.push(0);
        out.extend_from_slice(&dt.to_le_bytes());
        out.extend_from_slice(&id.to_le_bytes());
        out.push(e.frame.dlc() as u8);
        out.extend_from_slice(e.frame.data());
    }
    out
}
