//! max_pool2d.wgsl against reference::max_pool2d: the ResNet stem pooling, other windows, strides
//! and paddings, 1x1 maps, windows that hang into the padding on every side, -inf inputs, batches,
//! views; bad arguments are errors. A maximum is exact: the tolerance is zero.
use crate::common;

use bevdilation::ops::max_pool2d::{max_pool2d, Pool2d};
use bevdilation::reference::{max_pool2d as reference, Rng, Tol};
use bevdilation::DType;
use common::{assert_close, gpu};

const EXACT: Tol = Tol { abs: 0.0, rel: 0.0 };

#[test]
fn windows_strides_paddings() {
    let gpu = gpu();
    let mut rng = Rng::new(1);
    let pools = [
        Pool2d::RESNET_STEM,
        Pool2d { kernel: [2, 2], stride: [2, 2], padding: [0, 0] },
        Pool2d { kernel: [3, 2], stride: [1, 2], padding: [1, 0] },
        Pool2d { kernel: [5, 5], stride: [3, 2], padding: [2, 1] },
        Pool2d { kernel: [1, 1], stride: [1, 1], padding: [0, 0] },
    ];
    for (c, h, w) in [(3, 17, 23), (5, 1, 1), (2, 2, 3), (1, 40, 7)] {
        let x = rng.vec(c * h * w, -5.0, 5.0);
        let xt = gpu.upload(&x, &[c, h, w]).unwrap();
        for pool in pools {
            let Ok([ho, wo]) = pool.output_size([h, w]) else {
                continue;
            };
            let out = gpu.zeros(&[c, ho, wo], DType::F32).unwrap();
            gpu.run(&[&max_pool2d(gpu, &xt, pool, &out).unwrap()]).unwrap();
            let want = reference::max_pool2d(&x, [c, h, w], pool.kernel, pool.stride, pool.padding);
            assert_close(gpu, &out, &want, EXACT, &format!("{pool:?} on [{c},{h},{w}]"));
        }
    }
}

#[test]
fn padding_never_wins() {
    let gpu = gpu();
    // All inputs negative (and one -inf): zero padding would win; PyTorch's -inf padding does not.
    let mut rng = Rng::new(2);
    let (c, h, w) = (2, 6, 5);
    let mut x: Vec<f32> = rng.vec(c * h * w, -9.0, -1.0);
    x[0] = f32::NEG_INFINITY;
    let xt = gpu.upload(&x, &[c, h, w]).unwrap();
    let pool = Pool2d::RESNET_STEM;
    let [ho, wo] = pool.output_size([h, w]).unwrap();
    let out = gpu.zeros(&[c, ho, wo], DType::F32).unwrap();
    gpu.run(&[&max_pool2d(gpu, &xt, pool, &out).unwrap()]).unwrap();
    let want = reference::max_pool2d(&x, [c, h, w], pool.kernel, pool.stride, pool.padding);
    assert!(want.iter().all(|&v| v < 0.0));
    assert_close(gpu, &out, &want, EXACT, "negative inputs");
    // A 1x1 map whose only value is -inf gives -inf.
    let one = gpu.upload(&[f32::NEG_INFINITY], &[1, 1, 1]).unwrap();
    let out1 = gpu.zeros(&[1, 1, 1], DType::F32).unwrap();
    gpu.run(&[&max_pool2d(gpu, &one, pool, &out1).unwrap()]).unwrap();
    assert_close(gpu, &out1, &[f32::NEG_INFINITY], EXACT, "-inf alone");
}

#[test]
fn resnet_stem_batch_and_views() {
    let gpu = gpu();
    let mut rng = Rng::new(3);
    // [N=2, C=3, 33, 45]; more than one workgroup of outputs, not a multiple of 256.
    let (n, c, h, w) = (2, 3, 33, 45);
    let x = rng.vec(n * c * h * w + 10, -5.0, 5.0);
    let bt = gpu.upload(&x, &[x.len()]).unwrap();
    let xt = bt.view(10, &[n, c, h, w]).unwrap();
    let pool = Pool2d::RESNET_STEM;
    let [ho, wo] = pool.output_size([h, w]).unwrap();
    assert_eq!([ho, wo], [17, 23]);
    let ob = gpu.zeros(&[n * c * ho * wo + 3], DType::F32).unwrap();
    let out = ob.view(3, &[n, c, ho, wo]).unwrap();
    gpu.run(&[&max_pool2d(gpu, &xt, pool, &out).unwrap()]).unwrap();
    let mut want = vec![0.0; 3];
    want.extend(reference::max_pool2d(&x[10..], [n * c, h, w], pool.kernel, pool.stride, pool.padding));
    assert_close(gpu, &ob, &want, EXACT, "batch of 2 in views");
}

#[test]
fn bad_arguments_are_errors() {
    let gpu = gpu();
    let x = gpu.zeros(&[3, 8, 8], DType::F32).unwrap();
    let out = gpu.zeros(&[3, 4, 4], DType::F32).unwrap();
    let stem = Pool2d::RESNET_STEM;
    assert!(max_pool2d(gpu, &x, stem, &out).is_ok());
    assert!(max_pool2d(gpu, &x, stem, &gpu.zeros(&[3, 4, 5], DType::F32).unwrap()).is_err(), "output shape");
    let wide_pad = Pool2d { kernel: [3, 3], stride: [1, 1], padding: [2, 2] };
    assert!(max_pool2d(gpu, &x, wide_pad, &out).is_err(), "padding over kernel / 2");
    let zero_stride = Pool2d { kernel: [3, 3], stride: [0, 1], padding: [0, 0] };
    assert!(max_pool2d(gpu, &x, zero_stride, &out).is_err(), "zero stride");
    let big = Pool2d { kernel: [9, 9], stride: [1, 1], padding: [0, 0] };
    assert!(max_pool2d(gpu, &x, big, &out).is_err(), "window larger than the input");
    assert!(max_pool2d(gpu, &gpu.zeros(&[8], DType::F32).unwrap(), stem, &out).is_err(), "1-D input");
    assert!(max_pool2d(gpu, &x, stem, &x).is_err(), "aliasing");
    let empty = gpu.zeros(&[0, 8, 8], DType::F32).unwrap();
    let err = max_pool2d(gpu, &empty, stem, &gpu.zeros(&[0, 4, 4], DType::F32).unwrap()).unwrap_err().to_string();
    assert!(err.contains("empty"), "{err}");
}
