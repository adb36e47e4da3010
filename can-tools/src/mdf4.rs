//! CAN frames to an ASAM MDF 4.1 bus-logging file (`canproto mdf4`).
//!
//! The file has one data group per frame type, each with one channel group (record id size 0):
//!
//! - `CAN_DataFrame` (flags: bus event | plain bus event), record of 23 bytes:
//!   `Timestamp` (f64 s at byte 0, the master), and `CAN_DataFrame` (byte array, bytes 8..23)
//!   whose components (a CN composition) are `CAN_DataFrame.BusChannel` (u8, byte 8),
//!   `.ID` (29 bits, bytes 9..13), `.IDE` (bit 7 of byte 12), `.DLC` (4 bits, byte 13),
//!   `.DataLength` (u8, byte 14) and `.DataBytes` (8 bytes, 15..23, zero-padded).
//! - `CAN_RemoteFrame`, only if the log has remote frames: the same without `DataBytes`
//!   (record of 15 bytes).
//!
//! `Timestamp` is in seconds since the header's start time, which is the first frame's
//! timestamp (ns since the Unix epoch, exact), so the absolute time of a frame is
//! `start + Timestamp` at full microsecond resolution. Each interface name of the log gets a
//! `BusChannel` number, 1, 2, .. in order of first appearance ([`Mdf4CanWriter::channels`]).
//! This is the layout asammdf's `MDF.extract_bus_logging` decodes with a DBC.
//!
//! Built on the low-level `MdfWriter` of `mdf4-rs` 0.3 (0.6 needs Rust 1.97). Its ready-made
//! `can::RawCanLogger` is not used: the channel groups it writes have flags 0 (no bus-event
//! flag) and a bare 13-byte `CAN_DataFrame` without the `.ID`/`.DataBytes` components, so
//! asammdf 8.8's `extract_bus_logging` skips them and decodes nothing (checked).

use can_protocol::frame::{id_parts, CanFrame};
use embedded_can::Frame as _;
use mdf4_rs::blocks::SourceBlock;
use mdf4_rs::writer::FileWriter;
use mdf4_rs::{DataType, DecodedValue, MdfWriter};
use thiserror::Error;

/// Channel-group flag bits (MDF 4.1 CG `cg_flags`): bus event, plain bus event.
const CG_FLAG_BUS_EVENT: u16 = 1 << 1;
const CG_FLAG_PLAIN_BUS_EVENT: u16 = 1 << 2;
/// Channel flag bit (MDF 4.1 CN `cn_flags`): bus event channel.
const CN_FLAG_BUS_EVENT: u32 = 1 << 10;
/// Offsets in the blocks written by mdf4-rs (bytes from the block start).
const HD_START_TIME_NS: u64 = 72;
const CN_LINK_NEXT: u64 = 24;
const CN_LINK_COMPOSITION: u64 = 32;
/// Bytes of one data-frame record: Timestamp (8) + BusChannel, ID, DLC, DataLength (7) + 8 data.
const DATA_RECORD_BYTES: u32 = 23;
/// Bytes of one remote-frame record: Timestamp (8) + BusChannel, ID, DLC, DataLength (7).
const REMOTE_RECORD_BYTES: u32 = 15;

/// Writing the MDF4 file failed.
#[derive(Debug, Error)]
pub enum Mdf4Error {
    /// The MDF writer (file creation, a block, I/O) failed.
    #[error("{path}: {source}")]
    Mdf {
        /// Output file.
        path: String,
        /// What mdf4-rs reported.
        source: mdf4_rs::Error,
    },
    /// More interface names than `BusChannel` (u8) can number.
    #[error("more than 255 CAN interfaces in one log")]
    TooManyChannels,
}

/// What [`Mdf4CanWriter::finish`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mdf4Summary {
    /// Data frames (the `CAN_DataFrame` group).
    pub data_frames: u64,
    /// Remote frames (the `CAN_RemoteFrame` group).
    pub remote_frames: u64,
    /// Interface names by `BusChannel` - 1.
    pub channels: Vec<String>,
    /// First frame's timestamp (us), the file's start time; `None` without frames.
    pub start_us: Option<u64>,
}

impl Mdf4Summary {
    /// All frames written.
    pub fn frames(&self) -> u64 {
        self.data_frames + self.remote_frames
    }
}

