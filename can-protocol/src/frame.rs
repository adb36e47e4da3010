//! The project's CAN frame type.

use embedded_can::{ExtendedId, Frame, Id, StandardId};

/// A classic CAN frame (data or remote), `Copy`, no heap.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct CanFrame {
    id: Id,
    dlc: u8,
    rtr: bool,
    data: [u8; 8],
}

/// A received frame with its receive time (us of the transport's clock).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RxFrame {
    /// The frame.
    pub frame: CanFrame,
    /// Receive timestamp (us): virtual time on the in-process bus, monotonic time on SocketCAN.
    pub t_us: u64,
}

/// Worst-case length in bits of a standard data frame with `s` data bytes (bit stuffing
/// included): `8s + 47 + floor((34 + 8s - 1) / 4)`.
pub const fn worst_case_frame_bits(s: u32) -> u32 {
    8 * s + 47 + (34 + 8 * s - 1) / 4
}

/// Build an `Id` from a raw value; `None` if it does not fit.
pub fn make_id(raw: u32, extended: bool) -> Option<Id> {
    if extended {
        ExtendedId::new(raw).map(Id::Extended)
    } else {
        u16::try_from(raw)
            .ok()
            .and_then(StandardId::new)
            .map(Id::Standard)
    }
}

/// Raw value and extended flag of an `Id`.
pub fn id_parts(id: Id) -> (u32, bool) {
    match id {
        Id::Standard(s) => (u32::from(s.as_raw()), false),
        Id::Extended(e) => (e.as_raw(), true),
    }
}

impl CanFrame {
    /// A data frame; `None` if `data` is longer than 8 bytes.
    pub fn new_data(id: impl Into<Id>, data: &[u8]) -> Option<Self> {
        if data.len() > 8 {
            return None;
        }
        let mut d = [0u8; 8];
        d[..data.len()].copy_from_slice(data);
        Some(Self {
            id: id.into(),
            dlc: data.len() as u8,
            rtr: false,
            data: d,
        })
    }
    /// A data frame with a standard id given as a raw value; `None` if id > 0x7FF or data > 8 bytes.
    pub fn new_standard(id: u16, data: &[u8]) -> Option<Self> {
        Self::new_data(StandardId::new(id)?, data)
    }
    /// A data frame of `dlc` zero bytes (`dlc` is clamped to 8).
    pub fn zeroed(id: impl Into<Id>, dlc: u8) -> Self {
        Self {
            id: id.into(),
            dlc: dlc.min(8),
            rtr: false,
            data: [0; 8],
        }
    }
    /// Raw identifier value (11 or 29 bits).
    pub fn raw_id(&self) -> u32 {
        id_parts(self.id).0
    }
    /// The payload bytes as a mutable slice of length DLC.
    pub fn data_mut(&mut self) -> &mut [u8] {
        &mut self.data[..usize::from(self.dlc)]
    }
}

impl core::fmt::Debug for CanFrame {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let (raw, ext) = id_parts(self.id);
        if ext {
            write!(f, "CanFrame({raw:08X}#")?;
        } else {
            write!(f, "CanFrame({raw:03X}#")?;
        }
        if self.rtr {
            write!(f, "R{})", self.dlc)
        } else {
            for b in self.data() {
                write!(f, "{b:02X}")?;
            }
            write!(f, ")")
        }
    }
}

impl Frame for CanFrame {
    fn new(id: impl Into<Id>, data: &[u8]) -> Option<Self> {
        Self::new_data(id, data)
    }
    fn new_remote(id: impl Into<Id>, dlc: usize) -> Option<Self> {
        if dlc > 8 {
            return None;
        }
        Some(Self {
            id: id.into(),
            dlc: dlc as u8,
            rtr: true,
            data: [0; 8],
        })
    }
    fn is_extended(&self) -> bool {
        matches!(self.id, Id::Extended(_))
    }
    fn is_remote_frame(&self) -> bool {
        self.rtr
    }
    fn id(&self) -> Id {
        self.id
    }
    fn dlc(&self) -> usize {
        usize::from(self.dlc)
    }
    fn data(&self) -> &[u8] {
        if self.rtr {
            &[]
        } else {
            &self.data[..usize::from(self.dlc)]
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_basics() {
        let f = CanFrame::new_standard(0x123, &[0xDE, 0xAD]).unwrap();
        assert_eq!(f.dlc(), 2);
        assert_eq!(f.data(), &[0xDE, 0xAD]);
        assert_eq!(f.raw_id(), 0x123);
        assert!(!f.is_extended());
        assert!(CanFrame::new_standard(0x800, &[]).is_none());
        assert!(CanFrame::new_standard(0x1, &[0; 9]).is_none());
        let r = CanFrame::new_remote(StandardId::new(0x10).unwrap(), 3).unwrap();
        assert!(r.is_remote_frame());
        assert_eq!(r.data(), &[] as &[u8]);
        assert_eq!(format!("{f:?}"), "CanFrame(123#DEAD)");
    }
}
