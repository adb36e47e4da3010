#![no_main]
//! See `suspension_fuzz::targets::xcp_slave` for the input and the properties checked.
libfuzzer_sys::fuzz_target!(|data: &[u8]| suspension_fuzz::targets::xcp_slave(data));
