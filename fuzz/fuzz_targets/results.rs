//! Fuzzes a nuScenes detection results JSON file: see `harness::results`.
#![no_main]

#[path = "../harness.rs"]
mod harness;

libfuzzer_sys::fuzz_target!(|data: &[u8]| harness::results(data));
