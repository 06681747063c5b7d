//! ops::batch_norm (host-side folding) against reference::batch_norm applied after the unfolded
//! layer: a conv2d (with and without bias) and a Linear computed directly here, and the per-channel
//! scale/shift run as an element-wise epilogue on the GPU; bad arguments are errors.
use crate::common;

use bevdilation::ops::batch_norm::BatchNorm;
use bevdilation::ops::elementwise::{binary, Act, BinaryOp};
use bevdilation::reference::{batch_norm as reference, compare, Rng, Tol};
use bevdilation::DType;
use common::{assert_close, gpu};

/// Folding rounds the scaled weights and bias to f32 once (f64 products); the folded and unfolded
/// layers then sum 27..64 products in f32 in the same order, each rounding differently: a few ulp of
/// the O(10) sums. 1e-5 relative, 1e-5 absolute for outputs near 0.
const TOL: Tol = Tol { abs: 1e-5, rel: 1e-5 };

fn random_bn(rng: &mut Rng, c: usize, eps: f32) -> BatchNorm {
    BatchNorm::new(rng.vec(c, 0.5, 2.0), rng.vec(c, -1.0, 1.0), rng.vec(c, -1.0, 1.0), rng.vec(c, 0.01, 3.0), eps)
        .unwrap()
}

/// Direct conv2d, stride 1, padding 1, 3x3: weights [out, in, 3, 3], input [in, h, w].
fn conv3x3(x: &[f32], [cin, h, w]: [usize; 3], wt: &[f32], cout: usize, bias: Option<&[f32]>) -> Vec<f32> {
    let mut out = vec![0.0f32; cout * h * w];
    for o in 0..cout {
        for y in 0..h {
            for xx in 0..w {
                let mut s = bias.map_or(0.0, |b| b[o]);
                for i in 0..cin {
                    for ky in 0..3 {
                        for kx in 0..3 {
                            let (sy, sx) = (y as isize + ky as isize - 1, xx as isize + kx as isize - 1);
                            if sy >= 0 && sy < h as isize && sx >= 0 && sx < w as isize {
                                s += wt[((o * cin + i) * 3 + ky) * 3 + kx] * x[(i * h + sy as usize) * w + sx as usize];
                            }
                        }
                    }
                }
                out[(o * h + y) * w + xx] = s;
            }
        }
    }
    out
}

#[test]
fn folded_conv_matches_conv_then_bn() {
    let mut rng = Rng::new(1);
    let (cin, cout, h, w) = (3, 5, 6, 7);
    let x = rng.vec(cin * h * w, -2.0, 2.0);
    for (eps, with_bias) in [(1e-5f32, false), (1e-3, true)] {
        let wt = rng.vec(cout * cin * 9, -1.0, 1.0);
        let bias = with_bias.then(|| rng.vec(cout, -1.0, 1.0));
        let bn = random_bn(&mut rng, cout, eps);
        let want = reference::batch_norm(&conv3x3(&x, [cin, h, w], &wt, cout, bias.as_deref()), h * w, &bn);
        let mut folded = wt.clone();
        let new_bias = bn.fold_into(&mut folded, bias.as_deref()).unwrap();
        let got = conv3x3(&x, [cin, h, w], &folded, cout, Some(&new_bias));
        let worst = compare(&got, &want, TOL).unwrap();
        assert!(worst.ratio <= 1.0, "eps {eps} bias {with_bias}: {worst:?}");
    }
}

#[test]
fn folded_linear_matches_linear_then_bn() {
    let mut rng = Rng::new(2);
    // Linear(8 -> 16) on 10 rows: y[n, o] = sum_i W[o, i] x[n, i] + b[o]; BN1d over o.
    let (n, cin, cout) = (10, 8, 16);
    let x = rng.vec(n * cin, -2.0, 2.0);
    let wt = rng.vec(cout * cin, -1.0, 1.0);
    let b = rng.vec(cout, -1.0, 1.0);
    let bn = random_bn(&mut rng, cout, 1e-5);
    let linear = |wt: &[f32], b: &[f32]| -> Vec<f32> {
        // Channels-first [cout, n] so that the reference BN sees [C, inner].
        let mut y = vec![0.0f32; cout * n];
        for o in 0..cout {
            for r in 0..n {
                y[o * n + r] = b[o] + (0..cin).map(|i| wt[o * cin + i] * x[r * cin + i]).sum::<f32>();
            }
        }
        y
    };
    let want = reference::batch_norm(&linear(&wt, &b), n, &bn);
    let mut folded = wt.clone();
    let nb = bn.fold_into(&mut folded, Some(&b)).unwrap();
    let worst = compare(&linear(&folded, &nb), &want, TOL).unwrap();
    assert!(worst.ratio <= 1.0, "{worst:?}");
}

#[test]
fn scale_shift_epilogue_on_the_gpu() {
    // A BN after an add or ReLU: y = x * scale[c] + shift[c] with the element-wise kernels.
    let gpu = gpu();
    let mut rng = Rng::new(3);
    let (c, hw) = (6, 77);
    let x = rng.vec(c * hw, -3.0, 3.0);
    let bn = random_bn(&mut rng, c, 1e-3);
    let (scale, shift) = bn.fold_scale_shift();
    let xt = gpu.upload(&x, &[c, hw]).unwrap();
    let (st, ht) = (gpu.upload(&scale, &[c]).unwrap(), gpu.upload(&shift, &[c]).unwrap());
    let tmp = gpu.zeros(&[c, hw], DType::F32).unwrap();
    let out = gpu.zeros(&[c, hw], DType::F32).unwrap();
    let k1 = binary(gpu, BinaryOp::Mul, Act::None, &xt, &st, hw, &tmp).unwrap();
    let k2 = binary(gpu, BinaryOp::Add, Act::None, &tmp, &ht, hw, &out).unwrap();
    gpu.run(&[&k1, &k2]).unwrap();
    // scale and shift are rounded to f32, then one product and one sum: a few ulp of O(10) values.
    assert_close(gpu, &out, &reference::batch_norm(&x, hw, &bn), Tol { abs: 2e-6, rel: 2e-6 }, "scale/shift");
}

#[test]
fn bad_arguments_are_errors() {
    let v = |n: usize| vec![1.0f32; n];
    assert!(BatchNorm::new(v(4), v(4), v(3), v(4), 1e-5).is_err(), "running_mean of 3");
    assert!(BatchNorm::new(v(4), v(4), v(4), vec![-1.0; 4], 1e-5).is_err(), "negative variance");
    assert!(BatchNorm::new(v(4), v(4), v(4), vec![0.0; 4], 0.0).is_err(), "zero variance and eps");
    let bn = BatchNorm::new(v(4), v(4), v(4), v(4), 1e-5).unwrap();
    assert!(bn.fold_into(&mut v(10), None).is_err(), "10 weights for 4 channels");
    assert!(bn.fold_into(&mut v(8), Some(&v(3))).is_err(), "bias of 3");
    let mut broken = bn.clone();
    broken.bias.pop();
    assert!(broken.fold_into(&mut v(8), None).is_err(), "fields edited to mismatch");
    assert_eq!(bn.fold_into(&mut v(8), None).unwrap().len(), 4);
}
