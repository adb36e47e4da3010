//! Tools around the suspension CAN protocol: `candump -L` logs, table-driven decode and encode
//! of any DBC message, the bus-load figure, and the `canproto` command.
//!
//! - [`candump`]: `candump -L` [`candump::LogReader`], [`candump::LogWriter`],
//!   [`candump::parse_line`], [`candump::format_line`], errors naming the line.
//! - [`mdf4`]: CAN frames to an ASAM MDF 4.1 bus-logging file ([`mdf4::Mdf4CanWriter`]).
//! - [`forge`]: the pure part of `canproto forge` (a second sender's frame from a genuine one).
//! - [`tools`]: table-driven decode/encode of any message, [`tools::bus_load`].
//!
//! # `canproto` (interfaces used by the Python cantools cross-check)
//! `cargo run --release -p can-tools --bin canproto -- <command>`
//! - `decode FILE|- [--json]`: reads a `candump -L` log. Without `--json`: the log line, the
//!   message name and `Signal=value` pairs, then `[e2e]`. With `--json`, one object per frame:
//!   `{"timestamp": <float s>, "channel": "<iface>", "id": <int>, "message": "<name>"|null,
//!   "signals": {"<Signal>": <number>, ...}, "labels": {"<Signal>": "<VAL_ label>", ...},
//!   "e2e": "ok"|"wrong_length"|"crc_error"|"repeated"|"counter_jump"|"out_of_range"|"unknown_id",
//!   "accepted": <bool>, "status": "no_data"|"valid"|"invalid"|"timed_out"|null}`.
//!   `e2e` is the frame's [`can_protocol::Verdict`]; `accepted` and `status` are [`can_protocol::CheckResult::accepted`]
//!   and [`can_protocol::CheckResult::status`] (the stream after this frame; `false` and `null` for an
//!   unknown id).
//!   `signals` holds every signal including `Crc` and `AliveCounter`; unscaled signals are JSON
//!   integers (enumerations as their number), scaled ones floats rounded to the signal's
//!   resolution; a frame of the wrong length has `{}`. E2E is judged per (channel, message) in
//!   file order with the default [`can_protocol::CheckerConfig`] and the log's timestamps. A malformed line
//!   prints `canproto decode: FILE: line N: <what>` on stderr, decoding continues, exit status 2.
//! - `encode [FILE|-] [--protect] [--channel vcan0]`: reads JSON lines
//!   `{"message": "<name>", "signals": {"<Signal>": <number or VAL_ label>, ...},
//!   "timestamp": <s, optional>, "channel": "<iface>, optional"}` and writes a `candump -L` log
//!   to stdout. Physical values are rounded to the nearest step; a value outside the DBC range,
//!   an unknown message or signal, or a missing signal is an error naming the line (stderr,
//!   exit 2, other lines still written). Without `--protect` every signal, `Crc` and
//!   `AliveCounter` included, must be given and is written as is; with `--protect` the CRC is
//!   computed and `AliveCounter`, if absent, counts 0, 1, .. per (channel, message). A line
//!   without a timestamp is 1 ms after the previous line (the first at 0).
//! - `forge --iface IF [--message SprungSensors] [--set Signal=value]... [--mode answer|own-sequence]
//!   [--duration-s S] [--count N]`: a second sender. `answer` sends, on each genuine frame,
//!   at once a forged one (the genuine signals, the `--set` ones replaced, counter + 1, CRC per
//!   the DBC); `own-sequence` sends its own counter sequence at the message's cycle time,
//!   starting one cycle after the first genuine frame with the latest genuine counter + 1
//!   (or `--start-counter`), with the latest genuine frame's other signals (the one before it
//!   when the latest already carries the counter to send: no forged frame is a copy of a genuine
//!   one). Prints one JSON object: `{"mode", "message", "id", "iface", "genuine_seen",
//!   "forged_sent", "queue_full", "first_genuine_unix_s", "first_forged_unix_s",
//!   "last_forged_unix_s", "elapsed_s"}` (times: wall clock, as candump's).
//! - `mdf4 INPUT|- OUTPUT.mf4`: converts a `candump -L` log to an ASAM MDF 4.1 bus-logging
//!   file ([`mdf4`]: a `CAN_DataFrame` channel group with the `.BusChannel`, `.ID`, `.IDE`,
//!   `.DLC`, `.DataLength` and `.DataBytes` components, remote frames in `CAN_RemoteFrame`),
//!   which asammdf's `MDF.extract_bus_logging({"CAN": [("dbc/suspension.dbc", 0)]})` decodes to
//!   the values `decode` prints (`tests/python/host/test_mdf4.py`). Every frame is kept with
//!   its microseconds (the file's start time is the first frame's timestamp); each interface
//!   name gets a `BusChannel` 1, 2, .. in order of first appearance. Prints
//!   `canproto mdf4: INPUT -> OUTPUT: N frames (D data, R remote), channels vcan0=1 ..`.
//!   A malformed line or an unreadable input: `canproto: mdf4: FILE: line N: <what>` on
//!   stderr, exit status 1, no output file left.
//! - `busload [--bitrate 500000]`: per-message worst-case frame bits
//!   (`8s + 47 + floor((34 + 8s - 1) / 4)`) and the total load at the nominal cycle times;
//!   exit status 2 if above 50 %.
#![deny(missing_docs)]

pub mod candump;
pub mod forge;
pub mod mdf4;
pub mod tools;
