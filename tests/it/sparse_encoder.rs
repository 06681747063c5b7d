//! The tiny config's sparse encoder on the golden voxels: every stage's sites (exact, in order) and
//! features against the golden PyTorch dump and against the CPU twin (skips when the golden file is absent).

use crate::common;
use crate::golden;

use std::path::Path;

use bevdilation::model::sparse_encoder::SparseEncoder;
use bevdilation::model::{Config, Weights};
use bevdilation::ops::Count;
use bevdilation::reference::sparse_encoder as reference;
use bevdilation::reference::Tol;
use common::{assert_close, gpu};

#[test]
fn golden_tiny_encoder() {
    let g = golden::Golden::open();
    let gpu = gpu();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let cfg = Config::load(root.join("configs/bevdilation-tiny.json")).unwrap();
    let weights =
        Weights::load_prefixed(root.join("tests/data/golden/tiny-seed100.safetensors"), &cfg, "weights/").unwrap();
    let (coords, cs) = g.i32("expected/lidar.voxel_coords");
    let (feats, fs) = g.f32("expected/lidar.voxel_features");
    // Spare rows past the count must not matter.
    let cap = cs[0] + 5;
    let mut c_pad = coords.clone();
    c_pad.extend((0..5 * 4).map(|i| i % 3));
    let mut f_pad = feats.clone();
    f_pad.extend(vec![9.0; 5 * fs[1]]);
    let ct = gpu.upload(&c_pad, &[cap, 4]).unwrap();
    let ft = gpu.upload(&f_pad, &[cap, fs[1]]).unwrap();
    let nt = gpu.upload(&[cs[0] as u32], &[1]).unwrap();
    let enc = SparseEncoder::new(gpu, &cfg, &weights, &ct, &ft, Count::Device(&nt)).unwrap();
    gpu.run(&enc.kernels()).unwrap();
    for d in enc.dropped() {
        assert_eq!(gpu.download::<u32>(&d).unwrap()[0], 0, "no strided output dropped");
    }
    let sites: Vec<[i32; 4]> = coords.chunks_exact(4).map(|c| [c[0], c[1], c[2], c[3]]).collect();
    let d = &cfg.derived;
    let layout = reference::EncoderLayout {
        sparse_shape: d.sparse_shape,
        stages: d.encoder.iter().map(|s| (s.basic_blocks, s.down.as_ref().map(|down| down.padding_zyx))).collect(),
    };
    let want_ref = reference::forward(&layout, &weights, &sites, &feats).unwrap();
    // README: ~1e-6 relative per operator, up to ~1e-4 through deep stacks (another summation order).
    let tol = Tol { abs: 1e-4, rel: 1e-3 };
    for ((name, out), (rname, rsites, rfeats)) in enc.outputs().iter().zip(&want_ref) {
        assert_eq!(name, rname);
        let (want_coords, wc) = g.i32(&format!("expected/lidar.{name}_coords"));
        let (want, _) = g.f32(&format!("expected/lidar.{name}_features"));
        let n = gpu.download::<u32>(&out.count).unwrap()[0] as usize;
        assert_eq!(n, wc[0], "{name}: site count");
        let got_coords: Vec<i32> = gpu.download(&out.coords).unwrap();
        assert_eq!(got_coords[..4 * n], want_coords[..], "{name}: sites and their order");
        let flat_ref: Vec<i32> = rsites.iter().flatten().copied().collect();
        assert_eq!(flat_ref, want_coords, "{name}: reference sites");
        let c = want.len() / n;
        let got = out.features.view(0, &[n, c]).unwrap();
        assert_close(gpu, &got, &want, tol, &format!("golden {name}"));
        assert_close(gpu, &got, rfeats, tol, &format!("reference {name}"));
    }
}
