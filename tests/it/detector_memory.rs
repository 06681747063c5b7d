//! Activation sharing (`DetectorOptions::share_activations`, `gpu::ActivationPool`) and the memory
//! report: on the golden tiny case, a detector whose activations share buffers gives the same
//! detections and frame report, bit for bit, as one with a buffer per tensor (which
//! `tests/it/detector.rs` checks against the PyTorch golden dump) — with the shared buffers filled with
//! NaN bits first, so a tensor read before the frame writes it would show — on frames A, B, one
//! without points, then A again through `detect_raw` before and after a rig change; its peak is what the report says and well below the
//! unshared one. Each detector has its own device (a pool is per device).
use crate::golden;

use std::path::PathBuf;
use std::sync::Arc;

use bevdilation::gpu::Gpu;
use bevdilation::model::camera::CameraRig;
use bevdilation::model::detector::{Detector, DetectorOptions, WarpedFrame};
use bevdilation::model::{Config, Weights};
use bevdilation::ops::box_decode::Detections;
use golden::Golden;

fn bits(d: &Detections) -> (Vec<u32>, Vec<u32>, Vec<u32>) {
    (
        d.boxes.concat().iter().map(|v| v.to_bits()).collect(),
        d.scores.iter().map(|v| v.to_bits()).collect(),
        d.labels.clone(),
    )
}

fn build(gpu: &Arc<Gpu>, g: &Golden, options: DetectorOptions, max_points: usize) -> Detector {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let cfg = Config::load(root.join("configs/bevdilation-tiny.json")).unwrap();
    let w = Weights::load_prefixed(&g.path, &cfg, "weights/").unwrap();
    let rig = CameraRig::new(&g.cameras(), None).unwrap();
    Detector::with_rig(gpu.clone(), cfg, &w, rig, options.with_max_points(max_points)).unwrap()
}

#[test]
fn shared_activations_give_the_same_bits_in_less_memory() {
    let g = Golden::open();
    let (points, ps) = g.f32("inputs/points");
    let (images, is) = g.f32("inputs/images");
    let image_shape: [usize; 4] = is.try_into().unwrap();
    let a = WarpedFrame { points: &points, images: &images, image_shape };
    let half: Vec<f32> = points.chunks(5).rev().step_by(2).flatten().copied().collect();
    let dark: Vec<f32> = images.iter().map(|v| v * 0.5).collect();
    let b = WarpedFrame { points: &half, images: &dark, image_shape };
    let empty = WarpedFrame { points: &[], ..a };
    let frames = [a, b, empty];

    let run_all = |d: &Detector| {
        frames.iter().map(|f| d.detect_warped(f).unwrap()).map(|d| (bits(&d), d.report)).collect::<Vec<_>>()
    };
    let own = Arc::new(Gpu::new().unwrap());
    let unshared = build(&own, &g, DetectorOptions::DEBUG, ps[0] + 100);
    let want = run_all(&unshared);
    let unshared_peak = own.counters().peak_bytes;
    assert!(!want[0].0 .2.is_empty(), "the case keeps some boxes");
    assert_ne!(want[0].0, want[1].0, "frame B is another frame");

    let gpu = Arc::new(Gpu::new().unwrap());
    let nan = DetectorOptions { fill_shared: Some(0xffff_ffff), ..DetectorOptions::SHARED };
    let mut shared = build(&gpu, &g, nan, ps[0] + 100);
    let built = gpu.memory_report(10);
    let got = run_all(&shared);
    for (i, (got, want)) in got.iter().zip(&want).enumerate() {
        assert_eq!(got, want, "frame {i}: shared vs unshared activations");
    }
    // The raw-image path (the warp kernel first in the same submission) and a second rig.
    let names = shared.config().camera.names.clone();
    let (det, _) = shared.detect_raw(&g.frame_data(&names, None)).unwrap();
    assert_eq!(bits(&det), want[0].0, "detect_raw with shared activations");
    let mut poses = g.ego2global();
    poses[1][0][3] = 0.4;
    let other = g.frame_data(&names, Some(&poses));
    let (det_other, timing) = shared.detect_raw(&other).unwrap();
    assert!(timing.rig_rebuild_ms > 0.0);
    assert_ne!(bits(&det_other), want[0].0, "another rig, other detections");
    let (det_back, _) = shared.detect_raw(&g.frame_data(&names, None)).unwrap();
    assert_eq!(bits(&det_back), want[0].0, "back to the golden rig after another rig");

    // The intermediates are overwritten within a frame: reading them back is refused.
    assert!(shared.intermediate("img.bev").is_err());
    assert!(shared.proposals().is_err());
    assert!(shared.voxel_stats().is_err());

    // The report accounts for every live byte; the pool is what the summary says.
    let pool = shared.pool_summary().expect("built with sharing");
    let scoped: u64 = built.by_scope.iter().map(|s| s.1).sum();
    assert_eq!(scoped, built.live_bytes, "every live byte has a scope");
    let slots = built.by_scope.iter().find(|s| s.0 == "activation pool").expect("a pool scope");
    assert_eq!((slots.1, slots.2), (pool.slot_bytes, pool.slots));
    assert!(built.top.windows(2).all(|w| w[0].bytes >= w[1].bytes), "largest first");
    assert!(pool.slot_bytes < pool.tensor_bytes && pool.slots < pool.tensors, "{pool:?}");
    let peak = gpu.counters().peak_bytes;
    eprintln!(
        "tiny: peak {:.2} MiB shared ({} tensors in {} buffers), {:.2} MiB unshared\n{built}",
        peak as f64 / (1 << 20) as f64,
        pool.tensors,
        pool.slots,
        unshared_peak as f64 / (1 << 20) as f64
    );
    assert_eq!(built.peak_bytes, built.live_bytes, "nothing built transiently above what stays");
    assert!(peak < unshared_peak, "{peak} vs {unshared_peak}");
}

/// The robustness protocol's corruption (its depth-noise kernel is prepared after the pool is built,
/// and the misalignment rebuilds the calibration per frame) gives the same bits on shared buffers as
/// on unshared ones: what `bevdilation detect --depth-noise/--misalign` runs.
#[test]
fn corruption_on_shared_activations() {
    use bevdilation::model::corruption::{Corruption, DepthNoise, DepthNoiseMode, Misalignment};
    let g = Golden::open();
    let (_, ps) = g.f32("inputs/points");
    let names: Vec<String> =
        Config::load(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("configs/bevdilation-tiny.json"))
            .unwrap()
            .camera
            .names;
    let frame = g.frame_data(&names, None);
    let corruption = Corruption {
        depth_noise: Some(DepthNoise::new(DepthNoiseMode::OneHot)),
        misalignment: Some(Misalignment::benchmark(5)),
        seed: 3,
    };
    let run = |options: DetectorOptions| {
        let gpu = Arc::new(Gpu::new().unwrap());
        let mut d = build(&gpu, &g, options, ps[0] + 100);
        let clean = bits(&d.detect_raw(&frame).unwrap().0);
        d.set_corruption(Some(corruption)).unwrap();
        let noisy: Vec<_> = (0..2).map(|_| bits(&d.detect_raw(&frame).unwrap().0)).collect();
        (clean, noisy)
    };
    let (clean, noisy) = run(DetectorOptions::DEBUG);
    assert_ne!(noisy[0], clean, "the corruption changes the detections");
    assert_ne!(noisy[0], noisy[1], "a new draw per frame");
    let nan = DetectorOptions { fill_shared: Some(0xffff_ffff), ..DetectorOptions::SHARED };
    assert_eq!(run(nan), (clean, noisy), "shared vs unshared activations under the corruption");
}
