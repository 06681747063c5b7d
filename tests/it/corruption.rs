//! The robustness protocol's corruptions (`model::corruption`): the misalignment's perturbed
//! transforms have the stated size (rigid: the rotation angle and translation norm exactly; Dong et
//! al.'s benchmark noise: the stated per-entry standard deviations, measured over many draws), reach
//! the lift/head calibration and (by choice) the depth maps, are identity when off and reproducible
//! from the seed; and on the whole detector (golden tiny case, skipped without it): off is bit-identical
//! to clean, the depth noise inside the frame's submission gives exactly `reference::depth_noise` of
//! the clean `img.depth_prob` with the frame's seed, reruns reproduce, the misaligned rig is the
//! clean one times the perturbations, and switching back to clean restores the clean detections.
use crate::common;
use crate::golden;

use std::path::PathBuf;

use bevdilation::calib::{inverse_affine, mul4, CameraCalib, Mat4};
use bevdilation::model::camera::CameraRig;
use bevdilation::model::corruption::{
    Corruption, DepthNoise, DepthNoiseMode, MisalignNoise, Misalignment, DEFAULT_SEVERITY,
};
use bevdilation::model::detector::{Detector, DetectorOptions};
use bevdilation::model::{Config, Weights};
use bevdilation::ops::box_decode::Detections;
use bevdilation::reference::{depth_noise as reference, Tol};
use golden::Golden;

fn identity() -> Mat4 {
    std::array::from_fn(|r| std::array::from_fn(|c| if r == c { 1.0 } else { 0.0 }))
}

/// A camera looking along +x from (1, 0.2, 1.6), with a little pitch (a rigid transform).
fn camera(yaw: f64) -> CameraCalib {
    let (c, s) = (yaw.cos(), yaw.sin());
    // Camera axes (x right, y down, z forward) in ego coordinates, rotated by `yaw` about z.
    let r = [[s, 0.0, c], [-c, 0.0, s], [0.0, -1.0, 0.0]];
    let mut m = identity();
    for i in 0..3 {
        m[i][..3].copy_from_slice(&r[i]);
    }
    m[0][3] = 1.0;
    m[1][3] = 0.2;
    m[2][3] = 1.6;
    CameraCalib {
        intrinsics: [[500.0, 0.0, 320.0], [0.0, 500.0, 180.0], [0.0, 0.0, 1.0]],
        sensor2ego: m,
        post_rot: [[0.5, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.0, 1.0]],
        post_tran: [0.0, -10.0, 0.0],
    }
}

fn rig() -> CameraRig {
    let cams: Vec<CameraCalib> = (0..6).map(|i| camera(i as f64 * 1.047)).collect();
    // Camera 3's ego pose differs from the key pose: keyego != own for it.
    let mut poses = vec![identity(); 6];
    poses[3][0][3] = 0.4;
    CameraRig::new(&cams, Some(&poses)).unwrap()
}

/// `inverse(a) * b`: the perturbation that takes `a` to `b`.
fn relative(a: &Mat4, b: &Mat4) -> Mat4 {
    mul4(&inverse_affine(a).unwrap(), b)
}

