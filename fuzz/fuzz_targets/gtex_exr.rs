//! libFuzzer target `gtex_exr`: see fuzz/README.md.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| gtex_fuzz_common::one("gtex_exr", data));

#[path = "../common.rs"]
mod gtex_fuzz_common;
