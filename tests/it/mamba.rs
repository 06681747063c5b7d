//! model::mamba (the Mamba block and the SVDB's bidirectional wrapper on the GPU) against
//! reference::mamba (the same composition of the CPU reference operators): random weights at the tiny
//! config's sizes (C = 24, d_state 4) and at odd ones (C = 22, d_state 5, d_conv 3), lengths 1, 2,
//! around the scan chunk (127, 128, 129) and 1000, one prepared block reused across lengths below its
//! capacity, length 0, bad inputs; and the golden tiny case's `svdb.mamba_fwd` / `svdb.mamba_bwd`.
use crate::common;
use crate::golden;

use std::path::PathBuf;

use bevdilation::model::config::MambaSizes;
use bevdilation::model::mamba::{mamba_sizes, BiMamba, BiMambaParams, MambaBlock, MambaParams};
use bevdilation::model::{Config, Weights};
use bevdilation::ops::selective_scan::ScanConfig;
use bevdilation::reference::mamba::{bi_mamba, mamba_block};
use bevdilation::reference::{compare, Rng, Tol};
use bevdilation::{DType, Gpu, Tensor};
use common::gpu;

const CAPACITY: usize = 1000;
const LENGTHS: [usize; 6] = [127, 1000, 1, 2, 128, 129];

/// The tolerance for a block or module output whose reference is `want`.
///
/// The chain is RMSNorm, three GEMMs (K = C, d_inner, dt_rank + 2N) and the scan, each in f32 against
/// f64: the scan's relative error is bounded by about (T + L/T)·6e-8 ≈ 1e-5 at T = 128 (see
/// tests/it/selective_scan.rs) and the GEMMs add ~K·6e-8 each; out_proj then sums d_inner terms that
/// cancel, so its error scales with the terms (about max|out|), not with each output: abs 5e-6·max|out|,
/// rel 5e-5 (measured: at most 0.06x of that). A wiring mistake (a wrong column range, a missing gate or bias, an off-by-one in the conv
/// or the reversal) changes outputs by their own size, 1e4 times more.
fn tol(want: &[f32]) -> Tol {
    let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    Tol { abs: 5e-6 * scale.max(1e-30), rel: 5e-5 }
}

fn check(gpu: &Gpu, t: &Tensor, l: usize, want: &[f32], what: &str) {
    let got: Vec<f32> = gpu.download(t).unwrap();
    let worst = compare(&got[..want.len()], want, tol(want)).unwrap_or_else(|e| panic!("{what}: {e}"));
    eprintln!("{what} (L = {l}): max |err| {:.3e}, {:.3}x the tolerance", worst.max_abs_err, worst.ratio);
    assert!(
        worst.ratio <= 1.0,
        "{what} (L = {l}): element {} is {} but the reference says {} ({:.2}x the tolerance)",
        worst.index,
        worst.got,
        worst.want,
        worst.ratio
    );
}

fn sizes_under_test() -> [MambaSizes; 2] {
    // The tiny config's block, and one with C not a multiple of 4, an odd state size and kernel width.
    [mamba_sizes(24, 2, 4, 4), mamba_sizes(22, 2, 5, 3)]
}

#[test]
fn block_matches_reference_at_every_length_with_one_prepared_block() {
    let gpu = gpu();
    for (i, sizes) in sizes_under_test().into_iter().enumerate() {
        let mut rng = Rng::new(40 + i as u64);
        let c = sizes.d_model;
        let p = MambaParams::random(&mut rng, &sizes);
        let x = rng.vec(CAPACITY * c, -2.0, 2.0);
        let xt = gpu.upload(&x, &[CAPACITY, c]).unwrap();
        let out = gpu.zeros(&[CAPACITY, c], DType::F32).unwrap();
        let mut block = MambaBlock::new(gpu, &p, &xt, &out, LENGTHS[0], ScanConfig::default()).unwrap();
        for (j, &l) in LENGTHS.iter().enumerate() {
            if j > 0 {
                block.set_len(gpu, l).unwrap();
            }
            assert_eq!(block.len(), l);
            block.run(gpu).unwrap();
            let want = mamba_block(&p, &x[..l * c], l);
            check(gpu, &out, l, &want, &format!("block C={c} N={}", sizes.d_state));
            if j == 0 {
                // Rows from the length on are not written.
                let got: Vec<f32> = gpu.download(&out).unwrap();
                assert!(got[l * c..].iter().all(|&v| v == 0.0), "rows past the length were written");
            }
        }
    }
}

