//! The examples' code, run on the tiny model built into the crate:
//! - a frame from another sensor stack's buffers (`examples/in_memory.rs`, borrowed into a `Frame`)
//!   gives the same boxes, bit for bit, as the same frame written as a frame directory and read back
//!   (`FrameData`, `examples/frame_dir.rs`'s path), and as the lower-level `detect_raw` of a detector
//!   built straight for the frame's rig with unshared buffers, and as a second detector on the same
//!   device built by `Detector::from_files`: the placeholder rig a detector starts with, the shared
//!   activations, a shared device and the in-memory path change nothing;
//! - the custom rig of `examples/custom_rig.rs` (three cameras of its own through the config) builds
//!   and runs, and a frame of another rig is refused with an error naming the cameras.
use crate::common;
#[path = "../../examples/custom_rig.rs"]
mod custom_rig;
#[path = "../../examples/in_memory.rs"]
mod in_memory;

use bevdilation::ops::box_decode::Detections;
use bevdilation::{tiny, Box3d, Detector, DetectorOptions, FrameData};
use common::{shared_gpu, Scratch};

fn bits(boxes: &[Box3d]) -> Vec<(u32, u32, [u32; 9])> {
    boxes.iter().map(|b| (b.label_id, b.score.unwrap().to_bits(), b.to_array().map(f32::to_bits))).collect()
}

#[test]
fn in_memory_frames_match_frame_directories_bit_for_bit() {
    let cfg = tiny::config().unwrap();
    let weights = tiny::weights(&cfg).unwrap();
    let mut detector =
        Detector::with_weights(shared_gpu().clone(), cfg.clone(), &weights, DetectorOptions::default()).unwrap();
    assert!(detector.options().share_activations, "the default is what a deployment runs");
    assert_eq!(detector.max_points(), bevdilation::model::config::DEFAULT_MAX_POINTS, "the tiny config sets none");

    let packet = in_memory::sensor_packet(&cfg, 0).unwrap();
    let from_memory = in_memory::detect_packet(&mut detector, &packet).unwrap();
    assert!(from_memory.timing.rig_rebuild_ms > 0.0, "the first frame replaces the placeholder rig");
    assert_eq!(from_memory.report.points as usize, packet.points.len() / 5);
    assert!(from_memory.boxes.windows(2).all(|w| w[0].score >= w[1].score), "scores descending");
    assert!(from_memory.boxes.iter().all(|b| cfg.classes[b.label_id as usize] == b.label));

    let (frame, truth) = bevdilation::synth::scene_frame(&cfg, 0).unwrap();
    let dir = Scratch::new("examples-frame");
    bevdilation::synth::write_frame(dir.dir(), &frame, &truth).unwrap();
    let read = FrameData::read(dir.dir(), &cfg).unwrap();
    let from_disk = detector.detect(&read).unwrap();
    assert_eq!(from_disk.timing.rig_rebuild_ms, 0.0, "the same rig: nothing rebuilt");
    assert_eq!(bits(&from_disk.boxes), bits(&from_memory.boxes), "frame directory vs in-memory arrays");
    assert_eq!(from_disk.report, from_memory.report);

    let rig = Detector::rig_for(&cfg, &frame).unwrap();
    let options = DetectorOptions::DEBUG.with_max_points(frame.num_points());
    let mut direct = Detector::with_rig(shared_gpu().clone(), cfg.clone(), &weights, rig, options).unwrap();
    let (raw, timing): (Detections, _) = direct.detect_raw(&frame).unwrap();
    assert_eq!(timing.rig_rebuild_ms, 0.0);
    assert!(!raw.boxes.is_empty(), "the tiny model keeps proposals on its own scenes");
    let want = Box3d::from_detections(&raw, &cfg.classes).unwrap();
    assert_eq!(bits(&from_memory.boxes), bits(&want), "in-memory vs the raw readback of an unshared detector");

    // The same model from its files, a second shared detector on the same device: the same bits.
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let config = root.join("configs/bevdilation-tiny.json");
    let weights_file = root.join("configs/bevdilation-tiny-synth.safetensors");
    let mut from_files =
        Detector::from_files_on(shared_gpu().clone(), &config, &weights_file, DetectorOptions::default()).unwrap();
    assert_eq!(
        bits(&from_files.detect(&frame).unwrap().boxes),
        bits(&want),
        "from_files, a second detector on the device"
    );
    let e = Detector::from_files_on(
        shared_gpu().clone(),
        &config,
        root.join("absent.safetensors"),
        DetectorOptions::default(),
    )
    .err()
    .expect("a missing weights file is refused")
    .to_string();
    assert!(e.contains("absent.safetensors"), "{e}");

    // The trained tiny model finds the scene's objects: its best box lies on a ground-truth box of
    // its class.
    let best = &from_memory.boxes[0];
    let hit = truth.boxes.iter().any(|g| {
        let d = ((g.center[0] - best.center[0] as f64).powi(2) + (g.center[1] - best.center[1] as f64).powi(2)).sqrt();
        g.label == best.label && d < 2.0
    });
    assert!(hit, "best box {best:?} is on no ground-truth box of {:?}", truth.boxes);
}

#[test]
fn a_custom_rig_through_the_config() {
    let cfg = custom_rig::config().unwrap();
    assert_eq!(cfg.camera.names, ["front_wide", "rear_left", "rear_right"]);
    let weights = tiny::weights(&cfg).unwrap();
    let mut detector =
        Detector::with_weights(shared_gpu().clone(), cfg.clone(), &weights, DetectorOptions::default()).unwrap();
    let (frame, objects) = custom_rig::frame(&cfg, 7).unwrap();
    assert!(objects > 0);
    let out = detector.detect(&frame).unwrap();
    assert_eq!(out.report.points as usize, frame.num_points());
    assert!(!out.boxes.is_empty(), "the custom rig's frame gives boxes");
    let again = detector.detect(&frame).unwrap();
    assert_eq!(bits(&again.boxes), bits(&out.boxes), "the same frame twice");

    // A frame of the tiny config's own two cameras does not fit this rig.
    let (other, _) = bevdilation::synth::scene_frame(&tiny::config().unwrap(), 0).unwrap();
    let e = detector.detect(&other).unwrap_err().to_string();
    assert!(e.contains("CAM_FRONT") && e.contains("front_wide"), "{e}");
}
