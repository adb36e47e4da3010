//! CAN error frames (Linux SocketCAN) and the controller's health, pure: no I/O, time passed in.
//!
//! - [`BusErrorReport::decode`]`(can_id, data)`: one error frame as the kernel sends it to a
//!   socket with `CAN_RAW_ERR_FILTER` set (`can_id` = `CAN_ERR_FLAG` | error classes, 8 data
//!   bytes). A short payload reads as zeros for the missing bytes; it never panics.
//! - [`BusHealth`]: the controller state (error-active, warning, passive, bus-off) and the
//!   counters a node reports (error frames, bus-off events, restarts), plus the per-status-period
//!   flags ([`BusHealth::take_period_flags`]).
//!
//! Bus-off is left only by `CAN_ERR_RESTARTED` (the driver's restart, automatic with
//! `restart-ms` or by `ip link set canX type can restart`): that is the only report the kernel
//! gives for it, and a node must not act on a bus it cannot transmit on before then.

/// Constants of `<linux/can.h>` and `<linux/can/error.h>` (uapi; values are ABI and never
/// change). Defined here because this crate is `no_std` without `libc`, and `libc` 0.2 does not
/// carry the error-class and controller-status constants anyway.
pub mod linux {
    /// `CAN_ERR_FLAG` (can.h): the can_id of an error frame has this bit set.
    pub const CAN_ERR_FLAG: u32 = 0x2000_0000;
    /// `CAN_ERR_MASK` (can.h): every error class; the error filter that accepts all.
    pub const CAN_ERR_MASK: u32 = 0x1FFF_FFFF;
    /// `CAN_ERR_DLC` (error.h): the payload length of an error frame.
    pub const CAN_ERR_DLC: usize = 8;

    /// TX timeout (by the netdevice driver).
    pub const CAN_ERR_TX_TIMEOUT: u32 = 0x0000_0001;
    /// Lost arbitration (bit in data\[0\]).
    pub const CAN_ERR_LOSTARB: u32 = 0x0000_0002;
    /// Controller problems (data\[1\]).
    pub const CAN_ERR_CRTL: u32 = 0x0000_0004;
    /// Protocol violations (data\[2..3\]).
    pub const CAN_ERR_PROT: u32 = 0x0000_0008;
    /// Transceiver status (data\[4\]).
    pub const CAN_ERR_TRX: u32 = 0x0000_0010;
    /// No ACK on transmission.
    pub const CAN_ERR_ACK: u32 = 0x0000_0020;
    /// Bus-off.
    pub const CAN_ERR_BUSOFF: u32 = 0x0000_0040;
    /// Bus error (may flood).
    pub const CAN_ERR_BUSERROR: u32 = 0x0000_0080;
    /// Controller restarted.
    pub const CAN_ERR_RESTARTED: u32 = 0x0000_0100;
    /// TX / RX error counters in data\[6\] / data\[7\].
    pub const CAN_ERR_CNT: u32 = 0x0000_0200;

    /// data\[1\]: RX buffer overflow.
    pub const CAN_ERR_CRTL_RX_OVERFLOW: u8 = 0x01;
    /// data\[1\]: TX buffer overflow.
    pub const CAN_ERR_CRTL_TX_OVERFLOW: u8 = 0x02;
    /// data\[1\]: RX errors reached the warning level.
    pub const CAN_ERR_CRTL_RX_WARNING: u8 = 0x04;
    /// data\[1\]: TX errors reached the warning level.
    pub const CAN_ERR_CRTL_TX_WARNING: u8 = 0x08;
    /// data\[1\]: error-passive (RX).
    pub const CAN_ERR_CRTL_RX_PASSIVE: u8 = 0x10;
    /// data\[1\]: error-passive (TX).
    pub const CAN_ERR_CRTL_TX_PASSIVE: u8 = 0x20;
    /// data\[1\]: back to error-active.
    pub const CAN_ERR_CRTL_ACTIVE: u8 = 0x40;
}

use linux::*;

