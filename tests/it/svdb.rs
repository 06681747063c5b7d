//! The whole SVDB (`model::svdb::Svdb`) on the golden tiny cases: the independent `tiny-seed100` (f32
//! weights) and `tests/data/tiny-seed7-ego` (f16 weights, another scene). Inputs are the golden
//! `lidar.encoder_bev_coords/features` and `img.bev`; every `svdb.*` intermediate is compared.
//! Sparse tensors are compared after sorting both sides by `(b, z, y, x)` (the golden's order; ours is
//! the encoder's voxels, then the new ones in raster order). Skips when a case file is absent.

use crate::common;
use crate::golden;

use std::path::Path;

use bevdilation::model::svdb::Svdb;
use bevdilation::model::{Config, Weights};
use bevdilation::ops::Count;
use bevdilation::reference::svdb_seq::{branch_keys, svdb_pos_input};
use common::{assert_slices_close, gpu, scaled_tol};
use golden::Golden;

/// Tolerance of every float name: an independent float32 implementation agrees to about 1e-6
/// relative per operator and ~1e-4 through deep stacks (the golden README); sums (sparse
/// accumulation, the scan) run in another order. Relative to the tensor's largest value, as in
/// tests/it/mamba.rs: `scaled_tol(want, 1e-5, 1e-4)`.
fn run_case(g: &Golden) {
    let gpu = gpu();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let cfg = Config::load(root.join("configs/bevdilation-tiny.json")).unwrap();
    let w = Weights::load_prefixed(&g.path, &cfg, "weights/").unwrap_or_else(|e| panic!("{e}"));
    let svdb = Svdb::load(gpu, &w, &cfg).unwrap();
    let c = cfg.derived.lidar_channels;

    let (coords, cs) = g.i32("expected/lidar.encoder_bev_coords");
    let (feats, _) = g.f32("expected/lidar.encoder_bev_features");
    let (img, is) = g.f32("expected/img.bev");
    // Spare rows past the count must not matter.
    let (n_enc, cap_e) = (cs[0], cs[0] + 3);
    let mut c_pad = coords.clone();
    c_pad.extend([0, 0, 1, 1].repeat(3));
    let mut f_pad = feats.clone();
    f_pad.extend(vec![7.0; 3 * c]);
    let ct = gpu.upload(&c_pad, &[cap_e, 4]).unwrap();
    let ft = gpu.upload(&f_pad, &[cap_e, c]).unwrap();
    let it = gpu.upload(&img, &is).unwrap();
    let count = gpu.upload(&[n_enc as u32], &[1]).unwrap();
    let run = svdb.prepare(gpu, &ct, &ft, Count::Device(&count), &it).unwrap();
    // Twice: a prepared run must start afresh (the dilation appends in place, the sorts permute in place).
    run.run(gpu).unwrap();
    run.run(gpu).unwrap();
    let stats = run.read_stats(gpu).unwrap();

    let dense = |name: &str, t: &bevdilation::gpu::Tensor| {
        let (want, _) = g.f32(&format!("expected/svdb.{name}"));
        let got: Vec<f32> = gpu.download(t).unwrap();
        assert_slices_close(&got[..want.len()], &want, scaled_tol(&want, 1e-5, 1e-4), &format!("golden svdb.{name}"));
    };
    dense("img_bev_enc", &run.img_bev_enc);
    dense("fg_logits", &run.fg_logits);
    let (mask, _) = g.u8("expected/svdb.fg_mask");
    let got_mask: Vec<u32> = gpu.download(run.fg_mask()).unwrap();
    assert!(got_mask.iter().zip(&mask).all(|(&a, &b)| a == b as u32), "svdb.fg_mask differs");
    let (added, _) = g.i32("expected/svdb.num_added");
    assert_eq!(stats.added as i32, added[0], "svdb.num_added");
    assert_eq!(stats.over_capacity, 0);

    // Voxels: ours sorted by (b, z, y, x) against the golden rows.
    let (want_coords, ws) = g.i32("expected/svdb.input_coords");
    let n = ws[0];
    assert_eq!(stats.voxels as usize, n, "voxels after the dilation");
    assert_eq!(gpu.download::<u32>(&run.count()).unwrap(), [n as u32]);
    assert_eq!(n, n_enc + added[0] as usize);
    let got_coords: Vec<i32> = gpu.download(&run.coords).unwrap();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by_key(|&i| &got_coords[4 * i..4 * i + 4]);
    let sorted_coords: Vec<i32> = order.iter().flat_map(|&i| got_coords[4 * i..4 * i + 4].to_vec()).collect();
    assert_eq!(sorted_coords, want_coords, "svdb.input_coords");
    assert_eq!(g.i32("expected/svdb.coords").0, want_coords, "svdb.coords are the input voxels");
    let sorted = |v: &[f32]| -> Vec<f32> { order.iter().flat_map(|&i| v[i * c..][..c].to_vec()).collect() };
    let sparse = |name: &str, t: &bevdilation::gpu::Tensor| {
        let (want, _) = g.f32(&format!("expected/svdb.{name}"));
        let got: Vec<f32> = gpu.download(t).unwrap();
        assert_slices_close(
            &sorted(&got[..n * c]),
            &want,
            scaled_tol(&want, 1e-5, 1e-4),
            &format!("golden svdb.{name}"),
        );
    };
    sparse("input_features", &run.input_features);
    sparse("conv_encoder_features", &run.conv_encoder_features);
    sparse("pos_embed", &run.pos_embed);

    let (want_keys, _) = g.i32("expected/svdb.hilbert_index");
    let keys: Vec<u32> = gpu.download(&run.hilbert_keys).unwrap();
    let keys: Vec<i32> = order.iter().map(|&i| keys[i] as i32).collect();
    assert_eq!(keys, want_keys, "svdb.hilbert_index");

    sparse("mamba_fwd", &run.mamba_fwd);
    sparse("mamba_bwd", &run.mamba_bwd);
    sparse("features", &run.features);
    dense("bev", &run.bev);
}

