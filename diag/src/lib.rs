//! The suspension ECU's diagnostic server: UDS (ISO 14229-1) requests in, responses out, with
//! time passed in (sans-IO, like the nodes). The transport (ISO-TP, ISO 15765-2) is the
//! shell's: the kernel's `can-isotp` socket in the ECU binary.
//!
//! Everything diagnostic is declared in `dbc/diagnostics.toml` ([`Description`]): the ISO-TP
//! ids, the sessions, the timing and every data identifier; the server reads its DIDs from a
//! [`LiveData`] snapshot the shell refreshes from the control thread's telemetry.
//!
//! Services so far: 0x10 DiagnosticSessionControl (default, extended; the S3 timeout returns
//! to default), 0x3E TesterPresent (with suppressPosRspMsgIndicationBit) and 0x22
//! ReadDataByIdentifier (several DIDs per request), each with the negative responses ISO
//! 14229-1 defines for its misuse; any other service gets 0x11 serviceNotSupported.
#![deny(missing_docs)]

pub mod description;
pub mod server;

pub use description::{DataType, Description, DescriptionError, Did};
pub use server::{Identification, LiveData, Reply, UdsServer};