fn angle_deg(m: &Mat4) -> f64 {
    let tr = m[0][0] + m[1][1] + m[2][2];
    ((tr - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
}

fn norm3(m: &Mat4) -> f64 {
    (m[0][3] * m[0][3] + m[1][3] * m[1][3] + m[2][3] * m[2][3]).sqrt()
}

#[test]
fn rigid_misalignment_has_the_stated_angle_and_translation() {
    let rig = rig();
    for (angle, shift) in [(1.0, 0.1), (5.0, 0.0), (0.0, 0.25), (30.0, 1.0)] {
        let c = Corruption {
            misalignment: Some(Misalignment {
                noise: MisalignNoise::Rigid { angle_deg: angle, translation_m: shift },
                depth_maps: true,
            }),
            seed: 17,
            ..Default::default()
        };
        let bad = c.misalign_rig(&rig, 4).unwrap();
        for i in 0..6 {
            for (clean, noisy, what) in [
                (&rig.own[i], &bad.own[i], "own (depth maps)"),
                (&rig.keyego[i], &bad.keyego[i], "keyego (lift, head)"),
            ] {
                let d = relative(&clean.sensor2ego, &noisy.sensor2ego);
                assert!((angle_deg(&d) - angle).abs() < 1e-6, "camera {i} {what}: {} deg, want {angle}", angle_deg(&d));
                assert!((norm3(&d) - shift).abs() < 1e-9, "camera {i} {what}: {} m, want {shift}", norm3(&d));
                // Still a rigid transform: R^T R = I.
                for a in 0..3 {
                    for b in 0..3 {
                        let dot: f64 = (0..3).map(|k| noisy.sensor2ego[k][a] * noisy.sensor2ego[k][b]).sum();
                        assert!((dot - f64::from(u8::from(a == b))).abs() < 1e-12);
                    }
                }
                assert_eq!(
                    (noisy.intrinsics, noisy.post_rot, noisy.post_tran),
                    (clean.intrinsics, clean.post_rot, clean.post_tran)
                );
            }
        }
        // Different cameras get different axes/directions (not one shared error).
        let d0 = relative(&rig.own[0].sensor2ego, &bad.own[0].sensor2ego);
        let d1 = relative(&rig.own[1].sensor2ego, &bad.own[1].sensor2ego);
        if angle > 0.0 || shift > 0.0 {
            assert!(d0.iter().flatten().zip(d1.iter().flatten()).any(|(a, b)| (a - b).abs() > 1e-9));
        }
    }
}

#[test]
fn benchmark_misalignment_has_dong_et_als_sigmas() {
    let rig = rig();
    for severity in [1u8, 3, 5] {
        let c = Corruption { misalignment: Some(Misalignment::benchmark(severity)), seed: 99, ..Default::default() };
        let (sr, st) = Misalignment::benchmark_sigmas(severity).unwrap();
        let (mut rot, mut trans) = (Vec::new(), Vec::new());
        for frame in 0..400 {
            let bad = c.misalign_rig(&rig, frame).unwrap();
            for i in 0..6 {
                // Only the camera's own sensor2ego is the perturbed matrix; its difference is the noise.
                let (a, b) = (&rig.own[i].sensor2ego, &bad.own[i].sensor2ego);
                for r in 0..3 {
                    for k in 0..3 {
                        rot.push(b[r][k] - a[r][k]);
                    }
                    trans.push(b[r][3] - a[r][3]);
                }
                assert_eq!(b[3], [0.0, 0.0, 0.0, 1.0]);
            }
        }
        let stats = |v: &[f64]| {
            let m = v.iter().sum::<f64>() / v.len() as f64;
            (m, (v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / v.len() as f64).sqrt())
        };
        let ((mr, sdr), (mt, sdt)) = (stats(&rot), stats(&trans));
        // 21600 rotation and 7200 translation draws: the sample sd within 3 %, the mean within 4 sd / sqrt(n).
        assert!((sdr / sr - 1.0).abs() < 0.03, "severity {severity}: rotation-entry sd {sdr}, want {sr}");
        assert!((sdt / st - 1.0).abs() < 0.03, "severity {severity}: translation sd {sdt}, want {st}");
        assert!(mr.abs() < 4.0 * sr / (rot.len() as f64).sqrt() && mt.abs() < 4.0 * st / (trans.len() as f64).sqrt());
    }
    assert_eq!(Misalignment::benchmark_sigmas(5).unwrap(), (0.02, 0.2));
    assert_eq!(DEFAULT_SEVERITY, 5);
    // The lift/head calibration inherits the same perturbation: keyego' = keyego * (own^-1 own').
    let c = Corruption { misalignment: Some(Misalignment::benchmark(5)), seed: 1, ..Default::default() };
    let bad = c.misalign_rig(&rig, 0).unwrap();
    let d = relative(&rig.own[3].sensor2ego, &bad.own[3].sensor2ego);
    let want = mul4(&rig.keyego[3].sensor2ego, &d);
    let got = bad.keyego[3].sensor2ego;
    assert!(want.iter().flatten().zip(got.iter().flatten()).all(|(a, b)| (a - b).abs() < 1e-12));
}

#[test]
fn off_is_identity_and_seeds_reproduce() {
    let rig = rig();
    assert_eq!(Corruption::default().misalign_rig(&rig, 3).unwrap(), rig);
    assert!(Corruption::default().misalignment_deltas(&rig.own, 0).unwrap().iter().all(|d| *d == identity()));
    let depth_only = Corruption { depth_noise: Some(DepthNoise::new(DepthNoiseMode::OneHot)), ..Default::default() };
    assert_eq!(depth_only.misalign_rig(&rig, 3).unwrap(), rig);

    let c = |seed| Corruption { misalignment: Some(Misalignment::benchmark(5)), seed, ..Default::default() };
    assert_eq!(c(5).misalign_rig(&rig, 2).unwrap(), c(5).misalign_rig(&rig, 2).unwrap());
    assert_ne!(c(5).misalign_rig(&rig, 2).unwrap(), c(6).misalign_rig(&rig, 2).unwrap());
    assert_ne!(c(5).misalign_rig(&rig, 2).unwrap(), c(5).misalign_rig(&rig, 3).unwrap());
    assert_eq!(c(5).frame_seed(7), c(5).frame_seed(7));
    assert_ne!(c(5).frame_seed(7), c(5).frame_seed(8));
    assert_ne!(c(5).frame_seed(7), c(6).frame_seed(7));

    // Depth maps kept on the true calibration: own untouched, keyego perturbed.
    let keep = Corruption {
        misalignment: Some(Misalignment { noise: MisalignNoise::Benchmark { severity: 5 }, depth_maps: false }),
        ..Default::default()
    };
    let bad = keep.misalign_rig(&rig, 0).unwrap();
    assert_eq!(bad.own, rig.own);
    assert_ne!(bad.keyego, rig.keyego);

    // Bad parameters are errors.
    let sev = |s| Corruption { misalignment: Some(Misalignment::benchmark(s)), ..Default::default() };
    assert!(sev(0).validate().is_err() && sev(6).validate().is_err() && sev(1).validate().is_ok());
    assert!(sev(0).misalign_rig(&rig, 0).is_err());
    let share = |f| Corruption {
        depth_noise: Some(DepthNoise { mode: DepthNoiseMode::Random, fraction: f }),
        ..Default::default()
    };
    assert!(share(1.5).validate().is_err() && share(-0.1).validate().is_err() && share(0.25).validate().is_ok());
    let rigid = |a: f64, t: f64| Corruption {
        misalignment: Some(Misalignment {
            noise: MisalignNoise::Rigid { angle_deg: a, translation_m: t },
            depth_maps: true,
        }),
        ..Default::default()
    };
    assert!(rigid(f64::NAN, 0.1).validate().is_err() && rigid(1.0, -0.1).validate().is_err());
}

fn bits(d: &Detections) -> Vec<u32> {
    let mut v: Vec<u32> = d.boxes.concat().iter().map(|x| x.to_bits()).collect();
    v.extend(d.scores.iter().map(|x| x.to_bits()));
    v.extend(&d.labels);
    v
}

#[test]
fn detector_corruptions_on_the_golden_case() {
    let g = Golden::open();
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let cfg = Config::load(root.join("configs/bevdilation-tiny.json")).unwrap();
    let w = Weights::load_prefixed(&g.path, &cfg, "weights/").unwrap();
    let names = cfg.camera.names.clone();
    let frame = g.frame_data(&names, None);
    let rig = CameraRig::new(&g.cameras(), None).unwrap();
    let options = DetectorOptions::DEBUG.with_max_points(frame.num_points());
    let mut d = Detector::with_rig(common::shared_gpu().clone(), cfg, &w, rig, options).unwrap();
    let clean = bits(&d.detect_raw(&frame).unwrap().0);
    let (clean_prob, shape) = d.intermediate("img.depth_prob").unwrap();
    let shape: [usize; 4] = shape.try_into().unwrap();
    let kernels = d.kernels().len();

    // Off: no kernel added, bit-identical detections.
    d.set_corruption(Some(Corruption { seed: 3, ..Default::default() })).unwrap();
    assert!(d.corruption().is_none());
    assert_eq!(d.kernels().len(), kernels);
    assert_eq!(bits(&d.detect_raw(&frame).unwrap().0), clean, "a corruption with no part is clean");

    // One-hot on half the pixels: depth_prob is exactly the reference's corruption of the clean one.
    let onehot = Corruption {
        depth_noise: Some(DepthNoise { mode: DepthNoiseMode::OneHot, fraction: 0.5 }),
        seed: 3,
        ..Default::default()
    };
    d.set_corruption(Some(onehot)).unwrap();
    assert_eq!(d.kernels().len(), kernels + 1, "one depth-noise kernel");
    let (det, timing) = d.detect_raw(&frame).unwrap();
    assert_eq!(timing.rig_rebuild_ms, 0.0, "depth noise does not touch the rig");
    let noisy = bits(&det);
    assert_ne!(noisy, clean, "the corrupted depth changes the detections");
    let (prob, _) = d.intermediate("img.depth_prob").unwrap();
    let mut want = clean_prob.clone();
    reference::depth_noise(&mut want, shape, onehot.frame_seed(0), DepthNoiseMode::OneHot, 0.5).unwrap();
    assert!(prob == want, "frame 0's one-hot depth_prob");
    // Frame 1 draws anew.
    d.detect_raw(&frame).unwrap();
    let (prob1, _) = d.intermediate("img.depth_prob").unwrap();
    let mut want1 = clean_prob.clone();
    reference::depth_noise(&mut want1, shape, onehot.frame_seed(1), DepthNoiseMode::OneHot, 0.5).unwrap();
    assert!(prob1 == want1 && prob1 != prob, "frame 1's own draw");
    // Setting it again restarts at frame 0: the same bits.
    d.set_corruption(Some(onehot)).unwrap();
    assert_eq!(bits(&d.detect_raw(&frame).unwrap().0), noisy, "seeded: reproducible");

    // Random noise on every pixel: rows renormalised (2e-5, as tests/it/depth_noise.rs).
    let random =
        Corruption { depth_noise: Some(DepthNoise::new(DepthNoiseMode::Random)), seed: 4, ..Default::default() };
    d.set_corruption(Some(random)).unwrap();
    d.detect_raw(&frame).unwrap();
    let (prob, _) = d.intermediate("img.depth_prob").unwrap();
    let mut want = clean_prob.clone();
    reference::depth_noise(&mut want, shape, random.frame_seed(0), DepthNoiseMode::Random, 1.0).unwrap();
    let m = bevdilation::reference::compare(&prob, &want, Tol { abs: 1e-9, rel: 2e-5 }).unwrap();
    assert!(m.ratio <= 1.0, "random depth noise vs reference: {m:?}");

    // Misalignment: the prepared rig is the clean one times the perturbations; detections change.
    let mis = Corruption {
        misalignment: Some(Misalignment {
            noise: MisalignNoise::Rigid { angle_deg: 2.0, translation_m: 0.3 },
            depth_maps: true,
        }),
        seed: 8,
        ..Default::default()
    };
    d.set_corruption(Some(mis)).unwrap();
    assert_eq!(d.kernels().len(), kernels);
    let (det, timing) = d.detect_raw(&frame).unwrap();
    assert!(timing.rig_rebuild_ms > 0.0);
    let clean_rig = d.frame_rig(&frame).unwrap();
    assert_eq!(d.rig(), &mis.misalign_rig(&clean_rig, 0).unwrap());
    assert_ne!(bits(&det), clean, "a misaligned rig changes the detections");

    // Back to clean: the clean rig and the clean bits.
    d.set_corruption(None).unwrap();
    assert_eq!(bits(&d.detect_raw(&frame).unwrap().0), clean, "clean again");
    assert_eq!(d.rig(), &clean_rig);
    assert!(d.set_corruption(Some(Corruption { misalignment: Some(Misalignment::benchmark(9)), ..mis })).is_err());
}

fn cli(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_bevdilation")).args(args).output().unwrap()
}

#[test]
fn cli_corruption_options_are_checked_before_anything_runs() {
    let cfg = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/bevdilation-tiny.json");
    let base = ["detect", "--config", cfg, "--weights", "/nonexistent.safetensors", "--frame", "/nonexistent"];
    for (extra, want) in [
        (&["--misalign", "9"][..], "severity 9"),
        (&["--misalign-keep-depth-maps"][..], "needs --misalign"),
        (&["--depth-noise", "one-hot", "--depth-noise-fraction", "1.5"][..], "not in [0, 1]"),
        (&["--misalign-rigid", "1,-0.1"][..], "translation"),
    ] {
        let out = cli(&[&base[..], extra].concat());
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{extra:?}: {err}");
        assert!(err.contains(want), "{extra:?}: {err}");
    }
    // clap's own checks: an unknown kind, both misalignments at once.
    let out = cli(&[&base[..], &["--depth-noise", "gaussian"]].concat());
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("one-hot"));
    let out = cli(&[&base[..], &["--misalign", "--misalign-rigid", "1,0.1"]].concat());
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("cannot be used with"));
}

#[test]
fn cli_writes_random_weights_that_check() {
    let cfg = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/bevdilation-tiny.json");
    let path = std::env::temp_dir().join(format!("bevdilation-random-{}.safetensors", std::process::id()));
    let p = path.to_str().unwrap();
    let out = cli(&["weights", "--config", cfg, "--write-random", p, "--seed", "3"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("RANDOM"));
    let out = cli(&["weights", "--config", cfg, "--check", p]);
    assert!(out.status.success() && String::from_utf8_lossy(&out.stdout).contains("OK"));
    // The same tensors as Weights::random in memory.
    let c = Config::load(cfg).unwrap();
    let (file, mem) = (Weights::load(&path, &c).unwrap(), Weights::random(&c, 3));
    let key = "pts_middle_encoder.conv_input.0.weight";
    assert_eq!(file.get(key).unwrap(), mem.get(key).unwrap());
    let _ = std::fs::remove_file(&path);
}
