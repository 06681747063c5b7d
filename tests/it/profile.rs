//! `Weights::random` (deterministic, accepted by the loader, at the documented scales) and the frame
//! profile of `bevdilation bench` on the tiny config: every stage present, times where timestamps
//! exist, one host sync per frame, and the FPN stage's FLOPs against a count from the config alone.
//! The nuScenes config is not run here (minutes on lavapipe): see `bevdilation bench`.
use crate::common;

use std::path::PathBuf;

use bevdilation::model::detector::{Detector, DetectorOptions};
use bevdilation::model::profile::{KernelTable, Profile, Stage, SyntheticFrame};
use bevdilation::model::weights::table;
use bevdilation::model::{Config, Weights};
use common::gpu;

fn config(name: &str) -> Config {
    Config::load(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("configs").join(name)).unwrap()
}

/// Writes `w` (every non-training tensor of `cfg`'s table) as a safetensors file with an independent writer.
fn write_safetensors(cfg: &Config, w: &Weights, path: &std::path::Path) {
    let specs: Vec<_> = table(cfg).into_iter().filter(|s| !s.training_only()).collect();
    let bytes: Vec<Vec<u8>> =
        specs.iter().map(|s| w.get(&s.key).unwrap().iter().flat_map(|v| v.to_le_bytes()).collect()).collect();
    let views: Vec<(String, safetensors::tensor::TensorView)> = specs
        .iter()
        .zip(&bytes)
        .map(|(s, b)| {
            (s.key.clone(), safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.shape.clone(), b).unwrap())
        })
        .collect();
    safetensors::serialize_to_file(views, None, path).unwrap();
}

#[test]
fn random_weights_are_deterministic_scaled_and_loadable() {
    for name in ["bevdilation-tiny.json", "bevdilation-nuscenes.json"] {
        let cfg = config(name);
        let (a, b, c) = (Weights::random(&cfg, 7), Weights::random(&cfg, 7), Weights::random(&cfg, 8));
        let specs: Vec<_> = table(&cfg).into_iter().filter(|s| !s.training_only()).collect();
        assert_eq!(a.len(), specs.len(), "{name}: one tensor per table entry");
        let mut differs = false;
        for s in &specs {
            let (x, y) = (a.get(&s.key).unwrap(), b.get(&s.key).unwrap());
            assert!(x.iter().zip(y).all(|(p, q)| p.to_bits() == q.to_bits()), "{name}: {} not deterministic", s.key);
            assert!(x.iter().all(|v| v.is_finite()), "{name}: {}", s.key);
            differs |= x != c.get(&s.key).unwrap();
        }
        assert!(differs, "{name}: another seed gives other weights");

        // The documented scales: He fan-in variance for convolutions, mamba-ssm's A_log and D,
        // layer-scale gammas well above the official 1e-5 init.
        let conv = "img_backbone.layer1.0.conv2.weight";
        let w = a.get(conv).unwrap();
        let fan_in = a.shape(conv).unwrap()[1..].iter().product::<usize>() as f64;
        let var = w.iter().map(|&v| (v as f64).powi(2)).sum::<f64>() / w.len() as f64;
        assert!((var * fan_in / 2.0 - 1.0).abs() < 0.1, "{name}: {conv} variance {var} x fan-in {fan_in}");
        let m = "pts_middle_encoder.SVDB.mamba_autoRegression.mamba_encoder_list.0.mixer";
        let a_log = a.get(&format!("{m}.A_log")).unwrap();
        let n = a.shape(&format!("{m}.A_log")).unwrap()[1];
        assert!(a_log.iter().enumerate().all(|(i, &v)| (v - ((i % n + 1) as f32).ln()).abs() < 1e-6));
        assert!(a.get(&format!("{m}.D")).unwrap().iter().all(|&v| v == 1.0));
        let dt = a.get(&format!("{m}.dt_proj.bias")).unwrap();
        // softplus(bias) is the step: in [0.001, 0.1].
        assert!(dt.iter().all(|&b| (0.00099..=0.1001).contains(&(1.0 + (b as f64).exp()).ln())), "{name}: dt");
        let gamma = a.get("pts_backbone.layers.0.lidar_second_encoder.0.1.gamma1").unwrap();
        assert!(gamma.iter().all(|&g| (0.2..0.4).contains(&g)), "{name}: layer scale");
    }

    // The loader takes them from a file (the tiny config: the nuScenes file would be ~200 MB; its
    // tensors pass the same checks in `Weights::from_tensors` inside `Weights::random`).
    let cfg = config("bevdilation-tiny.json");
    let w = Weights::random(&cfg, 3);
    let path = std::env::temp_dir().join(format!("bevdilation-random-{}.safetensors", std::process::id()));
    write_safetensors(&cfg, &w, &path);
    let loaded = Weights::load(&path, &cfg);
    std::fs::remove_file(&path).ok();
    let loaded = loaded.unwrap();
    assert_eq!(loaded.len(), w.len());
    let key = "pts_bbox_head.shared_conv.weight";
    assert_eq!(loaded.get(key).unwrap(), w.get(key).unwrap());
}

/// Output size of a convolution (k, stride s, padding p) along one axis.
fn out(n: usize, k: usize, s: usize, p: usize) -> usize {
    (n + 2 * p - k) / s + 1
}

