//! Suspension CAN protocol core: the contract of `dbc/suspension.dbc` in Rust.
//!
//! `#![no_std]` without alloc and without I/O: messages, the spec table, frames, E2E and the
//! typed views depend on embedded-can, crc and bitvec only, so the same codec can run on a
//! microcontroller. Transports live in `can-transport`, logs and the `canproto` command in
//! `can-tools`.
//!
//! # Public API
//! - [`messages`]: generated per-message structs (`messages::SprungSensors`, ...) with raw
//!   accessors (dbc-codegen), f64 `*_phys()` getters, round-to-nearest `set_*_phys()` (error
//!   when out of range) and `set_*_phys_saturating()` (clamps) setters, `*_RAW_MIN/MAX`,
//!   `SPEC: &MessageSpec`, and `messages::ALL_SPECS`.
//! - [`spec`]: [`MessageSpec`] / [`SignalSpec`] tables (id, DLC, cycle time, E2E data id,
//!   timeout, max delta counter, counter-error tolerance and recovery, CRC and counter signal;
//!   per-signal scaling, raw range, VAL_ labels, type-erased raw
//!   get/set), [`spec_by_id`], [`spec_by_name`].
//! - [`frame`]: [`CanFrame`] (Copy, id + dlc + `[u8; 8]`, implements `embedded_can::Frame`),
//!   [`RxFrame`] `{ frame, t_us }`.
//! - [`views`]: typed application view [`SensorSample`], [`Command`], [`EcuStatus`],
//!   [`EcuStats`], [`EcuLatency`], [`PlantStatus`], [`UnsprungMonitor`], enums [`EcuMode`], [`PlantState`];
//!   trait [`AppMessage`] (`SPEC`, `encode_with_counter`, `decode_unchecked`);
//!   [`Sender<T>`] (`encode(&T) -> Result<CanFrame, SignalError>`: saturates to the DBC range,
//!   fails only on NaN/inf, sets counter + CRC) and [`Receiver<T>`]
//!   (`receive(&[u8], now_us) -> Received<T>` = check result + `Option<T>` that is `Some` only
//!   for an accepted frame).
//! - [`e2e`]: [`e2e_crc`], [`e2e::spec_crc`], [`E2eSender`], pure [`E2eChecker`] (`check(data, now_us) ->
//!   CheckResult`, `status(now_us)`, `since_last_good_us(now_us)`), [`Verdict`],
//!   [`MessageStatus`], [`CheckerConfig`].
//! - [`bus_error`]: Linux CAN error frames decoded into [`BusErrorReport`]
//!   (`decode(can_id, data)`, never panics on a short payload) and the pure [`BusHealth`]
//!   tracker (`on_report(&report, now_us) -> BusEvent`, state [`BusState`], counters,
//!   `take_period_flags() -> BusFlags`); the `<linux/can/error.h>` constants in
//!   [`bus_error::linux`].
//!
//! # E2E
//! AUTOSAR E2E profile 1 style, every parameter from DBC attributes (the network comment only
//! explains them): the CRC algorithm [`messages::E2E_CRC_ALGORITHM`] from `E2ECrcPoly`,
//! `E2ECrcInit`, `E2ECrcXorOut`, `E2ECrcRefIn`, `E2ECrcRefOut` (CRC-8/SAE-J1850; `E2ECrcCheck`
//! = 0x4B on "123456789" is checked at compile time); per message the CRC signal
//! (`E2ECrcSignal`, one byte, covering `[data_id lo, data_id hi]` and every other payload byte)
//! and the alive counter (`E2ECounterSignal`, wraps at its width). The receiver
//! ([`E2eChecker`]) classifies every frame as [`Verdict`] `Ok | WrongLength | CrcError |
//! Repeated | CounterJump{by} | OutOfRange{signal}` (checked in that order; an out-of-range
//! frame changes no state). Repeated and jumped frames are rejected; after a jump the checker
//! resynchronises on the received counter. More than `E2EMaxCounterErrors` consecutive counter
//! errors make the stream `Invalid` until `E2EOkFramesToRecover` in-sequence frames (rejected
//! meanwhile, verdict `Ok`); `TimedOut` when the last accepted frame is older than
//! `E2ETimeoutMs`; the first new counter after a timeout resynchronises (a repeated counter
//! never does: a sender stuck past the timeout stays rejected). A frame is accepted when its
//! verdict is `Ok` and the stream is not recovering from `Invalid`.
//!
//! # Why a build.rs extension
//! dbc-codegen 0.4 scales in `f32` and truncates in its setters; the issue requires
//! round-to-nearest, and `f32` loses about 1 LSB of a 2 um/bit 18-bit position. It also ignores
//! the E2E attributes. build.rs therefore parses the same DBC with can-dbc and generates f64
//! accessors that go through dbc-codegen's raw setters, raw ranges, and the spec tables.
//!
// Unit tests use std (Vec, format!); the library itself is no_std and allocates nothing.
#![cfg_attr(not(test), no_std)]
#![deny(missing_docs)]

/// Messages generated from `dbc/suspension.dbc`: dbc-codegen 0.4 structs (raw accessors,
/// enums, `embedded_can::Frame`) plus this crate's build.rs extension (f64 `*_phys` getters,
/// round-to-nearest `set_*_phys` / `set_*_phys_saturating` setters, `*_RAW_MIN/MAX`, `SPEC`,
/// `ALL_SPECS`).
#[allow(missing_docs, clippy::all, clippy::pedantic)]
pub mod messages {
    include!(concat!(env!("OUT_DIR"), "/messages.rs"));
    include!(concat!(env!("OUT_DIR"), "/messages_ext.rs"));
}

pub mod bus_error;
pub mod e2e;
pub mod frame;
pub mod sender_check;
pub mod spec;
pub mod views;

pub use bus_error::{BusErrorReport, BusEvent, BusFlags, BusHealth, BusState};
pub use e2e::{
    e2e_crc, CheckResult, CheckerConfig, CheckerStats, E2eChecker, E2eSender, MessageStatus,
    Verdict,
};
pub use frame::{worst_case_frame_bits, CanFrame, RxFrame};
pub use sender_check::{SecondSenderDetector, SenderCheckConfig};
pub use spec::{spec_by_id, spec_by_name, MessageSpec, SignalError, SignalSpec};
pub use views::{
    AppMessage, Command, EcuLatency, EcuMode, EcuSafety, EcuStats, EcuStatus, PlantState,
    PlantStatus, Received, Receiver, SafetyReason, Sender, SensorSample, UnsprungMonitor,
};