/// Why bytes are not an error frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum BusErrorDecodeError {
    /// `CAN_ERR_FLAG` is not set in the can_id: a data or remote frame.
    #[error("can_id {0:#010x} has no CAN_ERR_FLAG: not an error frame")]
    NotAnErrorFrame(u32),
}

/// The controller's error state (ISO 11898-1 fault confinement, as the kernel reports it).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Default)]
pub enum BusState {
    /// Both error counters below 96.
    #[default]
    ErrorActive,
    /// An error counter at or above the warning level (96).
    ErrorWarning,
    /// An error counter above 127: the node may only send passive error flags.
    ErrorPassive,
    /// TX error counter above 255: the controller is off the bus until restarted.
    BusOff,
}

/// One decoded error frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BusErrorReport {
    /// Error classes: `can_id & CAN_ERR_MASK` (`linux::CAN_ERR_*`).
    pub class: u32,
    /// data\[0\]: bit of lost arbitration (with `CAN_ERR_LOSTARB`).
    pub lost_arbitration_bit: u8,
    /// data\[1\]: controller status (`linux::CAN_ERR_CRTL_*`, with `CAN_ERR_CRTL`).
    pub controller: u8,
    /// data\[2\], data\[3\]: protocol error type and location (with `CAN_ERR_PROT`).
    pub protocol: [u8; 2],
    /// data\[4\]: transceiver status (with `CAN_ERR_TRX`).
    pub transceiver: u8,
    /// data\[6\], data\[7\]: TX and RX error counters, when the frame carries them
    /// (`CAN_ERR_CNT`, or a controller-state frame with a full payload).
    pub counters: Option<(u8, u8)>,
}

impl BusErrorReport {
    /// Decodes an error frame from its SocketCAN can_id (with `CAN_ERR_FLAG`) and payload.
    pub fn decode(can_id: u32, data: &[u8]) -> Result<Self, BusErrorDecodeError> {
        if can_id & CAN_ERR_FLAG == 0 {
            return Err(BusErrorDecodeError::NotAnErrorFrame(can_id));
        }
        let class = can_id & CAN_ERR_MASK;
        let byte = |i: usize| data.get(i).copied().unwrap_or(0);
        let full = data.len() >= CAN_ERR_DLC;
        let counters =
            (full && class & (CAN_ERR_CNT | CAN_ERR_CRTL) != 0).then(|| (byte(6), byte(7)));
        Ok(Self {
            class,
            lost_arbitration_bit: byte(0),
            controller: byte(1),
            protocol: [byte(2), byte(3)],
            transceiver: byte(4),
            counters,
        })
    }

    /// The can_id and payload the kernel would send for this report (tests, injection).
    pub fn encode(&self) -> (u32, [u8; CAN_ERR_DLC]) {
        let (tec, rec) = self.counters.unwrap_or((0, 0));
        let data = [
            self.lost_arbitration_bit,
            self.controller,
            self.protocol[0],
            self.protocol[1],
            self.transceiver,
            0,
            tec,
            rec,
        ];
        (CAN_ERR_FLAG | (self.class & CAN_ERR_MASK), data)
    }

    /// A report of the given classes and controller status byte (no counters).
    pub const fn new(class: u32, controller: u8) -> Self {
        Self {
            class,
            lost_arbitration_bit: 0,
            controller,
            protocol: [0, 0],
            transceiver: 0,
            counters: None,
        }
    }

    /// Whether any of `classes` is set.
    pub fn has(&self, classes: u32) -> bool {
        self.class & classes != 0
    }

    /// The controller went bus-off.
    pub fn is_bus_off(&self) -> bool {
        self.has(CAN_ERR_BUSOFF)
    }

    /// The controller was restarted (after bus-off).
    pub fn is_restarted(&self) -> bool {
        self.has(CAN_ERR_RESTARTED)
    }

