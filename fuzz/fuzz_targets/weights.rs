//! Fuzzes a safetensors file (header and tensor table): see `harness::weights`.
#![no_main]

#[path = "../harness.rs"]
mod harness;

libfuzzer_sys::fuzz_target!(|data: &[u8]| harness::weights(data));
