//! Every input that ever crashed a fuzz target (`tests/data/fuzz/<target>/`) replayed through the
//! same harness the fuzzers run (`fuzz/harness.rs`): each must come back (as `Ok` or `Err`) without
//! a panic. An abort would end this test binary, which fails the run too.

#[path = "../../fuzz/harness.rs"]
mod harness;

use std::path::Path;

/// Runs a harness on each file of `dir` (relative to the crate root) and names every input that panicked.
fn replay(dir: &str, run: fn(&[u8])) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join(dir);
    let mut inputs: Vec<_> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .collect();
    inputs.sort();
    assert!(!inputs.is_empty(), "{}: no inputs", dir.display());
    let panicked: Vec<String> = inputs
        .iter()
        .filter(|path| {
            let bytes = std::fs::read(path).unwrap();
            std::panic::catch_unwind(|| run(&bytes)).is_err()
        })
        .map(|path| path.display().to_string())
        .collect();
    assert!(panicked.is_empty(), "{} of {} inputs panicked: {panicked:#?}", panicked.len(), inputs.len());
}

/// The fuzzers' seed inputs (`fuzz/corpus/<target>/`) pass through the same harness.
mod seeds {
    use super::{harness, replay};

    #[test]
    fn frame() {
        replay("fuzz/corpus/frame", harness::frame);
    }

    #[test]
    fn image() {
        replay("fuzz/corpus/image", harness::image);
    }

    #[test]
    fn weights() {
        replay("fuzz/corpus/weights", harness::weights);
    }

    #[test]
    fn config() {
        replay("fuzz/corpus/config", harness::config);
    }

    #[test]
    fn results() {
        replay("fuzz/corpus/results", harness::results);
    }

    #[test]
    fn detections() {
        replay("fuzz/corpus/detections", harness::detections);
    }

    #[test]
    fn nuscenes() {
        replay("fuzz/corpus/nuscenes", harness::nuscenes);
    }
}

/// Inputs that crashed a fuzz target (`tests/data/fuzz/<target>/`).
mod crashes {
    use super::{harness, replay};

    /// `data_offsets` near `u64::MAX`: `data_start + begin` in `weights::parse_header` overflows (a
    /// panic with overflow checks, a wrapped range without) before the offsets are checked.
    #[test]
    fn weights() {
        replay("tests/data/fuzz/weights", harness::weights);
    }

    /// A PNG whose header says 100000x100000: `frame::decode_png` allocates the 30 GB output buffer
    /// before any size check, and the allocation failure aborted the process.
    #[test]
    fn image() {
        replay("tests/data/fuzz/image", harness::image);
    }

    /// The tiny config with `svdb.mamba.expand = 2^62`: `d_inner = expand * channels` overflows in
    /// `config::derive` (a panic with overflow checks).
    #[test]
    fn config() {
        replay("tests/data/fuzz/config", harness::config);
    }
}
