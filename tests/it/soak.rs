//! Soak: 1,000 consecutive frames through one detector in one process, on the tiny config with the
//! built-in trained weights, mixing four kinds of frame in turn:
//! - clean synthetic frames;
//! - the same frames with one camera's pose moved (one of three poses, so the rig is rebuilt);
//! - empty frames (no points);
//! - frames of exactly `max_points` points.
//!
//! Every 100 frames it prints the host RSS (`VmRSS`) and the GPU storage memory (live and peak
//! bytes of [`Gpu::counters`]). It asserts that nothing grows once every kind of frame has been seen:
//! - GPU live and peak bytes after frame 200 never exceed their maximum over frames 0..200;
//! - host RSS at each report from frame 300 on is within 5 % of the RSS at frame 200;
//!
//! and that every repetition of a frame gives bit-identical detections and frame report.
//!
//! Ignored by default (minutes): `cargo test --release --test it soak:: -- --ignored --nocapture`.
//! `BEVDILATION_SOAK_FRAMES=N` runs N frames instead (the flatness checks need N > 200).

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use bevdilation::calib::Mat4;
use bevdilation::frame::FrameData;
use bevdilation::model::detector::{Detector, DetectorOptions};
use bevdilation::model::{Config, Weights};
use bevdilation::ops::box_decode::Detections;
use bevdilation::synth::scene_frame;
use bevdilation::Gpu;

const FRAMES: usize = 1000;
const REPORT_EVERY: usize = 100;
/// Frames after which every kind of frame, scene and pose has run at least once.
const WARM_UP: usize = 200;
/// Allowed host RSS growth from frame `WARM_UP` on.
const RSS_GROWTH: f64 = 0.05;
const SCENES: u64 = 4;
/// Rotations about the ego z axis (rad) and shifts along x (m) of the moved camera's pose.
const POSES: [(f64, f64); 3] = [(0.02, 0.10), (-0.03, -0.05), (0.05, 0.20)];

/// The host's resident set, bytes (`VmRSS` of /proc/self/status).
fn rss_bytes() -> u64 {
    let status = std::fs::read_to_string("/proc/self/status").expect("/proc/self/status");
    let line = status.lines().find(|l| l.starts_with("VmRSS:")).expect("a VmRSS line");
    let kib: u64 = line.split_whitespace().nth(1).and_then(|v| v.parse().ok()).expect("VmRSS in kB");
    kib * 1024
}

fn mib(bytes: u64) -> f64 {
    bytes as f64 / (1 << 20) as f64
}

/// Everything the detector returns for a frame, as bits, for the determinism check.
type Bits = (Vec<u32>, Vec<u32>, Vec<u32>, String);

fn bits(d: &Detections) -> Bits {
    (
        d.boxes.concat().iter().map(|v| v.to_bits()).collect(),
        d.scores.iter().map(|v| v.to_bits()).collect(),
        d.labels.clone(),
        format!("{:?}", d.report),
    )
}

/// `pose` rotated by `yaw` about the ego z axis, then shifted by `dx` along x.
fn moved(pose: &Mat4, yaw: f64, dx: f64) -> Mat4 {
    let (s, c) = yaw.sin_cos();
    let rz = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]];
    let mut out = *pose;
    for r in 0..3 {
        for k in 0..4 {
            out[r][k] = (0..3).map(|j| rz[r][j] * pose[j][k]).sum();
        }
    }
    out[0][3] += dx;
    out
}

