//! The suspension ECU's diagnostic server: UDS (ISO 14229-1) requests in, responses out, with
//! time passed in (sans-IO, like the nodes). The transport (ISO-TP, ISO 15765-2) is the
//! shell's: the kernel's `can-isotp` socket in the ECU binary.
//!
//! Everything diagnostic is declared in `dbc/diagnostics.toml` ([`Description`]): the ISO-TP
//! ids, the sessions, the timing and every data identifier; the server reads its DIDs from a
//! [`LiveData`] snapshot the shell refreshes from the control thread's telemetry.
//!
//! Services: 0x10 DiagnosticSessionControl (default, extended; the S3 timeout returns
//! to default), 0x3E TesterPresent (with suppressPosRspMsgIndicationBit), 0x22
//! ReadDataByIdentifier (several DIDs per request), 0x19 ReadDTCInformation (0x01, 0x02,
//! 0x04 snapshot, 0x06 extended data, 0x0A), 0x14 ClearDiagnosticInformation and 0x85
//! ControlDTCSetting, 0x27 SecurityAccess (seed and key, attempt counter and delay timer),
//! 0x2E WriteDataByIdentifier (calibration values, through the application's validator),
//! 0x11 ECUReset (hardReset, in INIT or SAFE) and 0x31 RoutineControl (the application's
//! routines; results of a running one are pending with 0x78), each with the negative
//! responses ISO 14229-1 defines for its misuse; any other service gets 0x11
//! serviceNotSupported. What the ECU itself does is behind [`Application`]. The fault memory ([`FaultMemory`]) runs
//! its DTC tests on the live samples the shell passes to [`UdsServer::sample`].
#![deny(missing_docs)]

pub mod description;
pub mod fault_memory;
pub mod security;
pub mod server;

pub use description::{
    Condition, DataType, Description, DescriptionError, Did, Dtc, Routine, SecurityLevel,
};
pub use fault_memory::{FaultMemory, MemoryError};
pub use security::Security;
pub use server::{
    Application, Identification, LiveData, NoApplication, Refusal, Reply, RoutineOp, RoutineReply,
    UdsServer,
};