#[test]
fn golden_tiny_seed100() {
    let g = Golden::open();
    run_case(&g);
}

#[test]
fn golden_tiny_seed7_ego() {
    let g = Golden::open_data("tiny-seed7-ego.safetensors");
    run_case(&g);
}

/// The position-embedding input on cells at and around multiples of the period, and the grid's
/// corners, against the plain formula written out for one cell.
#[test]
fn pos_input_edges() {
    let gpu = gpu();
    let period = 12;
    let cells = [0, 1, 5, 6, 7, 11, 12, 13, 17, 18, 23, 24, 179];
    let coords: Vec<i32> = cells.iter().flat_map(|&y| cells.iter().flat_map(move |&x| [0, 0, y, x])).collect();
    let n = coords.len() / 4;
    let ct = gpu.upload(&coords, &[n, 4]).unwrap();
    let pos = gpu.zeros(&[n + 1, 8], bevdilation::gpu::DType::F32).unwrap();
    let k = bevdilation::ops::svdb_seq::svdb_pos(gpu, &ct, n, period, &pos).unwrap();
    gpu.run(&[&k]).unwrap();
    let got: Vec<f32> = gpu.download(&pos).unwrap();
    let want = svdb_pos_input(&coords, period as i32);
    assert_eq!(&got[..8 * n], &want[..], "pos input");
    assert!(got[8 * n..].iter().all(|&v| v == 0.0), "rows past the count are not written");
    // y = 17, x = 6: 17//12, 6//12, 17%12, 6%12, 23//12, 12//12, 23%12, 12%12.
    let i = cells.iter().position(|&v| v == 17).unwrap() * cells.len() + cells.iter().position(|&v| v == 6).unwrap();
    assert_eq!(&got[8 * i..8 * i + 8], &[1.0, 0.0, 5.0, 6.0, 1.0, 1.0, 11.0, 0.0]);
    assert!(bevdilation::ops::svdb_seq::svdb_pos(gpu, &ct, n + 2, period, &pos).is_err(), "count past the rows");
    assert!(bevdilation::ops::svdb_seq::svdb_pos(gpu, &ct, n, 0, &pos).is_err(), "period 0");
}

/// Branch keys: the device count clamps to the rows; count 0 pads everything; both sorts' keys for
/// the valid rows are the Hilbert key and its mirror.
#[test]
fn branch_keys_edges() {
    let gpu = gpu();
    let keys: Vec<u32> = vec![0, 255, 17, 300, 5, u32::MAX, 9];
    let kt = gpu.upload(&keys, &[keys.len()]).unwrap();
    let dt = bevdilation::gpu::DType::U32;
    let (f, b) = (gpu.zeros(&[keys.len()], dt).unwrap(), gpu.zeros(&[keys.len()], dt).unwrap());
    for n in [0u32, 4, 7, 100] {
        let count = gpu.upload(&[n], &[1]).unwrap();
        let k = bevdilation::ops::svdb_seq::branch_keys(gpu, &kt, &count, 8, &f, &b).unwrap();
        gpu.run(&[&k]).unwrap();
        let (want_f, want_b) = branch_keys(&keys, (n as usize).min(keys.len()), 8);
        assert_eq!(gpu.download::<u32>(&f).unwrap(), want_f, "fwd keys, count {n}");
        assert_eq!(gpu.download::<u32>(&b).unwrap(), want_b, "bwd keys, count {n}");
    }
    let (want_f, want_b) = branch_keys(&keys, 4, 8);
    assert_eq!(want_f, [0, 255, 17, 44, 256, 256, 256], "300 & 255 = 44; padding 256");
    assert_eq!(want_b, [255, 0, 238, 211, 256, 256, 256]);
    let count = gpu.upload(&[1u32], &[1]).unwrap();
    assert!(bevdilation::ops::svdb_seq::branch_keys(gpu, &kt, &count, 8, &f, &f).is_err(), "aliased outputs");
    assert!(bevdilation::ops::svdb_seq::branch_keys(gpu, &kt, &count, 32, &f, &b).is_err(), "32 bits");
}
