//! libFuzzer target `glb_splats`: see fuzz/README.md.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| gtex_fuzz_common::one("glb_splats", data));

#[path = "../common.rs"]
mod gtex_fuzz_common;
