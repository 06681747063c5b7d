//! upsample_nearest.wgsl against reference::upsample_nearest: the FPN's 2x steps, non-integer
//! ratios (where PyTorch's f32 index rounding matters), down-sampling, 1x1 maps, the fused add and the
//! in-place accumulation, batches, views; bad arguments are errors. Copies and one f32 addition are
//! exact: the tolerance is zero.
use crate::common;

use bevdilation::ops::upsample_nearest::{upsample_nearest, upsample_nearest_accumulate};
use bevdilation::reference::{upsample_nearest as reference, Rng, Tol};
use bevdilation::DType;
use common::{assert_close, gpu};

const EXACT: Tol = Tol { abs: 0.0, rel: 0.0 };

#[test]
fn pytorch_source_indices() {
    // PyTorch's nearest_idx (aten/src/ATen/native/cpu/UpSampleKernel.cpp), worked by hand.
    let idx = |n: usize, m: usize| (0..m).map(|d| reference::source_index(d, n, m)).collect::<Vec<_>>();
    assert_eq!(idx(3, 7), [0, 0, 0, 1, 1, 2, 2]);
    assert_eq!(idx(5, 3), [0, 1, 3]);
    assert_eq!(idx(4, 8), [0, 0, 1, 1, 2, 2, 3, 3]);
    assert_eq!(idx(1, 4), [0, 0, 0, 0]);
}

#[test]
fn sizes_and_ratios() {
    let gpu = gpu();
    let mut rng = Rng::new(1);
    let cases = [
        ([4, 8, 22], [16, 44]),
        ([3, 7, 11], [23, 29]),
        ([2, 1, 1], [5, 3]),
        ([2, 9, 10], [4, 3]),
        ([1, 5, 5], [5, 5]),
        ([3, 13, 17], [50, 100]),
    ];
    for ([c, hi, wi], [ho, wo]) in cases {
        let x = rng.vec(c * hi * wi, -3.0, 3.0);
        let xt = gpu.upload(&x, &[c, hi, wi]).unwrap();
        let out = gpu.zeros(&[c, ho, wo], DType::F32).unwrap();
        gpu.run(&[&upsample_nearest(gpu, &xt, None, &out).unwrap()]).unwrap();
        let want = reference::upsample_nearest(&x, [c, hi, wi], [ho, wo]);
        assert_close(gpu, &out, &want, EXACT, &format!("[{c},{hi},{wi}] -> [{ho},{wo}]"));
    }
}

#[test]
fn fused_add_and_accumulate() {
    let gpu = gpu();
    let mut rng = Rng::new(2);
    // The FPN top-down step on a batch of two: [2, 5, 6, 11] -> [2, 5, 12, 22] plus a lateral.
    let (n, c, hi, wi, ho, wo) = (2, 5, 6, 11, 12, 22);
    let x = rng.vec(n * c * hi * wi, -3.0, 3.0);
    let lat = rng.vec(n * c * ho * wo, -3.0, 3.0);
    let xt = gpu.upload(&x, &[n, c, hi, wi]).unwrap();
    let latt = gpu.upload(&lat, &[n, c, ho, wo]).unwrap();
    let up = reference::upsample_nearest(&x, [n * c, hi, wi], [ho, wo]);
    let want: Vec<f32> = up.iter().zip(&lat).map(|(u, l)| u + l).collect();
    let out = gpu.zeros(&[n, c, ho, wo], DType::F32).unwrap();
    gpu.run(&[&upsample_nearest(gpu, &xt, Some(&latt), &out).unwrap()]).unwrap();
    assert_close(gpu, &out, &want, EXACT, "out = up(x) + lat");
    gpu.run(&[&upsample_nearest_accumulate(gpu, &xt, &latt).unwrap()]).unwrap();
    assert_close(gpu, &latt, &want, EXACT, "lat += up(x)");
}

#[test]
fn views_in_larger_buffers() {
    let gpu = gpu();
    let mut rng = Rng::new(3);
    let (c, hi, wi, ho, wo) = (3, 4, 5, 9, 11);
    let buf = rng.vec(c * hi * wi + 7, -3.0, 3.0);
    let addb = rng.vec(c * ho * wo + 2, -3.0, 3.0);
    let bt = gpu.upload(&buf, &[buf.len()]).unwrap();
    let at = gpu.upload(&addb, &[addb.len()]).unwrap();
    let ob = gpu.zeros(&[c * ho * wo + 5], DType::F32).unwrap();
    let (x, add, out) =
        (bt.view(7, &[c, hi, wi]).unwrap(), at.view(2, &[c, ho, wo]).unwrap(), ob.view(5, &[c, ho, wo]).unwrap());
    gpu.run(&[&upsample_nearest(gpu, &x, Some(&add), &out).unwrap()]).unwrap();
    let up = reference::upsample_nearest(&buf[7..], [c, hi, wi], [ho, wo]);
    let mut want = vec![0.0; 5];
    want.extend(up.iter().zip(&addb[2..]).map(|(u, a)| u + a));
    assert_close(gpu, &ob, &want, EXACT, "views");
}

#[test]
fn bad_arguments_are_errors() {
    let gpu = gpu();
    let x = gpu.zeros(&[3, 4, 4], DType::F32).unwrap();
    let out = gpu.zeros(&[3, 8, 8], DType::F32).unwrap();
    assert!(upsample_nearest(gpu, &x, None, &gpu.zeros(&[2, 8, 8], DType::F32).unwrap()).is_err(), "channels");
    assert!(upsample_nearest(gpu, &x, None, &gpu.zeros(&[3, 64], DType::F32).unwrap()).is_err(), "rank");
    assert!(upsample_nearest(gpu, &x, Some(&x), &out).is_err(), "add of the input's shape");
    assert!(upsample_nearest(gpu, &x, Some(&out), &out).is_err(), "add aliasing the output");
    assert!(upsample_nearest_accumulate(gpu, &x, &x).is_err(), "aliasing");
    let empty = gpu.zeros(&[3, 0, 4], DType::F32).unwrap();
    let err = upsample_nearest(gpu, &empty, None, &out).unwrap_err().to_string();
    assert!(err.contains("empty"), "{err}");
    assert!(upsample_nearest(gpu, &gpu.zeros(&[3, 4, 4], DType::U32).unwrap(), None, &out).is_err(), "u32");
}
