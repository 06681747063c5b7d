//! top_k.wgsl with the radix sort against reference::top_k: random scores, all equal, k = 1, k = n,
//! k > n (host: an error; device count: padded), negative / zero / -0.0 / inf / NaN values, 400k with
//! k = 1024, a device count, a window of a larger buffer, and the golden proposals.
use crate::common;
use crate::golden;

use bevdilation::ops::top_k::{TopK, NONE};
use bevdilation::ops::Count;
use bevdilation::reference::{top_k as reference, Rng};
use bevdilation::DType;
use common::gpu;

/// Runs top-k of `scores` on the GPU and compares indices exactly and values bit for bit.
fn check(scores: &[f32], k: usize, what: &str) -> Vec<u32> {
    let gpu = gpu();
    let n = scores.len();
    let top = TopK::new(gpu, n, k).unwrap();
    // The scores are a window of a larger buffer.
    let mut buf = vec![7.0f32; 3];
    buf.extend(scores);
    let st = gpu.upload(&buf, &[n + 3]).unwrap().view(3, &[n]).unwrap();
    let (it, vt) = (gpu.zeros(&[k], DType::U32).unwrap(), gpu.zeros(&[k], DType::F32).unwrap());
    gpu.run(&top.kernels(gpu, &st, Count::Host(n), &it, &vt).unwrap().kernels()).unwrap();
    let (want_i, want_v) = reference::top_k(scores, k);
    let got_i: Vec<u32> = gpu.download(&it).unwrap();
    assert_eq!(got_i, want_i, "{what}: indices");
    let got_v: Vec<u32> = gpu.download::<f32>(&vt).unwrap().iter().map(|v| v.to_bits()).collect();
    assert_eq!(got_v, want_v.iter().map(|v| v.to_bits()).collect::<Vec<u32>>(), "{what}: values");
    got_i
}

#[test]
fn random_and_tied_scores() {
    let mut rng = Rng::new(1);
    check(&rng.vec(10_000, -5.0, 5.0), 200, "random");
    // Coarse levels: many ties, broken by index.
    let coarse: Vec<f32> = (0..5001).map(|_| rng.below(7) as f32 - 3.0).collect();
    check(&coarse, 1000, "coarse");
    assert_eq!(check(&vec![0.25; 3000], 17, "all equal"), (0..17).collect::<Vec<u32>>());
    check(&rng.vec(999, 0.0, 1.0), 1, "k = 1");
    check(&rng.vec(300, -1.0, 1.0), 300, "k = n");
    check(&[3.0], 1, "one score");
}

#[test]
fn special_values() {
    let nan = f32::NAN;
    let scores = [
        -0.0,
        0.0,
        1.0,
        -1.0,
        nan,
        f32::INFINITY,
        f32::NEG_INFINITY,
        -0.0,
        f32::MIN_POSITIVE,
        -f32::MIN_POSITIVE,
        f32::from_bits(1),
        f32::from_bits(0x8000_0001),
        f32::MAX,
        f32::MIN,
        -nan,
        0.0,
        f32::from_bits(0x7fc0_1234),
    ];
    let got = check(&scores, scores.len(), "special");
    // NaNs first (by index), then +inf, MAX; -0.0 and +0.0 tie (indices 0, 1, 7, 15 in order).
    assert_eq!(&got[..5], &[4, 14, 16, 5, 12]);
    let zeros: Vec<u32> = got.iter().copied().filter(|&i| scores[i as usize] == 0.0).collect();
    assert_eq!(zeros, vec![0, 1, 7, 15]);
}

#[test]
fn large_400k_k1024() {
    let mut rng = Rng::new(2);
    let scores: Vec<f32> = (0..400_000).map(|_| rng.below(100_000) as f32 * 1e-5).collect();
    check(&scores, 1024, "400k, k 1024");
}

#[test]
fn k_above_n() {
    let gpu = gpu();
    let top = TopK::new(gpu, 100, 8).unwrap();
    let scores = gpu.upload(&(0..100).map(|i| (i % 10) as f32).collect::<Vec<f32>>(), &[100]).unwrap();
    let (it, vt) = (gpu.zeros(&[8], DType::U32).unwrap(), gpu.zeros(&[8], DType::F32).unwrap());
    assert!(top.kernels(gpu, &scores, Count::Host(5), &it, &vt).is_err(), "host count below k");
    assert!(TopK::new(gpu, 10, 0).is_err() && TopK::new(gpu, 2000, 1025).is_err());
    // A device count of 5: five results, then padding.
    let count = gpu.upload(&[5u32], &[1]).unwrap();
    gpu.run(&top.kernels(gpu, &scores, Count::Device(&count), &it, &vt).unwrap().kernels()).unwrap();
    assert_eq!(gpu.download::<u32>(&it).unwrap(), vec![4, 3, 2, 1, 0, NONE, NONE, NONE]);
    let v = gpu.download::<f32>(&vt).unwrap();
    assert_eq!(&v[..5], &[4.0, 3.0, 2.0, 1.0, 0.0]);
    assert!(v[5..].iter().all(|&x| x == f32::NEG_INFINITY));
    // A device count above the capacity is clamped to it.
    gpu.write(&count, &[1000u32]).unwrap();
    gpu.run(&top.kernels(gpu, &scores, Count::Device(&count), &it, &vt).unwrap().kernels()).unwrap();
    assert_eq!(gpu.download::<u32>(&it).unwrap(), vec![9, 19, 29, 39, 49, 59, 69, 79]);
}

#[test]
fn golden_proposals() {
    let g = golden::Golden::open();
    let (flat, _) = g.f32("expected/head.heatmap_nms_flat");
    let (want_cell, _) = g.i32("expected/head.proposal_index");
    let (want_class, _) = g.i32("expected/head.proposal_class");
    let k = want_cell.len();
    let got = check(&flat, k, "golden");
    let plane = (flat.len() / 10) as u32;
    let cells: Vec<i32> = got.iter().map(|&i| (i % plane) as i32).collect();
    let classes: Vec<i32> = got.iter().map(|&i| (i / plane) as i32).collect();
    assert_eq!((cells, classes), (want_cell, want_class));
}