    /// The error state this report announces, if any: bus-off, or the most severe state in the
    /// controller byte (a state change down is reported the same way, e.g. passive -> warning).
    pub fn announced_state(&self) -> Option<BusState> {
        if self.is_bus_off() {
            return Some(BusState::BusOff);
        }
        if !self.has(CAN_ERR_CRTL) {
            return None;
        }
        let c = self.controller;
        if c & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE) != 0 {
            Some(BusState::ErrorPassive)
        } else if c & (CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING) != 0 {
            Some(BusState::ErrorWarning)
        } else if c & CAN_ERR_CRTL_ACTIVE != 0 {
            Some(BusState::ErrorActive)
        } else {
            None // buffer overflow or unspecified: no state change
        }
    }
}

/// What a report changed, for the node to react to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BusEvent {
    /// The state did not change (a counted error frame).
    Unchanged,
    /// The controller went bus-off now.
    BusOff,
    /// The controller was restarted: bus-off is over (state error-active).
    Restarted,
    /// Another state change (active / warning / passive).
    StateChanged(BusState),
}

/// The status flags of one period: set if the condition held at any time in it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BusFlags {
    /// Error-warning or error-passive (the DBC's `FlagErrorPassive`).
    pub error_passive: bool,
    /// Bus-off.
    pub bus_off: bool,
}

/// Tracks the controller's health from error reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BusHealth {
    state: BusState,
    error_frames: u64,
    bus_off_events: u64,
    restarts: u64,
    counters: Option<(u8, u8)>,
    last_report_us: Option<u64>,
    bus_off_since_us: Option<u64>,
    period: BusFlags,
}

impl BusHealth {
    /// Error-active, nothing seen.
    pub const fn new() -> Self {
        Self {
            state: BusState::ErrorActive,
            error_frames: 0,
            bus_off_events: 0,
            restarts: 0,
            counters: None,
            last_report_us: None,
            bus_off_since_us: None,
            period: BusFlags {
                error_passive: false,
                bus_off: false,
            },
        }
    }

    /// One error report at `now_us`.
    pub fn on_report(&mut self, r: &BusErrorReport, now_us: u64) -> BusEvent {
        self.error_frames = self.error_frames.saturating_add(1);
        self.last_report_us = Some(now_us);
        if r.counters.is_some() {
            self.counters = r.counters;
        }
        let mut event = BusEvent::Unchanged;
        if r.is_restarted() {
            self.restarts = self.restarts.saturating_add(1);
            if self.state == BusState::BusOff {
                event = BusEvent::Restarted;
            }
            self.state = BusState::ErrorActive;
            self.bus_off_since_us = None;
        }
        match r.announced_state() {
            Some(BusState::BusOff) if self.state != BusState::BusOff => {
                self.bus_off_events = self.bus_off_events.saturating_add(1);
                self.bus_off_since_us = Some(now_us);
                self.state = BusState::BusOff;
                event = BusEvent::BusOff;
            }
            // Bus-off is left only by a restart: a state byte meanwhile is stale.
            Some(_) if self.state == BusState::BusOff => {}
            Some(s) if s != self.state => {
                self.state = s;
                if event == BusEvent::Unchanged {
                    event = BusEvent::StateChanged(s);
                }
            }
            _ => {}
        }
        self.note_state();
        event
    }

    fn note_state(&mut self) {
        match self.state {
            BusState::ErrorWarning | BusState::ErrorPassive => self.period.error_passive = true,
            BusState::BusOff => self.period.bus_off = true,
            BusState::ErrorActive => {}
        }
    }

    /// Current state.
    pub fn state(&self) -> BusState {
        self.state
    }
    /// Whether the controller is bus-off now.
    pub fn is_bus_off(&self) -> bool {
        self.state == BusState::BusOff
    }
    /// Error frames received since start.
    pub fn error_frames(&self) -> u64 {
        self.error_frames
    }
    /// Bus-off events since start.
    pub fn bus_off_events(&self) -> u64 {
        self.bus_off_events
    }
    /// Controller restarts since start.
    pub fn restarts(&self) -> u64 {
        self.restarts
    }
    /// Last reported TX / RX error counters.
    pub fn error_counters(&self) -> Option<(u8, u8)> {
        self.counters
    }
    /// Time of the last report.
    pub fn last_report_us(&self) -> Option<u64> {
        self.last_report_us
    }
    /// When the current bus-off began (`None` when not bus-off).
    pub fn bus_off_since_us(&self) -> Option<u64> {
        self.bus_off_since_us
    }