/// One frame kept in memory until [`Mdf4CanWriter::finish`] (remote frames only: rare).
struct Remote {
    ts_us: u64,
    bus: u8,
    id: u32,
    ide: bool,
    dlc: u8,
}

/// Streams CAN frames into an MDF4 bus-logging file: data frames go to the file as they come,
/// remote frames are written at [`Self::finish`]. The file is complete only after `finish`.
pub struct Mdf4CanWriter {
    w: MdfWriter<FileWriter>,
    path: String,
    bus_name: String,
    data_cg: String,
    start_us: Option<u64>,
    channels: Vec<String>,
    data_frames: u64,
    remote: Vec<Remote>,
}

/// One component of a frame channel: name suffix, data type, byte offset, bit offset, bits.
type Component = (&'static str, DataType, u32, u8, u32);

impl Mdf4CanWriter {
    /// Create `path` (truncated if it exists) with the `CAN_DataFrame` group; `bus_name`
    /// names the acquisition source (e.g. `CAN`).
    pub fn create(path: &str, bus_name: &str) -> Result<Self, Mdf4Error> {
        let mdf = |source| Mdf4Error::Mdf {
            path: path.to_string(),
            source,
        };
        let mut w = MdfWriter::new(path).map_err(mdf)?;
        w.init_mdf_file().map_err(mdf)?;
        let data_cg = add_frame_group(
            &mut w,
            "CAN_DataFrame",
            bus_name,
            &[
                ("DataLength", DataType::UnsignedIntegerLE, 14, 0, 8),
                ("DataBytes", DataType::ByteArray, 15, 0, 64),
            ],
        )
        .map_err(mdf)?;
        w.start_data_block_for_cg(&data_cg, 0).map_err(mdf)?;
        Ok(Self {
            w,
            path: path.to_string(),
            bus_name: bus_name.to_string(),
            data_cg,
            start_us: None,
            channels: Vec::new(),
            data_frames: 0,
            remote: Vec::new(),
        })
    }

    fn mdf(&self, source: mdf4_rs::Error) -> Mdf4Error {
        Mdf4Error::Mdf {
            path: self.path.clone(),
            source,
        }
    }

    /// Interface names by `BusChannel` - 1 so far.
    pub fn channels(&self) -> &[String] {
        &self.channels
    }

    fn bus_channel(&mut self, name: &str) -> Result<u8, Mdf4Error> {
        let i = match self.channels.iter().position(|c| c == name) {
            Some(i) => i,
            None => {
                self.channels.push(name.to_string());
                self.channels.len() - 1
            }
        };
        u8::try_from(i + 1).map_err(|_| Mdf4Error::TooManyChannels)
    }

    /// Seconds from the start time (the first frame's) to `ts_us`; negative for an earlier one.
    fn rel_s(&mut self, ts_us: u64) -> Result<f64, Mdf4Error> {
        let start = match self.start_us {
            Some(s) => s,
            None => {
                // start time in ns since the epoch: saturates after the year 2554
                let ns = ts_us.saturating_mul(1000);
                let hd = self
                    .w
                    .get_block_position("hd_block")
                    .ok_or_else(|| self.mdf(mdf4_rs::Error::BlockLinkError("no HD".into())))?;
                self.w
                    .update_link(hd + HD_START_TIME_NS, ns)
                    .map_err(|e| self.mdf(e))?;
                self.start_us = Some(ts_us);
                ts_us
            }
        };
        Ok((ts_us as i128 - start as i128) as f64 / 1e6)
    }

    /// Add one frame received on interface `channel` at `ts_us` (us).
    pub fn write(&mut self, ts_us: u64, channel: &str, frame: &CanFrame) -> Result<(), Mdf4Error> {
        let bus = self.bus_channel(channel)?;
        let t = self.rel_s(ts_us)?;
        let (id, ide) = id_parts(frame.id());
        let dlc = frame.dlc() as u8; // classic CAN: 0..=8
        if frame.is_remote_frame() {
            self.remote.push(Remote {
                ts_us,
                bus,
                id,
                ide,
                dlc,
            });
            return Ok(());
        }
        let mut rec = [0u8; (DATA_RECORD_BYTES - 8) as usize];
        frame_header(&mut rec, bus, id, ide, dlc);
        rec[7..7 + frame.data().len()].copy_from_slice(frame.data());
        let values = record_values(t, &rec, 6);
        self.w
            .write_record(&self.data_cg, &values)
            .map_err(|e| self.mdf(e))?;
        self.data_frames += 1;
        Ok(())
    }

    /// Close the data frames' block, write the remote frames' group (if any), flush the file.
    pub fn finish(mut self) -> Result<Mdf4Summary, Mdf4Error> {
        let data_cg = self.data_cg.clone();
        self.w
            .finish_data_block(&data_cg)
            .map_err(|e| self.mdf(e))?;
        let remote = std::mem::take(&mut self.remote);
        if !remote.is_empty() {
            let bus_name = self.bus_name.clone();
            let cg = add_frame_group(
                &mut self.w,
                "CAN_RemoteFrame",
                &bus_name,
                &[("DataLength", DataType::UnsignedIntegerLE, 14, 0, 8)],
            )
            .map_err(|e| self.mdf(e))?;
            self.w
                .start_data_block_for_cg(&cg, 0)
                .map_err(|e| self.mdf(e))?;
            for r in &remote {
                let t = self.rel_s(r.ts_us)?;
                let mut rec = [0u8; (REMOTE_RECORD_BYTES - 8) as usize];
                frame_header(&mut rec, r.bus, r.id, r.ide, r.dlc);
                let values = record_values(t, &rec, 5);
                self.w.write_record(&cg, &values).map_err(|e| self.mdf(e))?;
            }
            self.w.finish_data_block(&cg).map_err(|e| self.mdf(e))?;
        }
        self.w.finalize().map_err(|e| self.mdf(e))?;
        Ok(Mdf4Summary {
            data_frames: self.data_frames,
            remote_frames: remote.len() as u64,
            channels: self.channels,
            start_us: self.start_us,
        })
    }
}

/// BusChannel, ID (bit 31: IDE), DLC, DataLength into the first 7 bytes of a frame channel.
fn frame_header(rec: &mut [u8], bus: u8, id: u32, ide: bool, dlc: u8) {
    rec[0] = bus;
    let id_ide = id | if ide { 0x8000_0000 } else { 0 };
    rec[1..5].copy_from_slice(&id_ide.to_le_bytes());
    rec[5] = dlc;
    rec[6] = dlc; // classic CAN: data length = DLC (0..8)
}

/// Values of one record in channel order: Timestamp, the frame channel's bytes, then
/// `components` placeholders (the components overlap the frame channel's bytes, which carry
/// them; `Unknown` leaves the record as it is).
fn record_values(t_s: f64, frame_bytes: &[u8], components: usize) -> Vec<DecodedValue> {
    let mut v = Vec::with_capacity(2 + components);
    v.push(DecodedValue::Float(t_s));
    v.push(DecodedValue::ByteArray(frame_bytes.to_vec()));
    v.extend(std::iter::repeat_n(DecodedValue::Unknown, components));
    v
}

/// A new data group (mdf4-rs links it after the last one) with one channel group `name`: `Timestamp` and the frame
/// channel `name`, whose components are BusChannel, ID, IDE, DLC and then `extra`.
fn add_frame_group(
    w: &mut MdfWriter<FileWriter>,
    name: &str,
    bus_name: &str,
    extra: &[Component],
) -> Result<String, mdf4_rs::Error> {
    let record_end = extra
        .iter()
        .map(|c| c.2 + (u32::from(c.3) + c.4).div_ceil(8))
        .max()
        .unwrap_or(14);
    let cg = w.add_channel_group(None, |cg| {
        cg.flags = CG_FLAG_BUS_EVENT | CG_FLAG_PLAIN_BUS_EVENT;
        cg.path_separator = u16::from(b'.');
    })?;
    w.set_channel_group_name(&cg, name)?;
    w.set_channel_group_source(&cg, &SourceBlock::can_bus(), Some(bus_name))?;
    let time = w.add_channel(&cg, None, |ch| {
        ch.data_type = DataType::FloatLE;
        ch.name = Some("Timestamp".into());
        ch.bit_count = 64;
    })?;
    w.set_time_channel(&time)?;
    w.set_channel_unit(&time, "s")?;
    let frame = w.add_channel(&cg, Some(&time), |ch| {
        ch.data_type = DataType::ByteArray;
        ch.name = Some(name.to_string());
        ch.byte_offset = 8;
        ch.bit_count = (record_end - 8) * 8;
        ch.flags = CN_FLAG_BUS_EVENT;
    })?;
    let base: [Component; 4] = [
        ("BusChannel", DataType::UnsignedIntegerLE, 8, 0, 8),
        ("ID", DataType::UnsignedIntegerLE, 9, 0, 29),
        ("IDE", DataType::UnsignedIntegerLE, 12, 7, 1),
        ("DLC", DataType::UnsignedIntegerLE, 13, 0, 4),
    ];
    // Each component is added after the previous channel (mdf4-rs links it as the next one);
    // the first is then unlinked from the frame channel's `next` and made its composition.
    let mut prev = frame.clone();
    for (i, &(suffix, dt, byte, bit, bits)) in base.iter().chain(extra).enumerate() {
        let cn = w.add_channel(&cg, Some(&prev), |ch| {
            ch.data_type = dt;
            ch.name = Some(format!("{name}.{suffix}"));
            ch.byte_offset = byte;
            ch.bit_offset = bit;
            ch.bit_count = bits;
            ch.flags = CN_FLAG_BUS_EVENT;
        })?;
        if i == 0 {
            let pos = w
                .get_block_position(&frame)
                .ok_or_else(|| mdf4_rs::Error::BlockLinkError(frame.clone()))?;
            w.update_link(pos + CN_LINK_NEXT, 0)?;
            w.update_block_link(&frame, CN_LINK_COMPOSITION, &cn)?;
        }
        prev = cn;
    }
    Ok(cg)
}

/// A recorder of everything on a CAN interface into an MDF4 bus log, on its own thread (a
/// node's shell starts it beside its control thread, which it never touches: its own raw
/// socket receives every frame on the interface, the node's own included).
pub mod recorder {
    use super::{Mdf4CanWriter, Mdf4Error, Mdf4Summary};
    use can_transport::{BlockingRx, BlockingSocketCan};
    use std::sync::atomic::{AtomicBool, Ordering};
    use std::sync::Arc;
    use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

    /// Why the recorder did not start or stopped.
    #[derive(Debug, thiserror::Error)]
    pub enum RecordError {
        /// The interface could not be opened.
        #[error("MDF4 recording on {ifname}: {message}")]
        Open {
            /// Interface.
            ifname: String,
            /// The transport's message.
            message: String,
        },
        /// The file.
        #[error(transparent)]
        Mdf(#[from] Mdf4Error),
        /// A receive error.
        #[error("MDF4 recording on {ifname}: {message}")]
        Receive {
            /// Interface.
            ifname: String,
            /// The transport's message.
            message: String,
        },
    }

    /// Records `ifname` into `path` until `stop` is set; the thread returns the file's summary.
    /// Times are wall-clock microseconds (the file's start time is the first frame's), from the
    /// kernel's receive stamps.
    pub fn spawn(
        ifname: &str,
        path: &std::path::Path,
        stop: Arc<AtomicBool>,
    ) -> Result<std::thread::JoinHandle<Result<Mdf4Summary, RecordError>>, RecordError> {
        let epoch = Instant::now();
        let wall0_us = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_micros() as u64);
        let mut sock =
            BlockingSocketCan::open(ifname, &[], epoch).map_err(|e| RecordError::Open {
                ifname: ifname.into(),
                message: e.to_string(),
            })?;
        let mut w = Mdf4CanWriter::create(&path.display().to_string(), "CAN")?;
        let ifname = ifname.to_string();
        std::thread::Builder::new()
            .name("mdf4".into())
            .spawn(move || {
                while !stop.load(Ordering::Relaxed) {
                    match sock.recv_deadline(Instant::now() + Duration::from_millis(50)) {
                        Ok(Some(r)) => {
                            w.write(wall0_us + r.kernel_ns / 1000, &ifname, &r.rx.frame)?
                        }
                        Ok(None) => while sock.take_bus_error().is_some() {},
                        Err(e) => {
                            return Err(RecordError::Receive {
                                ifname: ifname.clone(),
                                message: e.to_string(),
                            })
                        }
                    }
                }
                Ok(w.finish()?)
            })
            .map_err(|e| RecordError::Open {
                ifname: "thread".into(),
                message: e.to_string(),
            })
    }
}