/// `frame` with exactly `n` points: its own rows repeated (or cut) to `n`.
fn with_points(frame: &FrameData, n: usize) -> FrameData {
    let f = frame.point_features;
    let rows = frame.points.len() / f;
    assert!(rows > 0, "a scene with points");
    let points = (0..n).flat_map(|i| frame.points[(i % rows) * f..(i % rows + 1) * f].iter().copied()).collect();
    FrameData { points, ..frame.clone() }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
enum Kind {
    Clean,
    /// A pose of [`POSES`] for camera `pose % cameras`.
    MovedCamera(usize),
    Empty,
    AtLimit,
}

#[test]
#[ignore = "a soak: minutes; run with --ignored (in release)"]
fn thousand_frames_flat_memory_same_bits() {
    let frames: usize = std::env::var("BEVDILATION_SOAK_FRAMES").map_or(FRAMES, |v| v.parse().expect("a count"));
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let cfg = Config::load(root.join("configs/bevdilation-tiny.json")).unwrap();
    let weights = Weights::load(root.join("configs/bevdilation-tiny-synth.safetensors"), &cfg).unwrap();
    let scenes: Vec<FrameData> = (0..SCENES).map(|seed| scene_frame(&cfg, seed).unwrap().0).collect();
    // The limit sits above every scene's own points, so only the at-limit frames reach it.
    let max_points = scenes.iter().map(FrameData::num_points).max().unwrap() + 1000;
    let cameras = cfg.camera.names.len();

    let frame_of = |i: usize| -> (Kind, u64, FrameData) {
        let scene = (i / 4) as u64 % SCENES;
        let base = &scenes[scene as usize];
        let (kind, frame) = match i % 4 {
            0 => (Kind::Clean, base.clone()),
            1 => {
                let p = (i / 4) % POSES.len();
                let mut f = base.clone();
                let cam = &mut f.cameras[p % cameras];
                cam.sensor2ego = moved(&cam.sensor2ego, POSES[p].0, POSES[p].1);
                (Kind::MovedCamera(p), f)
            }
            2 => (Kind::Empty, FrameData { points: Vec::new(), ..base.clone() }),
            _ => (Kind::AtLimit, with_points(base, max_points)),
        };
        (kind, scene, frame)
    };

    // A device of its own: its memory counters see this detector alone.
    let gpu = Arc::new(Gpu::new().unwrap());
    let (_, _, first) = frame_of(0);
    let rig = Detector::rig_for(&cfg, &first).unwrap();
    let options = DetectorOptions::SHARED.with_max_points(max_points);
    let mut detector = Detector::with_rig(gpu.clone(), cfg.clone(), &weights, rig, options).unwrap();
    eprintln!("soak: {frames} frames, {SCENES} scenes, max_points {max_points}, adapter {}", gpu.info().name);

    let mut seen: HashMap<(Kind, u64), Bits> = HashMap::new();
    let mut repeats = 0usize;
    let (mut warm_live, mut warm_peak, mut late_live, mut late_peak) = (0u64, 0u64, 0u64, 0u64);
    let mut rss_at_warm_up = None;
    let mut rss_growth: Vec<(usize, f64)> = Vec::new();
    let start = Instant::now();
    let mut boxes_total = 0usize;
    for i in 0..frames {
        let (kind, scene, frame) = frame_of(i);
        if kind == Kind::AtLimit {
            assert_eq!(frame.num_points(), max_points);
        }
        let (det, _) = detector.detect_raw(&frame).unwrap_or_else(|e| panic!("frame {i} ({kind:?}): {e}"));
        boxes_total += det.scores.len();
        let got = bits(&det);
        match seen.get(&(kind, scene)) {
            Some(want) => {
                assert!(*want == got, "frame {i} ({kind:?}, scene {scene}): detections differ from its first run");
                repeats += 1;
            }
            None => {
                seen.insert((kind, scene), got);
            }
        }
        let c = gpu.counters();
        if i < WARM_UP {
            warm_live = warm_live.max(c.live_bytes);
            warm_peak = warm_peak.max(c.peak_bytes);
        } else {
            late_live = late_live.max(c.live_bytes);
            late_peak = late_peak.max(c.peak_bytes);
        }
        let done = i + 1;
        if done % REPORT_EVERY == 0 || done == frames {
            let rss = rss_bytes();
            if done == WARM_UP {
                rss_at_warm_up = Some(rss);
            }
            if let Some(base) = rss_at_warm_up.filter(|_| done > WARM_UP) {
                rss_growth.push((done, rss as f64 / base as f64 - 1.0));
            }
            eprintln!(
                "soak: frame {done:5}: host RSS {:7.1} MiB, GPU live {:6.1} MiB, peak {:6.1} MiB, {:.0} ms/frame so far",
                mib(rss),
                mib(c.live_bytes),
                mib(c.peak_bytes),
                start.elapsed().as_secs_f64() * 1e3 / done as f64
            );
        }
    }
    eprintln!(
        "soak: {frames} frames in {:.1} s, {} distinct frames, {repeats} repeats bit-identical, {boxes_total} boxes",
        start.elapsed().as_secs_f64(),
        seen.len()
    );
    assert_eq!(seen.len() + repeats, frames);
    assert!(repeats > 0, "some frames repeat");
    if frames > WARM_UP {
        assert!(
            late_live <= warm_live && late_peak <= warm_peak,
            "GPU memory grew after frame {WARM_UP}: live {late_live} B (first frames {warm_live} B), \
             peak {late_peak} B (first frames {warm_peak} B)"
        );
        for (at, growth) in &rss_growth {
            assert!(
                *growth < RSS_GROWTH,
                "host RSS at frame {at} is {:.1} % above frame {WARM_UP}'s (limit {:.0} %)",
                growth * 100.0,
                RSS_GROWTH * 100.0
            );
        }
    }
}
