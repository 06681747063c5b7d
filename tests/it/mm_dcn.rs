//! model::mm_dcn (MM-DCN and BasicBlockDCN: folded BN and layer scales, packed offset+mask Linear
//! with the in-kernel softmax, GELU in fc1's epilogue, tiled layout transposes) against
//! reference::mm_dcn (the original's module order, separate Linears, explicit softmax): random
//! weights with G in {1, 2, 4, 8, 16}, channels per group 3, 5 and 6 (not powers of two), image
//! widths 3..8, H != W, odd sizes and 1-pixel rows; the packed offsets and masks checked too.
use crate::common;

use bevdilation::model::mm_dcn::{BasicBlockDcn, MmDcn};
use bevdilation::model::params::ParamMap;
use bevdilation::reference::dcnv3::softmax_groups;
use bevdilation::reference::{mm_dcn as reference, Rng, Tol};
use bevdilation::{DType, Gpu, Tensor};
use common::gpu;

/// `common::assert_close`, printing the worst error first (`--nocapture` shows the margins).
fn assert_close(gpu: &Gpu, t: &Tensor, want: &[f32], tol: Tol, what: &str) {
    let got: Vec<f32> = gpu.download(t).unwrap();
    if let Ok(m) = bevdilation::reference::compare(&got, want, tol) {
        eprintln!("{what}: max |err| {:.3e}, {:.3} of the tolerance", m.max_abs_err, m.ratio);
    }
    common::assert_close(gpu, t, want, tol, what);
}

/// (C, Ci, G, H, W).
const CASES: [(usize, usize, usize, usize, usize); 6] =
    [(6, 3, 1, 5, 7), (12, 5, 2, 7, 4), (20, 4, 4, 3, 9), (24, 8, 8, 6, 5), (48, 8, 16, 5, 3), (12, 4, 4, 1, 6)];

/// The guide passes three convolutions (K up to 56*9 = 504 terms), a LayerNorm and a Linear before
/// the offsets; f32 sums of K terms of O(1) values with weights ±1/sqrt(K) err by about
/// sqrt(K) * 6e-8 ≈ 1.3e-6 (random-walk rounding), the LayerNorm divides by the row's standard
/// deviation (O(1) here); bilinear sampling is Lipschitz in the position with slope |v| <= a few,
/// and the softmax and the last Linears add their own rounding. Measured worst on lavapipe: 1.2e-6
/// (block outputs), 9.5e-7 (offsets); 1e-5 is an 8x margin.
const TOL: Tol = Tol { abs: 1e-5, rel: 1e-5 };

/// Splits a packed `[H*W, G*27]` download into offsets `[H*W, G*18]` and softmaxed masks `[H*W, G*9]`.
fn unpack(packed: &[f32], groups: usize) -> (Vec<f32>, Vec<f32>) {
    let (mut off, mut logits) = (Vec::new(), Vec::new());
    for px in packed.chunks(groups * 27) {
        off.extend_from_slice(&px[..groups * 18]);
        logits.extend_from_slice(&px[groups * 18..]);
    }
    (off, softmax_groups(&logits, 9))
}

fn check_offsets(gpu: &Gpu, offset_mask: &Tensor, groups: usize, want: &reference::MmDcnOut, what: &str) {
    let (off, mask) = unpack(&gpu.download::<f32>(offset_mask).unwrap(), groups);
    let o = gpu.upload(&off, &[off.len()]).unwrap();
    let m = gpu.upload(&mask, &[mask.len()]).unwrap();
    assert_close(gpu, &o, &want.offset, TOL, &format!("{what}: offsets"));
    assert_close(gpu, &m, &want.mask, TOL, &format!("{what}: masks"));
}

