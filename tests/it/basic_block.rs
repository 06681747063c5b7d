//! model::basic_block (folded BN, fused residual + ReLU) against reference::basic_block (the layers
//! applied one by one): with and without the downsample branch, stride 1 and 2 on odd and 1-pixel
//! maps, widths that differ, the output written into a view; a stride-2 block without a downsample
//! branch is a load error.
use crate::common;

use bevdilation::model::basic_block::BasicBlock;
use bevdilation::model::params::ParamMap;
use bevdilation::reference::{basic_block as reference, Rng, Tol};
use bevdilation::DType;
use common::{assert_close, gpu};

/// Two chained 3x3 convs (K = 9*cin and 9*cout <= 90 terms of values ~1 and weights ±1/sqrt(K)),
/// BN folded into the weights on the host (one extra rounding per weight): errors near 1e-6
/// relative per conv; 1e-5 leaves room for the f32 accumulation order over K (ops::conv2d's own
/// tolerance, 5*K*6e-8, is 2.7e-5 at K = 90).
const TOL: Tol = Tol { abs: 3e-5, rel: 3e-5 };

#[test]
fn random_blocks_match_the_reference() {
    let gpu = gpu();
    let mut rng = Rng::new(41);
    for (cin, cout, stride, ds, h, w) in [
        (5, 7, 1, true, 9, 6),
        (8, 8, 1, false, 7, 5),
        (6, 10, 2, true, 9, 7),
        (3, 3, 2, true, 1, 4),
        (12, 12, 1, false, 1, 1),
        (10, 6, 2, true, 8, 11),
    ] {
        let mut p = ParamMap::new();
        BasicBlock::random_params(&mut p, &mut rng, "blk", cin, cout, ds);
        let x = rng.vec(cin * h * w, -1.0, 1.0);
        let block = BasicBlock::load(gpu, &p, "blk", stride).unwrap();
        let (ho, wo) = block.out_size(h, w).unwrap();
        let xt = gpu.upload(&x, &[cin, h, w]).unwrap();
        // The output is a view 3 elements into a larger buffer (as when writing into a concat).
        let big = gpu.zeros(&[cout * ho * wo + 5], DType::F32).unwrap();
        let out = big.view(3, &[cout, ho, wo]).unwrap();
        let passes = block.kernels(gpu, &xt, &out).unwrap();
        gpu.run(&passes.kernels()).unwrap();
        let (want, shape) = reference::basic_block(&p, "blk", stride, &x, [cin, h, w]).unwrap();
        assert_eq!(shape, [cout, ho, wo]);
        let full = [vec![0.0; 3], want, vec![0.0; 2]].concat();
        assert_close(gpu, &big, &full, TOL, &format!("{cin}->{cout} s{stride} ds {ds} {h}x{w}"));
    }
}

#[test]
fn bad_blocks_are_errors() {
    let gpu = gpu();
    let mut rng = Rng::new(42);
    let mut p = ParamMap::new();
    BasicBlock::random_params(&mut p, &mut rng, "plain", 4, 4, false);
    BasicBlock::random_params(&mut p, &mut rng, "widen", 4, 6, false);
    assert!(BasicBlock::load(gpu, &p, "plain", 2).is_err(), "stride 2 needs a downsample");
    assert!(BasicBlock::load(gpu, &p, "widen", 1).is_err(), "4 -> 6 needs a downsample");
    assert!(BasicBlock::load(gpu, &p, "missing", 1).is_err(), "no such block");
    let b = BasicBlock::load(gpu, &p, "plain", 1).unwrap();
    let x = gpu.zeros(&[5, 3, 3], DType::F32).unwrap();
    assert!(b.kernels(gpu, &x, &gpu.zeros(&[4, 3, 3], DType::F32).unwrap()).is_err(), "5 channels into a 4-wide block");
}