#[test]
fn tiny_profile_has_every_stage_one_sync_and_counted_flops() {
    let gpu = gpu();
    let cfg = config("bevdilation-tiny.json");
    let input = SyntheticFrame::new(&cfg, 6000, 2).unwrap();
    let options = DetectorOptions::DEBUG.with_max_points(6000);
    let detector = Detector::with_rig(
        common::shared_gpu().clone(),
        cfg.clone(),
        &Weights::random(&cfg, 1),
        input.rig().unwrap(),
        options,
    )
    .unwrap();
    let flat: Vec<&str> = detector.kernels().iter().map(|k| k.label.as_str()).collect();
    let staged: Vec<&str> = detector.stages().iter().flat_map(|(_, ks)| ks.iter().map(|k| k.label.as_str())).collect();
    assert_eq!(flat, staged, "the stages cover the frame's kernels in order");

    let p = Profile::measure(&detector, &input.frame(), 1, 1).unwrap();
    eprintln!("{p}");
    assert_eq!(p.stages.iter().map(|s| s.stage).collect::<Vec<_>>(), Stage::ALL.to_vec());
    for s in &p.stages {
        assert!(s.kernels > 0, "{:?} has kernels", s.stage);
        if p.timestamps {
            assert!(s.gpu_ms > 0.0, "{:?} has a GPU time", s.stage);
        }
    }
    assert_eq!(p.timestamps, gpu.has_timestamps());
    if p.timestamps {
        let share: f64 = p.stages.iter().map(|s| s.share).sum();
        assert!((share - 1.0).abs() < 1e-9, "shares sum to 1: {share}");
    }
    assert_eq!(p.syncs_per_frame, 1.0, "one host sync per frame (the detections' readback)");
    assert_eq!(p.submissions_per_frame, 2.0, "the frame's kernels and the readback's copy");
    assert!(p.peak_bytes >= p.live_bytes && p.live_bytes > 0);
    let r = &p.report;
    assert_eq!(
        (r.voxels.voxels_over_capacity, r.encoder_sites_dropped, r.dilation.over_capacity),
        (0, 0, 0),
        "nothing dropped for want of room: {r:?}"
    );
    for stage in [Stage::ImageBackbone, Stage::Fpn, Stage::DepthNet, Stage::SparseEncoder, Stage::Sbdb, Stage::Head] {
        assert!(p.stages[stage as usize].flops > 0, "{stage:?} counts FLOPs");
    }

    // The FPN per camera: a 1x1 lateral (with bias) on each `out_stages` map, the top-down sums
    // (not counted), and the 3x3 output conv on the finest map; ResNet map sizes from the input size.
    let cam = &cfg.camera;
    let [h, w] = cam.input_size_hw;
    let (mut h, mut w) = (out(out(h, 7, 2, 3), 3, 2, 1), out(out(w, 7, 2, 3), 3, 2, 1));
    let mut sizes = Vec::new();
    for (i, st) in cfg.derived.resnet.iter().enumerate() {
        if i > 0 {
            (h, w) = (out(h, 3, st.stride, 1), out(w, 3, st.stride, 1));
        }
        sizes.push((h, w));
    }
    let fpn = cam.fpn_channels;
    let mut want = 0usize;
    for (&s, &cin) in cam.backbone.out_stages.iter().zip(&cfg.derived.fpn_in) {
        want += 2 * fpn * cin * sizes[s].0 * sizes[s].1;
    }
    let (h0, w0) = sizes[cam.backbone.out_stages[0]];
    want += 2 * fpn * fpn * 9 * h0 * w0;
    want *= cam.names.len();
    assert_eq!(p.stages[Stage::Fpn as usize].flops, want as u64, "FPN FLOPs");

    // The per-kernel table (`bench --kernels`): every kernel of the frame once, grouped by stage and label,
    // the stages' FLOPs, largest time first.
    let table = KernelTable::measure(&detector).unwrap();
    assert_eq!(table.rows.iter().map(|r| r.calls).sum::<usize>(), detector.kernels().len());
    for stage in Stage::ALL {
        let f: u64 = table.rows.iter().filter(|r| r.stage == stage).map(|r| r.flops).sum();
        assert_eq!(f, p.stages[stage as usize].flops, "{stage:?} FLOPs in the kernel table");
    }
    assert!(table.rows.windows(2).all(|w| w[0].gpu_ms >= w[1].gpu_ms), "sorted by time");
    let shown = table.display(5);
    assert_eq!(shown.lines().count(), 2 + 5, "{shown}");

    // With shared activations (what `bench` runs, on a device of its own): the same FLOPs (the
    // data-dependent ones read row counts after the frame), detections and report, in less memory.
    let own = std::sync::Arc::new(bevdilation::Gpu::new().unwrap());
    let shared = Detector::with_rig(
        own,
        cfg.clone(),
        &Weights::random(&cfg, 1),
        input.rig().unwrap(),
        DetectorOptions::SHARED.with_max_points(6000),
    )
    .unwrap();
    let q = Profile::measure(&shared, &input.frame(), 0, 1).unwrap();
    let flops = |p: &Profile| p.stages.iter().map(|s| (s.kernels, s.flops)).collect::<Vec<_>>();
    assert_eq!(flops(&q), flops(&p), "per-stage kernels and FLOPs, shared vs unshared");
    assert_eq!((q.detections, q.report), (p.detections, p.report));
    assert!(q.peak_bytes < p.peak_bytes, "{} vs {}", q.peak_bytes, p.peak_bytes);
}
