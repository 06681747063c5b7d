//! Fuzzes a detections JSON file: see `harness::detections`.
#![no_main]

#[path = "../harness.rs"]
mod harness;

libfuzzer_sys::fuzz_target!(|data: &[u8]| harness::detections(data));
