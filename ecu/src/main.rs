//! `ecu` binary (work in progress).
fn main() {}