#[test]
fn random_modules_match_the_reference() {
    let gpu = gpu();
    let mut rng = Rng::new(51);
    for (c, ci, g, h, w) in CASES {
        let what = format!("MM-DCN C{c} Ci{ci} G{g} {h}x{w}");
        let mut p = ParamMap::new();
        MmDcn::random_params(&mut p, &mut rng, "dcn", c, ci, g);
        let x = rng.vec(c * h * w, -1.0, 1.0);
        let img = rng.vec(ci * h * w, -1.0, 1.0);
        let m = MmDcn::load(gpu, &p, "dcn", g).unwrap();
        let x_cat = gpu.upload(&[x.clone(), img.clone()].concat(), &[c + ci, h, w]).unwrap();
        let x_cl = gpu.upload(&bevdilation::reference::copy::transpose(&x, c, h * w), &[h * w, c]).unwrap();
        let out = gpu.zeros(&[h * w, c], DType::F32).unwrap();
        let run = m.kernels(gpu, &x_cat, &x_cl, &out).unwrap();
        gpu.run(&run.passes.kernels()).unwrap();
        let want = reference::mm_dcn(&p, "dcn", g, &x, &img, [c, h, w]).unwrap();
        check_offsets(gpu, &run.offset_mask, g, &want, &what);
        assert_close(gpu, &out, &want.out, TOL, &what);
    }
}

#[test]
fn random_blocks_match_the_reference() {
    let gpu = gpu();
    let mut rng = Rng::new(52);
    for (i, (c, ci, g, h, w)) in CASES.into_iter().enumerate() {
        let hidden = [2, 4, 3][i % 3] * c;
        let what = format!("BasicBlockDCN C{c} Ci{ci} G{g} hidden {hidden} {h}x{w}");
        let mut p = ParamMap::new();
        BasicBlockDcn::random_params(&mut p, &mut rng, "blk", [c, ci, g, hidden]);
        let x = rng.vec(c * h * w, -1.0, 1.0);
        let img = rng.vec(ci * h * w, -1.0, 1.0);
        let b = BasicBlockDcn::load(gpu, &p, "blk", g).unwrap();
        let x_cat = gpu.upload(&[x.clone(), img.clone()].concat(), &[c + ci, h, w]).unwrap();
        // The output is the first channels of another concat buffer (how the SBDB chains blocks).
        let next = gpu.zeros(&[c + 2, h, w], DType::F32).unwrap();
        let out = next.view(0, &[c, h, w]).unwrap();
        let run = b.kernels(gpu, &x_cat, &out).unwrap();
        gpu.run(&run.kernels()).unwrap();
        let (want, internals) = reference::basic_block_dcn(&p, "blk", g, &x, &img, [c, h, w]).unwrap();
        check_offsets(gpu, &run.dcn.offset_mask, g, &internals, &what);
        let full = [want, vec![0.0; 2 * h * w]].concat();
        assert_close(gpu, &next, &full, TOL, &what);
    }
}

#[test]
fn bad_shapes_are_errors() {
    let gpu = gpu();
    let mut rng = Rng::new(53);
    let mut p = ParamMap::new();
    MmDcn::random_params(&mut p, &mut rng, "dcn", 12, 4, 4);
    assert!(MmDcn::load(gpu, &p, "dcn", 5).is_err(), "12 channels in 5 groups");
    assert!(MmDcn::load(gpu, &p, "dcn", 2).is_err(), "offset Linear sized for 4 groups");
    let m = MmDcn::load(gpu, &p, "dcn", 4).unwrap();
    let out = gpu.zeros(&[20, 12], DType::F32).unwrap();
    let x_cl = gpu.zeros(&[20, 12], DType::F32).unwrap();
    let wrong_img = gpu.zeros(&[15, 4, 5], DType::F32).unwrap();
    assert!(m.kernels(gpu, &wrong_img, &x_cl, &out).is_err(), "3 image channels, not 4");
    let x_cat = gpu.zeros(&[16, 4, 5], DType::F32).unwrap();
    assert!(m.kernels(gpu, &x_cat, &x_cl, &gpu.zeros(&[19, 12], DType::F32).unwrap()).is_err(), "output size");
}