    /// Flags of the running period: any state held at some time in it.
    pub fn period_flags(&self) -> BusFlags {
        self.period
    }

    /// Starts a new period (after its status frame was built); the current state belongs to
    /// it too, so a state left in the middle of the new period is still flagged.
    pub fn end_period(&mut self) {
        self.period = BusFlags::default();
        self.note_state();
    }

    /// [`BusHealth::period_flags`], then [`BusHealth::end_period`].
    pub fn take_period_flags(&mut self) -> BusFlags {
        let f = self.period_flags();
        self.end_period();
        f
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn crtl(status: u8) -> BusErrorReport {
        BusErrorReport::new(CAN_ERR_CRTL, status)
    }

    #[test]
    fn constants_match_linux_error_h() {
        // Values copied from <linux/can.h> and <linux/can/error.h> (uapi, Linux 6.x).
        assert_eq!(CAN_ERR_FLAG, 0x2000_0000);
        assert_eq!(CAN_ERR_MASK, 0x1FFF_FFFF);
        let classes = [
            CAN_ERR_TX_TIMEOUT,
            CAN_ERR_LOSTARB,
            CAN_ERR_CRTL,
            CAN_ERR_PROT,
            CAN_ERR_TRX,
            CAN_ERR_ACK,
            CAN_ERR_BUSOFF,
            CAN_ERR_BUSERROR,
            CAN_ERR_RESTARTED,
            CAN_ERR_CNT,
        ];
        for (i, c) in classes.iter().enumerate() {
            assert_eq!(*c, 1 << i);
        }
        assert_eq!(CAN_ERR_CRTL_ACTIVE, 0x40);
    }

    #[test]
    fn decode_reads_classes_status_and_counters() {
        let data = [0, CAN_ERR_CRTL_TX_PASSIVE, 0, 0, 0, 0, 130, 7];
        let r = BusErrorReport::decode(CAN_ERR_FLAG | CAN_ERR_CRTL | CAN_ERR_CNT, &data).unwrap();
        assert_eq!(r.class, CAN_ERR_CRTL | CAN_ERR_CNT);
        assert_eq!(r.controller, CAN_ERR_CRTL_TX_PASSIVE);
        assert_eq!(r.counters, Some((130, 7)));
        assert_eq!(r.announced_state(), Some(BusState::ErrorPassive));
        assert_eq!(
            r.encode(),
            (CAN_ERR_FLAG | CAN_ERR_CRTL | CAN_ERR_CNT, data)
        );
    }

    #[test]
    fn decode_refuses_a_data_frame_id() {
        assert_eq!(
            BusErrorReport::decode(0x101, &[0; 8]),
            Err(BusErrorDecodeError::NotAnErrorFrame(0x101))
        );
    }

    #[test]
    fn short_or_empty_payload_decodes_without_panic_and_without_counters() {
        let r =
            BusErrorReport::decode(CAN_ERR_FLAG | CAN_ERR_CRTL | CAN_ERR_CNT, &[0, 0x10]).unwrap();
        assert_eq!(r.announced_state(), Some(BusState::ErrorPassive));
        assert_eq!(r.counters, None);
        let r = BusErrorReport::decode(CAN_ERR_FLAG | CAN_ERR_CRTL, &[]).unwrap();
        assert_eq!(r.controller, 0);
        assert_eq!(r.announced_state(), None);
        for len in 0..=8 {
            let r = BusErrorReport::decode(CAN_ERR_FLAG | CAN_ERR_MASK, &[0xFF; 8][..len]).unwrap();
            assert!(r.is_bus_off());
        }
    }

    #[test]
    fn announced_state_takes_the_most_severe_bit_and_ignores_overflow() {
        assert_eq!(
            crtl(CAN_ERR_CRTL_RX_WARNING).announced_state(),
            Some(BusState::ErrorWarning)
        );
        assert_eq!(
            crtl(CAN_ERR_CRTL_TX_WARNING | CAN_ERR_CRTL_RX_PASSIVE).announced_state(),
            Some(BusState::ErrorPassive)
        );
        assert_eq!(
            crtl(CAN_ERR_CRTL_ACTIVE).announced_state(),
            Some(BusState::ErrorActive)
        );
        assert_eq!(crtl(CAN_ERR_CRTL_RX_OVERFLOW).announced_state(), None);
        // the controller byte means nothing without the CRTL class
        assert_eq!(
            BusErrorReport::new(CAN_ERR_PROT, CAN_ERR_CRTL_TX_PASSIVE).announced_state(),
            None
        );
    }

    #[test]
    fn health_walks_warning_passive_active_and_counts_every_frame() {
        let mut h = BusHealth::new();
        assert_eq!(
            h.on_report(&crtl(CAN_ERR_CRTL_TX_WARNING), 10),
            BusEvent::StateChanged(BusState::ErrorWarning)
        );
        assert_eq!(
            h.on_report(&crtl(CAN_ERR_CRTL_TX_PASSIVE), 20),
            BusEvent::StateChanged(BusState::ErrorPassive)
        );
        assert_eq!(
            h.on_report(&BusErrorReport::new(CAN_ERR_PROT | CAN_ERR_BUSERROR, 0), 25),
            BusEvent::Unchanged
        );
        assert_eq!(h.state(), BusState::ErrorPassive);
        assert_eq!(
            h.on_report(&crtl(CAN_ERR_CRTL_ACTIVE), 30),
            BusEvent::StateChanged(BusState::ErrorActive)
        );
        assert_eq!(h.error_frames(), 4);
        assert_eq!(h.last_report_us(), Some(30));
        assert_eq!((h.bus_off_events(), h.restarts()), (0, 0));
    }

    #[test]
    fn bus_off_holds_until_restarted_and_counts_each_event_once() {
        let mut h = BusHealth::new();
        let off = BusErrorReport::new(CAN_ERR_BUSOFF, 0);
        assert_eq!(h.on_report(&off, 100), BusEvent::BusOff);
        assert_eq!(
            h.on_report(&off, 110),
            BusEvent::Unchanged,
            "still the same event"
        );
        assert_eq!(h.bus_off_since_us(), Some(100));
        // a state byte while bus-off does not leave bus-off
        assert_eq!(
            h.on_report(&crtl(CAN_ERR_CRTL_ACTIVE), 120),
            BusEvent::Unchanged
        );
        assert!(h.is_bus_off());
        let restarted = BusErrorReport::new(CAN_ERR_RESTARTED, 0);
        assert_eq!(h.on_report(&restarted, 200), BusEvent::Restarted);
        assert_eq!(h.state(), BusState::ErrorActive);
        assert_eq!(h.bus_off_since_us(), None);
        assert_eq!(h.on_report(&off, 300), BusEvent::BusOff);
        assert_eq!(
            (h.bus_off_events(), h.restarts(), h.error_frames()),
            (2, 1, 5)
        );
    }

    #[test]
    fn period_flags_hold_a_state_seen_in_the_period_then_clear() {
        let mut h = BusHealth::new();
        assert_eq!(h.take_period_flags(), BusFlags::default());
        h.on_report(&crtl(CAN_ERR_CRTL_RX_PASSIVE), 1);
        h.on_report(&crtl(CAN_ERR_CRTL_ACTIVE), 2);
        let f = h.take_period_flags();
        assert!(
            f.error_passive && !f.bus_off,
            "passive was seen in the period"
        );
        assert_eq!(h.take_period_flags(), BusFlags::default(), "cleared");
        h.on_report(&BusErrorReport::new(CAN_ERR_BUSOFF, 0), 3);
        assert!(h.take_period_flags().bus_off);
        assert!(
            h.take_period_flags().bus_off,
            "bus-off now: set in every period"
        );
        h.on_report(&BusErrorReport::new(CAN_ERR_RESTARTED, 0), 4);
        assert!(h.take_period_flags().bus_off, "the period saw bus-off");
        assert_eq!(h.take_period_flags(), BusFlags::default());
    }
}