#[test]
fn bidirectional_module_matches_reference() {
    let gpu = gpu();
    for (i, sizes) in sizes_under_test().into_iter().enumerate() {
        let mut rng = Rng::new(50 + i as u64);
        let c = sizes.d_model;
        let p = BiMambaParams::random(&mut rng, &sizes);
        let f = rng.vec(CAPACITY * c, -2.0, 2.0);
        let ft = gpu.upload(&f, &[CAPACITY, c]).unwrap();
        let out = gpu.zeros(&[CAPACITY, c], DType::F32).unwrap();
        let lengths: &[usize] = if i == 0 { &[1000, 129, 1, 2] } else { &[128, 1] };
        let mut m = BiMamba::new(gpu, &p, &ft, &out, lengths[0], ScanConfig::default()).unwrap();
        for &l in lengths {
            m.set_len(gpu, l).unwrap();
            m.run(gpu).unwrap();
            let want = bi_mamba(&p, &f[..l * c], l);
            let what = format!("C={c} N={}", sizes.d_state);
            check(gpu, m.fwd_output(), l, &want.fwd, &format!("forward mixer {what}"));
            check(gpu, m.bwd_output(), l, &want.bwd, &format!("backward mixer {what}"));
            check(gpu, m.output(), l, &want.g, &format!("G {what}"));
        }
    }
}

#[test]
fn the_backward_branch_sees_the_reversed_sequence() {
    // With both branches' weights equal, bwd(F) = reverse(fwd(reverse(F))); on a palindrome F the two
    // mixer outputs must then agree exactly (same kernels on the same rows).
    let gpu = gpu();
    let sizes = mamba_sizes(24, 2, 4, 4);
    let mut rng = Rng::new(60);
    let mut p = BiMambaParams::random(&mut rng, &sizes);
    p.bwd = p.fwd.clone();
    let (l, c) = (129, 24);
    let half = rng.vec(65 * c, -2.0, 2.0);
    let mut f = half.clone();
    for t in (0..64).rev() {
        f.extend_from_slice(&half[t * c..][..c]);
    }
    let ft = gpu.upload(&f, &[l, c]).unwrap();
    let out = gpu.zeros(&[l, c], DType::F32).unwrap();
    let m = BiMamba::new(gpu, &p, &ft, &out, l, ScanConfig::default()).unwrap();
    m.run(gpu).unwrap();
    let fwd: Vec<f32> = gpu.download(m.fwd_output()).unwrap();
    let bwd: Vec<f32> = gpu.download(m.bwd_output()).unwrap();
    let mut fwd_reversed = vec![0.0; l * c];
    bevdilation::reference::permute::reverse(&fwd, l, c, &mut fwd_reversed);
    assert_eq!(bwd, fwd_reversed);
    // And unlike the forward output itself (the scan is causal, not symmetric).
    assert_ne!(bwd, fwd);
}

