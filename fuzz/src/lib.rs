//! Coverage-guided fuzz targets of the suspension stack (cargo-fuzz, libFuzzer): every parser of
//! outside bytes, and the nodes fed arbitrary frame sequences. The bodies live here as plain
//! functions, so a crash input can be replayed by `cargo test` as well as by the fuzzer;
//! `fuzz_targets/*.rs` only hand libFuzzer's bytes to them. Run them with `scripts/fuzz.sh`.
#![deny(missing_docs)]

pub mod records;
pub mod targets;

/// A target's body: any bytes in, a panic on a broken property.
pub type Target = fn(&[u8]);

/// The targets by name (the seed writer's list).
pub const TARGETS: &[(&str, Target)] = &[
    ("frame_decode", targets::frame_decode),
    ("inproc_bus", targets::inproc_bus),
    ("candump_reader", targets::candump_reader),
    ("canproto_decode", targets::canproto_decode),
    ("canproto_encode", targets::canproto_encode),
    ("ecu_config", targets::ecu_config),
    ("rig_calibration", targets::rig_calibration),
    ("plant_scenario", targets::plant_scenario),
    ("ecu_node", targets::ecu_node),
    ("plant_node", targets::plant_node),
    ("uds_server", targets::uds_server),
    ("diag_description", targets::diag_description),
    ("xcp_slave", targets::xcp_slave),
    ("calibration_description", targets::calibration_description),
];
