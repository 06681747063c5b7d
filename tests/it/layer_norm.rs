//! layer_norm.wgsl against reference::layer_norm: row lengths of every class (one invocation per
//! row, a subgroup, several subgroups, a whole workgroup, streamed from memory), teams taking
//! several rows, both model eps, activation epilogues, an offset mean, views, with and without
//! subgroups; bad arguments are errors.
use crate::common;

use bevdilation::ops::elementwise::Act;
use bevdilation::ops::layer_norm::layer_norm;
use bevdilation::reference::{layer_norm as reference, Rng, Tol};
use bevdilation::{DType, Gpu};
use common::{assert_close, gpu, gpu_without_subgroups};

/// Outputs are O(1) (|y| < 4): f32 sums of up to 5000 values (sequential per invocation, then a
/// tree) and the rsqrt (2 ulp) leave a few ulp of absolute error (7.2e-7 measured on lavapipe, at
/// any row length); it is absolute because `(x - mean) * rstd * w + b` cancels near 0. GELU's erfc
/// fit adds 1.2e-7 relative. 2e-6 absolute and relative.
const TOL: Tol = Tol { abs: 2e-6, rel: 2e-6 };

#[allow(clippy::too_many_arguments)]
fn case(gpu: &Gpu, rows: usize, c: usize, eps: f32, act: Act, lo: f32, hi: f32, seed: u64) -> String {
    let mut rng = Rng::new(seed);
    let x = rng.vec(rows * c, lo, hi);
    let w = rng.vec(c, 0.5, 1.5);
    let b = rng.vec(c, -0.5, 0.5);
    let xt = gpu.upload(&x, &[rows, c]).unwrap();
    let (wt, bt) = (gpu.upload(&w, &[c]).unwrap(), gpu.upload(&b, &[c]).unwrap());
    let out = gpu.zeros(&[rows, c], DType::F32).unwrap();
    let k = layer_norm(gpu, &xt, &wt, &bt, eps, act, &out).unwrap();
    gpu.run(&[&k]).unwrap();
    let want = reference::layer_norm(&x, c, &w, &b, eps, act);
    assert_close(gpu, &out, &want, TOL, &format!("{rows} rows of {c}, eps {eps}, {act:?}, {}", k.label));
    k.label.clone()
}

#[test]
fn rows_of_every_length() {
    // Teams as in tests/it/softmax.rs: 1 (up to 16), 8 (17..256), 16, 32, 256, streamed (9000).
    // Each length is a pipeline compiled on first use: the portable variant gets a subset.
    for (i, c) in [1usize, 5, 16, 17, 40, 256, 300, 1000, 5000, 9000].into_iter().enumerate() {
        let rows = if c >= 1000 { 3 } else { 67 };
        case(gpu(), rows, c, 1e-6, Act::None, -3.0, 3.0, 10 + i as u64);
        if [5, 40, 300, 5000, 9000].contains(&c) {
            case(gpu_without_subgroups(), rows, c, 1e-5, Act::None, -3.0, 3.0, 30 + i as u64);
        }
    }
}

#[test]
fn teams_taking_several_rows() {
    // Enough rows that each team takes several in turn (w and b kept in registers), the last ones
    // partial: rows of 5 (one invocation each, 8 rows), 40 (a subgroup, 8) and 1000 (four subgroups, 3).
    for (rows, c, iters) in [(64 * 256 * 8 + 13, 5, 8), (8 * 256 * 8 + 37, 40, 8), (2 * 256 * 3 + 1, 1000, 3)] {
        for (i, gpu) in [gpu(), gpu_without_subgroups()].into_iter().enumerate() {
            let label = case(gpu, rows, c, 1e-6, Act::None, -3.0, 3.0, 80 + i as u64);
            assert!(label.contains(&format!(", {iters} rows]")), "{label}");
        }
    }
}

#[test]
fn activation_epilogues() {
    // The activations themselves are tested in tests/it/elementwise.rs; here the epilogue (ReLU in
    // views_in_larger_buffers). Each activation is a pipeline compiled on first use.
    for (i, act) in [Act::Gelu, Act::Silu].into_iter().enumerate() {
        case(gpu(), 37, 40, 1e-6, act, -2.0, 2.0, 50 + i as u64);
    }
}

#[test]
fn offset_mean_and_small_variance() {
    // Values near 100 with spread 1e-2: the two-pass variance keeps them apart; eps matters.
    case(gpu(), 19, 256, 1e-5, Act::None, 100.0, 100.01, 60);
}

#[test]
fn views_in_larger_buffers() {
    let gpu = gpu();
    let mut rng = Rng::new(70);
    let (rows, c) = (9, 40);
    let buf = rng.vec(rows * c + 8, -2.0, 2.0);
    let params = rng.vec(2 * c + 3, 0.5, 1.5);
    let bt = gpu.upload(&buf, &[buf.len()]).unwrap();
    let pt = gpu.upload(&params, &[params.len()]).unwrap();
    let (x, w, b) = (bt.view(5, &[rows, c]).unwrap(), pt.view(1, &[c]).unwrap(), pt.view(1 + c, &[c]).unwrap());
    let ob = gpu.zeros(&[rows * c + 4], DType::F32).unwrap();
    let out = ob.view(4, &[rows, c]).unwrap();
    gpu.run(&[&layer_norm(gpu, &x, &w, &b, 1e-6, Act::Relu, &out).unwrap()]).unwrap();
    let mut want = vec![0.0; 4];
    want.extend(reference::layer_norm(
        &buf[5..5 + rows * c],
        c,
        &params[1..1 + c],
        &params[1 + c..1 + 2 * c],
        1e-6,
        Act::Relu,
    ));
    assert_close(gpu, &ob, &want, TOL, "views");
}

#[test]
fn bad_arguments_are_errors() {
    let gpu = gpu();
    let x = gpu.zeros(&[4, 10], DType::F32).unwrap();
    let w = gpu.zeros(&[10], DType::F32).unwrap();
    let w9 = gpu.zeros(&[9], DType::F32).unwrap();
    let out = gpu.zeros(&[4, 10], DType::F32).unwrap();
    let small = gpu.zeros(&[3, 10], DType::F32).unwrap();
    assert!(layer_norm(gpu, &x, &w9, &w, 1e-6, Act::None, &out).is_err(), "weight of 9");
    assert!(layer_norm(gpu, &x, &w, &w9, 1e-6, Act::None, &out).is_err(), "bias of 9");
    assert!(layer_norm(gpu, &x, &w, &w, 1e-6, Act::None, &small).is_err(), "output size");
    assert!(layer_norm(gpu, &x, &w, &w, -1.0, Act::None, &out).is_err(), "negative eps");
    assert!(layer_norm(gpu, &x, &w, &w, f32::NAN, Act::None, &out).is_err(), "NaN eps");
    assert!(layer_norm(gpu, &x, &w, &w, 1e-6, Act::None, &x).is_err(), "aliasing");
    let empty = gpu.zeros(&[0, 10], DType::F32).unwrap();
    let err = layer_norm(gpu, &empty, &w, &w, 1e-6, Act::None, &empty).unwrap_err().to_string();
    assert!(err.contains("empty"), "{err}");
    let ints = gpu.zeros(&[4, 10], DType::U32).unwrap();
    assert!(layer_norm(gpu, &ints, &w, &w, 1e-6, Act::None, &out).is_err(), "u32 input");
}