#[test]
fn zero_length_and_bad_inputs() {
    let gpu = gpu();
    let sizes = mamba_sizes(24, 2, 4, 4);
    let mut rng = Rng::new(70);
    let p = BiMambaParams::random(&mut rng, &sizes);
    let ft = gpu.upload(&rng.vec(16 * 24, -1.0, 1.0), &[16, 24]).unwrap();
    let out = gpu.zeros(&[16, 24], DType::F32).unwrap();
    let cfg = ScanConfig::default();
    let mut m = BiMamba::new(gpu, &p, &ft, &out, 0, cfg).unwrap();
    assert!(m.kernels().is_empty());
    m.run(gpu).unwrap();
    assert!(m.set_len(gpu, 17).is_err(), "length over the capacity");
    assert_eq!(m.len(), 0, "a refused length changes nothing");
    m.set_len(gpu, 16).unwrap();
    assert_eq!(m.kernels().len(), 2 * 9 + 5);
    assert!(BiMamba::new(gpu, &p, &ft, &out, 17, cfg).is_err(), "first length over the capacity");
    assert!(BiMamba::new(gpu, &p, &ft, &ft, 4, cfg).is_err(), "output aliasing the input");
    let narrow = gpu.zeros(&[16, 20], DType::F32).unwrap();
    assert!(BiMamba::new(gpu, &p, &narrow, &out, 4, cfg).is_err(), "input width");
    assert!(BiMamba::new(gpu, &p, &ft, &gpu.zeros(&[15, 24], DType::F32).unwrap(), 4, cfg).is_err(), "rows");
    assert!(MambaBlock::new(gpu, &p.fwd, &gpu.zeros(&[16, 24], DType::U32).unwrap(), &out, 4, cfg).is_err(), "u32");
    let mut bad = p.fwd.clone();
    bad.x_proj.pop();
    assert!(MambaBlock::new(gpu, &bad, &ft, &out, 4, cfg).is_err(), "short x_proj");
    let mut wide = p.fwd.clone();
    wide.sizes = mamba_sizes(24, 2, 17, 4);
    wide.a_log = vec![0.0; 48 * 17];
    wide.x_proj = vec![0.0; wide.sizes.x_proj_out * 48];
    assert!(MambaBlock::new(gpu, &wide, &ft, &out, 4, cfg).is_err(), "d_state over the scan's maximum");
}

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn golden_tiny_case_mixer_outputs() {
    let g = golden::Golden::open();
    let gpu = gpu();
    let cfg = Config::load(root().join("configs/bevdilation-tiny.json")).unwrap();
    let w = Weights::load_prefixed(root().join("tests/data/golden/tiny-seed100.safetensors"), &cfg, "weights/")
        .unwrap_or_else(|e| panic!("{e}"));
    let p = BiMambaParams::from_config(&w, &cfg).unwrap();
    // The module's input is conv_encoder(x) + pos_embed, rows in the golden's (b,z,y,x) order, which
    // the module orders by Hilbert index (unique per (y, x) voxel) before the branches.
    let (enc, s) = g.f32("expected/svdb.conv_encoder_features");
    let (pos, _) = g.f32("expected/svdb.pos_embed");
    let (hilbert, _) = g.i32("expected/svdb.hilbert_index");
    let (l, c) = (s[0], s[1]);
    assert_eq!(c, cfg.derived.mamba.d_model);
    let mut order: Vec<usize> = (0..l).collect();
    order.sort_by_key(|&i| hilbert[i]);
    assert!(order.windows(2).all(|w| hilbert[w[0]] < hilbert[w[1]]), "Hilbert indices are unique");
    let in_order = |v: &[f32]| -> Vec<f32> { order.iter().flat_map(|&i| v[i * c..][..c].iter().copied()).collect() };
    let summed: Vec<f32> = enc.iter().zip(&pos).map(|(a, b)| a + b).collect();
    let f = in_order(&summed);
    let want_fwd = in_order(&g.f32("expected/svdb.mamba_fwd").0);
    let want_bwd = in_order(&g.f32("expected/svdb.mamba_bwd").0);

    let ft = gpu.upload(&f, &[l, c]).unwrap();
    let out = gpu.zeros(&[l, c], DType::F32).unwrap();
    let m = BiMamba::new(gpu, &p, &ft, &out, l, ScanConfig::default()).unwrap();
    m.run(gpu).unwrap();
    // An independent float32 implementation: about 1e-6 relative per operator, the scan's sums in
    // another order (README of the golden case); relative to the largest output as for `tol`.
    let golden_tol = |want: &[f32]| {
        let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        Tol { abs: 1e-5 * scale, rel: 1e-4 }
    };
    for (t, want, what) in
        [(m.fwd_output(), &want_fwd, "svdb.mamba_fwd"), (m.bwd_output(), &want_bwd, "svdb.mamba_bwd")]
    {
        let got: Vec<f32> = gpu.download(t).unwrap();
        let worst = compare(&got, want, golden_tol(want)).unwrap();
        eprintln!("golden {what}: worst error {:.3e} ({:.3}x the tolerance)", worst.max_abs_err, worst.ratio);
        assert!(worst.ratio <= 1.0, "GPU {what}: element {} is {}, golden {}", worst.index, worst.got, worst.want);
    }
    // The CPU twin pins the same semantics.
    let cpu = bi_mamba(&p, &f, l);
    for (got, want, what) in [(&cpu.fwd, &want_fwd, "svdb.mamba_fwd"), (&cpu.bwd, &want_bwd, "svdb.mamba_bwd")] {
        let worst = compare(got, want, golden_tol(want)).unwrap();
        assert!(worst.ratio <= 1.0, "CPU {what}: element {} is {}, golden {}", worst.index, worst.got, worst.want);
    }
    check(gpu, m.output(), l, &cpu.g, "golden G against the CPU twin");
}
