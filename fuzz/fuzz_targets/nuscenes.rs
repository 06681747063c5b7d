//! Fuzzes the nuScenes tables, NUL-separated: see `harness::nuscenes`.
#![no_main]

#[path = "../harness.rs"]
mod harness;

libfuzzer_sys::fuzz_target!(|data: &[u8]| harness::nuscenes(data));
