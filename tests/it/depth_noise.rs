//! depth_noise.wgsl against reference::depth_noise: both modes at several shares of corrupted pixels
//! on random distributions, views (a nonzero element offset), D = 1, a frame seed that changes, the
//! share's edges (0: bit-identical input, 1: every pixel), the per-row invariants (one-hot rows are
//! exactly one 1 and zeros; random rows sum to 1), and bad arguments.
use crate::common;

use bevdilation::ops::depth_noise::{depth_noise, threshold, DepthNoiseMode};
use bevdilation::reference::{depth_noise as reference, Rng, Tol};
use bevdilation::{DType, Gpu};
use common::{assert_close, gpu};

/// Random rows: each value is (24-bit integer) * 2^-24 over an f32 sum of D such terms; the shader sums
/// in f32 in order (relative error up to D * 2^-24 ~ 7e-6 for D = 118) and divides (2.5 ulp in Vulkan),
/// the reference in f64: 2e-5 relative. One-hot rows and untouched pixels must match exactly (checked
/// separately below).
const TOL: Tol = Tol { abs: 1e-9, rel: 2e-5 };

fn softmax_like(rng: &mut Rng, shape: [usize; 4]) -> Vec<f32> {
    let [n, d, h, w] = shape;
    let mut v = rng.vec(n * d * h * w, 0.01, 1.0);
    for c in 0..n {
        for p in 0..h * w {
            let s: f32 = (0..d).map(|k| v[(c * d + k) * h * w + p]).sum();
            for k in 0..d {
                v[(c * d + k) * h * w + p] /= s;
            }
        }
    }
    v
}

/// Runs the GPU kernel on `input` (placed after `pad` values of a larger buffer) and returns its output.
fn run(
    gpu: &Gpu,
    input: &[f32],
    shape: [usize; 4],
    pad: usize,
    seed: [u32; 2],
    mode: DepthNoiseMode,
    f: f64,
) -> Vec<f32> {
    let mut buf = vec![-7.0f32; pad];
    buf.extend_from_slice(input);
    let all = gpu.upload(&buf, &[buf.len()]).unwrap();
    let view = all.view(pad, &shape).unwrap();
    let s = gpu.upload(&seed, &[2]).unwrap();
    let k = depth_noise(gpu, &view, &s, mode, f).unwrap();
    gpu.run(&[&k]).unwrap();
    let got: Vec<f32> = gpu.download(&all).unwrap();
    assert!(got[..pad].iter().all(|&v| v == -7.0), "values before the view are untouched");
    got[pad..].to_vec()
}

fn rows(v: &[f32], shape: [usize; 4]) -> Vec<Vec<f32>> {
    let [n, d, h, w] = shape;
    let mut out = Vec::new();
    for c in 0..n {
        for p in 0..h * w {
            out.push((0..d).map(|k| v[(c * d + k) * h * w + p]).collect());
        }
    }
    out
}

#[test]
fn gpu_matches_reference_in_both_modes() {
    let gpu = gpu();
    let mut rng = Rng::new(5);
    for (i, (shape, frac, pad)) in [
        ([2usize, 118, 7, 9], 0.3, 0usize),
        ([3, 41, 5, 13], 0.75, 17),
        ([1, 1, 4, 4], 0.5, 3),
        ([6, 118, 2, 3], 1.0, 0),
    ]
    .into_iter()
    .enumerate()
    {
        let input = softmax_like(&mut rng, shape);
        let seed = [rng.next_u64() as u32, rng.next_u64() as u32];
        for mode in [DepthNoiseMode::OneHot, DepthNoiseMode::Random] {
            let got = run(gpu, &input, shape, pad, seed, mode, frac);
            let mut want = input.clone();
            reference::depth_noise(&mut want, shape, seed, mode, frac).unwrap();
            let what = format!("case {i} {shape:?} {mode:?} share {frac}");
            let (mut corrupted, total) = (0usize, shape[0] * shape[2] * shape[3]);
            for ((g, w), orig) in rows(&got, shape).iter().zip(rows(&want, shape)).zip(rows(&input, shape)) {
                let touched = w != *orig;
                corrupted += touched as usize;
                match mode {
                    // Exact: the same integer draws pick the same bin; untouched rows keep their bits.
                    DepthNoiseMode::OneHot => assert_eq!(g, &w, "{what}"),
                    DepthNoiseMode::Random if !touched => assert_eq!(g, &w, "{what}: an untouched row"),
                    DepthNoiseMode::Random => {
                        let sum: f64 = g.iter().map(|&v| v as f64).sum();
                        assert!((sum - 1.0).abs() < 2e-5, "{what}: a random row sums to {sum}");
                        assert!(g.iter().all(|&v| v > 0.0), "{what}: random values are positive");
                    }
                }
                if mode == DepthNoiseMode::OneHot && touched {
                    assert_eq!(g.iter().filter(|&&v| v == 1.0).count(), 1, "{what}: one 1");
                    assert_eq!(g.iter().filter(|&&v| v == 0.0).count(), g.len() - 1, "{what}: zeros elsewhere");
                }
            }
            let t = gpu.upload(&got, &[got.len()]).unwrap();
            assert_close(gpu, &t, &want, TOL, &what);
            // The share of corrupted rows is the requested one (binomial: within 4 standard deviations).
            // A corrupted row always differs from its input (inputs have no 0 or 1), except with one bin,
            // where every distribution is [1].
            if shape[1] == 1 {
                assert_eq!(got, input, "{what}: one bin");
                continue;
            }
            let sd = (total as f64 * frac * (1.0 - frac)).sqrt();
            let want_n = total as f64 * frac;
            assert!((corrupted as f64 - want_n).abs() <= 4.0 * sd + 1.0, "{what}: {corrupted} of {total} corrupted");
        }
    }
}

