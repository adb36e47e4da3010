//! `rig-bridge` binary (filled in below).
fn main() {}
