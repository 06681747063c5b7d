//! rms_norm.wgsl against reference::rms_norm: row lengths of every class (one invocation per row,
//! a subgroup, several subgroups, a whole workgroup, streamed from memory), values that meet eps,
//! views, with and without subgroups; bad arguments are errors.
use crate::common;

use bevdilation::ops::rms_norm::rms_norm;
use bevdilation::reference::{rms_norm as reference, Rng, Tol};
use bevdilation::{DType, Gpu};
use common::{assert_close, gpu, gpu_without_subgroups};

/// Outputs are O(1): the f32 sum of up to 9000 squares (all terms positive: no cancellation) loses well under
/// 1e-6 relative, rsqrt 2 ulp, two products 1 ulp each (2.4e-7 relative measured on lavapipe):
/// 2e-6 relative, 1e-6 absolute for outputs near 0.
const TOL: Tol = Tol { abs: 1e-6, rel: 2e-6 };

fn case(gpu: &Gpu, rows: usize, c: usize, eps: f32, seed: u64) -> String {
    let mut rng = Rng::new(seed);
    let x = rng.vec(rows * c, -3.0, 3.0);
    let w = rng.vec(c, 0.5, 1.5);
    let xt = gpu.upload(&x, &[rows, c]).unwrap();
    let wt = gpu.upload(&w, &[c]).unwrap();
    let out = gpu.zeros(&[rows, c], DType::F32).unwrap();
    let k = rms_norm(gpu, &xt, &wt, eps, &out).unwrap();
    gpu.run(&[&k]).unwrap();
    let want = reference::rms_norm(&x, c, &w, eps);
    assert_close(gpu, &out, &want, TOL, &format!("{rows} rows of {c}, eps {eps}, {}", k.label));
    k.label.clone()
}

#[test]
fn rows_of_every_length() {
    // Teams as in tests/it/softmax.rs: 1 (up to 16), 8 (17..256), 16, 32, 256, streamed (9000).
    // Each length is a pipeline compiled on first use: the portable variant gets a subset.
    for (i, c) in [1usize, 5, 16, 17, 40, 256, 300, 1000, 5000, 9000].into_iter().enumerate() {
        let rows = if c >= 1000 { 3 } else { 67 };
        case(gpu(), rows, c, 1e-5, 10 + i as u64);
        if [5, 40, 300, 5000, 9000].contains(&c) {
            case(gpu_without_subgroups(), rows, c, 1e-5, 30 + i as u64);
        }
    }
}

#[test]
fn teams_taking_several_rows() {
    // Enough rows that each team takes several in turn (w kept in registers), the last ones partial:
    // rows of 5 (one invocation each, 8 rows), 40 (a subgroup, 8) and 1000 (four subgroups, 3).
    for (rows, c, iters) in [(64 * 256 * 8 + 13, 5, 8), (8 * 256 * 8 + 37, 40, 8), (2 * 256 * 3 + 1, 1000, 3)] {
        for (i, gpu) in [gpu(), gpu_without_subgroups()].into_iter().enumerate() {
            let label = case(gpu, rows, c, 1e-5, 80 + i as u64);
            assert!(label.contains(&format!(", {iters} rows]")), "{label}");
        }
    }
}

#[test]
fn tiny_values_meet_eps() {
    let gpu = gpu();
    // mean(x^2) ~ 3e-6, comparable to eps = 1e-5.
    let mut rng = Rng::new(40);
    let (rows, c) = (5, 64);
    let x: Vec<f32> = rng.vec(rows * c, -3e-3, 3e-3);
    let w = rng.vec(c, 0.5, 1.5);
    let (xt, wt) = (gpu.upload(&x, &[rows, c]).unwrap(), gpu.upload(&w, &[c]).unwrap());
    let out = gpu.zeros(&[rows, c], DType::F32).unwrap();
    gpu.run(&[&rms_norm(gpu, &xt, &wt, 1e-5, &out).unwrap()]).unwrap();
    assert_close(gpu, &out, &reference::rms_norm(&x, c, &w, 1e-5), TOL, "tiny values");
}

#[test]
fn views_in_larger_buffers() {
    let gpu = gpu();
    let mut rng = Rng::new(41);
    let (rows, c) = (7, 33);
    let buf = rng.vec(rows * c + 6, -2.0, 2.0);
    let wb = rng.vec(c + 2, 0.5, 1.5);
    let (bt, wbt) = (gpu.upload(&buf, &[buf.len()]).unwrap(), gpu.upload(&wb, &[wb.len()]).unwrap());
    let (x, w) = (bt.view(6, &[rows, c]).unwrap(), wbt.view(2, &[c]).unwrap());
    let ob = gpu.zeros(&[rows * c + 3], DType::F32).unwrap();
    let out = ob.view(3, &[rows, c]).unwrap();
    gpu.run(&[&rms_norm(gpu, &x, &w, 1e-5, &out).unwrap()]).unwrap();
    let mut want = vec![0.0; 3];
    want.extend(reference::rms_norm(&buf[6..], c, &wb[2..], 1e-5));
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
    assert!(rms_norm(gpu, &x, &w9, 1e-5, &out).is_err(), "weight of 9");
    assert!(rms_norm(gpu, &x, &w, 1e-5, &small).is_err(), "output size");
    assert!(rms_norm(gpu, &x, &w, f32::INFINITY, &out).is_err(), "infinite eps");
    assert!(rms_norm(gpu, &x, &w, 1e-5, &x).is_err(), "aliasing");
    let empty = gpu.zeros(&[0, 10], DType::F32).unwrap();
    let err = rms_norm(gpu, &empty, &w, 1e-5, &empty).unwrap_err().to_string();
    assert!(err.contains("empty"), "{err}");
    let ints = gpu.zeros(&[4, 10], DType::I32).unwrap();
    assert!(rms_norm(gpu, &ints, &w, 1e-5, &out).is_err(), "i32 input");
}