#[test]
fn share_edges_and_seeds() {
    let gpu = gpu();
    let mut rng = Rng::new(6);
    let shape = [2, 30, 8, 8];
    let input = softmax_like(&mut rng, shape);
    // Share 0: the kernel leaves every bit as it was.
    for mode in [DepthNoiseMode::OneHot, DepthNoiseMode::Random] {
        assert_eq!(run(gpu, &input, shape, 0, [1, 2], mode, 0.0), input);
    }
    // Share 1: every row replaced.
    let all = run(gpu, &input, shape, 0, [1, 2], DepthNoiseMode::OneHot, 1.0);
    assert!(rows(&all, shape).iter().all(|r| r.iter().filter(|&&v| v == 1.0).count() == 1));
    // The same seed gives the same bits; another seed (either word) another corruption.
    let a = run(gpu, &input, shape, 0, [11, 12], DepthNoiseMode::Random, 0.5);
    assert_eq!(a, run(gpu, &input, shape, 0, [11, 12], DepthNoiseMode::Random, 0.5));
    assert_ne!(a, run(gpu, &input, shape, 0, [11, 13], DepthNoiseMode::Random, 0.5));
    assert_ne!(a, run(gpu, &input, shape, 0, [10, 12], DepthNoiseMode::Random, 0.5));
    // One-hot bins spread over all D bins (a biased draw would miss some over 128 rows).
    let bins: std::collections::HashSet<usize> =
        rows(&all, shape).iter().map(|r| r.iter().position(|&v| v == 1.0).unwrap()).collect();
    assert!(bins.len() >= 25, "{} of 30 bins drawn", bins.len());
}

#[test]
fn bad_arguments_are_errors() {
    let gpu = gpu();
    let prob = gpu.zeros(&[1, 4, 2, 2], DType::F32).unwrap();
    let seed = gpu.zeros(&[2], DType::U32).unwrap();
    assert!(threshold(1.5).is_err() && threshold(-0.1).is_err() && threshold(f64::NAN).is_err());
    assert_eq!((threshold(0.0).unwrap(), threshold(1.0).unwrap()), (0, 1 << 24));
    assert!(depth_noise(gpu, &prob, &seed, DepthNoiseMode::OneHot, 2.0).is_err());
    let flat = gpu.zeros(&[16], DType::F32).unwrap();
    assert!(depth_noise(gpu, &flat, &seed, DepthNoiseMode::OneHot, 0.5).is_err());
    let seed3 = gpu.zeros(&[3], DType::U32).unwrap();
    assert!(depth_noise(gpu, &prob, &seed3, DepthNoiseMode::OneHot, 0.5).is_err());
    let seed_f = gpu.zeros(&[2], DType::F32).unwrap();
    assert!(depth_noise(gpu, &prob, &seed_f, DepthNoiseMode::OneHot, 0.5).is_err());
    let ints = gpu.zeros(&[1, 4, 2, 2], DType::U32).unwrap();
    assert!(depth_noise(gpu, &ints, &seed, DepthNoiseMode::OneHot, 0.5).is_err());
}
