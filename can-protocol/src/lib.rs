//! Suspension CAN protocol: the contract of `dbc/suspension.dbc` in Rust.
//!
//! # Public API
//! - [`messages`]: generated per-message structs (`messages::SprungSensors`, ...) with raw
//!   accessors (dbc-codegen), f64 `*_phys()` getters, round-to-nearest `set_*_phys()` (error
//!   when out of range) and `set_*_phys_saturating()` (clamps) setters, `*_RAW_MIN/MAX`,
//!   `SPEC: &MessageSpec`, and `messages::ALL_SPECS`.
//! - [`spec`]: [`MessageSpec`] / [`SignalSpec`] tables (id, DLC, cycle time, E2E data id,
//!   timeout, max delta counter; per-signal scaling, raw range, VAL_ labels, type-erased raw
//!   get/set), [`spec_by_id`], [`spec_by_name`].
//! - [`frame`]: [`CanFrame`] (Copy, id + dlc + `[u8; 8]`, implements `embedded_can::Frame`),
//!   [`RxFrame`] `{ frame, t_us }`.
//! - [`views`]: typed application view [`SensorSample`], [`Command`], [`EcuStatus`],
//!   [`EcuStats`], [`PlantStatus`], [`UnsprungMonitor`], enums [`EcuMode`], [`PlantState`];
//!   trait [`AppMessage`] (`SPEC`, `encode_with_counter`, `decode_unchecked`);
//!   [`Sender<T>`] (`encode(&T) -> Result<CanFrame, SignalError>`: saturates to the DBC range,
//!   fails only on NaN/inf, sets counter + CRC) and [`Receiver<T>`]
//!   (`receive(&[u8], now_us) -> Received<T>` = check result + `Option<T>` that is `Some` only
//!   for an accepted frame).
//! - [`e2e`]: [`e2e_crc`], [`E2eSender`], pure [`E2eChecker`] (`check(data, now_us) ->
//!   CheckResult`, `status(now_us)`, `since_last_good_us(now_us)`), [`Verdict`],
//!   [`MessageStatus`], [`CheckerConfig`].
//! - [`transport`]: [`CanTx`] (`try_send`, never blocks, `TxError::QueueFull`), [`CanRx`]
//!   (`recv_until(deadline) -> Result<Option<RxFrame>, RxError>`), [`TxStats`].
//! - [`inproc`]: [`InprocBus`] / [`Endpoint`] (implements `CanTx`, `CanRx` and
//!   `embedded_can::nb::Can`), [`FaultConfig`], [`BusConfig`] (lockstep or realtime clock).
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

pub mod candump;
pub mod e2e;
pub mod frame;
pub mod inproc;
pub mod socketcan_transport;
pub mod spec;
pub mod tools;
pub mod transport;
pub mod views;

pub use e2e::{
    e2e_crc, CheckResult, CheckerConfig, CheckerStats, E2eChecker, E2eSender, MessageStatus,
    Verdict,
};
pub use frame::{CanFrame, RxFrame};
pub use inproc::{
    BusClock, BusConfig, Endpoint, EndpointId, EndpointStats, FaultConfig, InprocBus,
};
pub use socketcan_transport::{OpenError, SocketCanTransport, SocketStats};
pub use spec::{spec_by_id, spec_by_name, MessageSpec, SignalError, SignalSpec};
pub use transport::{CanRx, CanTx, RxError, TxError, TxStats};
pub use views::{
    AppMessage, Command, EcuMode, EcuStats, EcuStatus, PlantState, PlantStatus, Received, Receiver,
    Sender, SensorSample, UnsprungMonitor,
};
