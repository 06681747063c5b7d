//! The SBDB cascade pieces on the golden tiny case (`expected/svdb.bev` and `expected/img.bev` in,
//! official weights): the image encoder against `sbdb.img_feats.{0,1,2}`; each SBDB layer (fed
//! the golden input of that layer) against `sbdb.layer{i}.out` (the last: `sbdb.out`), its DCN offsets and softmaxed masks
//! against `sbdb.layer{i}.second{l}.1.offset/mask`; the two layers chained against `sbdb.out`; and
//! the CPU reference on the same inputs (so a disagreement says which side moved). Skips without
//! the golden file.
use crate::common;
use crate::golden;

use std::path::PathBuf;

use bevdilation::model::sbdb::{ImgEncoder, Sbdb, SbdbLayer};
use bevdilation::model::{Config, Weights};
use bevdilation::reference::dcnv3::softmax_groups;
use bevdilation::reference::{sbdb as reference, Tol};
use bevdilation::{DType, Gpu, Tensor};
use common::{assert_slices_close, gpu};
use golden::Golden;

/// The README's expectation for an independent f32 implementation: ~1e-6 relative per operator,
/// up to ~1e-4 through deep stacks. One SBDB layer is ~10 convolutions (K up to 288), two
/// LayerNorm'd DCN blocks and two deconvolutions deep; values are O(1).
const TOL: Tol = Tol { abs: 1e-4, rel: 1e-4 };

fn setup() -> (Golden, Config, Weights) {
    let g = Golden::open();
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let cfg = Config::load(root.join("configs/bevdilation-tiny.json")).unwrap();
    let w = Weights::load_prefixed(root.join("tests/data/golden/tiny-seed100.safetensors"), &cfg, "weights/").unwrap();
    (g, cfg, w)
}

fn upload(gpu: &Gpu, g: &Golden, name: &str) -> (Tensor, Vec<f32>, [usize; 3]) {
    let (data, shape) = g.f32(name);
    let s: [usize; 3] = shape.try_into().unwrap();
    (gpu.upload(&data, &s).unwrap(), data, s)
}

/// Offsets and softmaxed masks out of the packed `[H, W, G*27]` tensor.
fn unpack(packed: &[f32], groups: usize) -> (Vec<f32>, Vec<f32>) {
    let (mut off, mut logits) = (Vec::new(), Vec::new());
    for px in packed.chunks(groups * 27) {
        off.extend_from_slice(&px[..groups * 18]);
        logits.extend_from_slice(&px[groups * 18..]);
    }
    (off, softmax_groups(&logits, 9))
}

#[test]
fn golden_image_encoder() {
    let (g, cfg, w) = setup();
    let gpu = gpu();
    let (img, _, _) = upload(gpu, &g, "expected/img.bev");
    let enc = ImgEncoder::load(gpu, &w, "pts_backbone.img_layers.0", &cfg.sbdb.strides).unwrap();
    let run = enc.kernels(gpu, &img).unwrap();
    gpu.run(&run.kernels()).unwrap();
    for (l, f) in run.feats.iter().enumerate() {
        let (want, shape) = g.f32(&format!("expected/sbdb.img_feats.{l}"));
        assert_eq!(f.shape(), shape.as_slice());
        assert_slices_close(&gpu.download::<f32>(f).unwrap(), &want, TOL, &format!("img_feats.{l}"));
    }
}

#[test]
fn golden_sbdb_layers_gpu() {
    let (g, cfg, w) = setup();
    let gpu = gpu();
    let sb = &cfg.sbdb;
    let feats: Vec<Tensor> = (0..3).map(|l| upload(gpu, &g, &format!("expected/sbdb.img_feats.{l}")).0).collect();
    let layers: Vec<SbdbLayer> = (0..sb.num_layers)
        .map(|i| SbdbLayer::load(gpu, &w, &format!("pts_backbone.layers.{i}"), &sb.strides, sb.dcn_groups).unwrap())
        .collect();
    let (mut chained, _, _) = upload(gpu, &g, "expected/svdb.bev");
    for (i, layer) in layers.iter().enumerate() {
        // Each layer on its golden input, then the chain on our own outputs.
        let input = if i == 0 { "expected/svdb.bev".to_string() } else { format!("expected/sbdb.layer{}.out", i - 1) };
        let (x, _, _) = upload(gpu, &g, &input);
        // The golden dumps every layer's output but the last, which is `sbdb.out`.
        let name = if i + 1 == layers.len() { "sbdb.out".to_string() } else { format!("sbdb.layer{i}.out") };
        let (want, shape) = g.f32(&format!("expected/{name}"));
        let out = gpu.zeros(&shape, DType::F32).unwrap();
        let run = layer.kernels(gpu, &x, &feats, &out).unwrap();
        gpu.run(&run.kernels()).unwrap();
        for (l, level) in run.dcn.iter().enumerate() {
            let (off, mask) = unpack(&gpu.download::<f32>(&level[0].dcn.offset_mask).unwrap(), sb.dcn_groups);
            let name = format!("sbdb.layer{i}.second{l}.1");
            assert_slices_close(&off, &g.f32(&format!("expected/{name}.offset")).0, TOL, &format!("{name}.offset"));
            assert_slices_close(&mask, &g.f32(&format!("expected/{name}.mask")).0, TOL, &format!("{name}.mask"));
        }
        assert_slices_close(&gpu.download::<f32>(&out).unwrap(), &want, TOL, &format!("layer {i}: {name}"));
        let next = gpu.zeros(&shape, DType::F32).unwrap();
        let run = layer.kernels(gpu, &chained, &feats, &next).unwrap();
        gpu.run(&run.kernels()).unwrap();
        chained = next;
    }
    let (want, _) = g.f32("expected/sbdb.out");
    assert_slices_close(&gpu.download::<f32>(&chained).unwrap(), &want, TOL, "sbdb.out (layers chained)");
}

#[test]
fn golden_sbdb_layers_reference() {
    let (g, cfg, w) = setup();
    let sb = &cfg.sbdb;
    let feats: Vec<reference::Map> = (0..3)
        .map(|l| {
            let (d, s) = g.f32(&format!("expected/sbdb.img_feats.{l}"));
            (d, s.try_into().unwrap())
        })
        .collect();
    let (d, s) = g.f32("expected/svdb.bev");
    let x = (d, s.try_into().unwrap());
    let (out, internals) =
        reference::sbdb_layer(&w, "pts_backbone.layers.0", &sb.strides, sb.dcn_groups, x, &feats).unwrap();
    for (l, level) in internals.iter().enumerate() {
        let name = format!("sbdb.layer0.second{l}.1");
        assert_slices_close(
            &level[0].offset,
            &g.f32(&format!("expected/{name}.offset")).0,
            TOL,
            &format!("ref {name}.offset"),
        );
        assert_slices_close(
            &level[0].mask,
            &g.f32(&format!("expected/{name}.mask")).0,
            TOL,
            &format!("ref {name}.mask"),
        );
    }
    assert_slices_close(&out.0, &g.f32("expected/sbdb.layer0.out").0, TOL, "ref sbdb.layer0.out");
    let (d, s) = g.f32("expected/img.bev");
    let img = reference::img_encoder(&w, "pts_backbone.img_layers.0", &sb.strides, (d, s.try_into().unwrap())).unwrap();
    for (l, f) in img.iter().enumerate() {
        assert_slices_close(
            &f.0,
            &g.f32(&format!("expected/sbdb.img_feats.{l}")).0,
            TOL,
            &format!("ref img_feats.{l}"),
        );
    }
}

#[test]
fn golden_sbdb_cascade() {
    let (g, cfg, w) = setup();
    let gpu = gpu();
    let sbdb = Sbdb::load(gpu, &w, &cfg).unwrap();
    let (lidar, _, _) = upload(gpu, &g, "expected/svdb.bev");
    let (img, _, _) = upload(gpu, &g, "expected/img.bev");
    let (want, shape) = g.f32("expected/sbdb.out");
    let out = gpu.zeros(&shape, DType::F32).unwrap();
    let run = sbdb.kernels(gpu, &lidar, &img, &out).unwrap();
    gpu.run(&run.kernels()).unwrap();
    let l0 = gpu.download::<f32>(&run.layer_outs[0]).unwrap();
    assert_slices_close(&l0, &g.f32("expected/sbdb.layer0.out").0, TOL, "cascade: sbdb.layer0.out");
    assert_slices_close(&gpu.download::<f32>(&out).unwrap(), &want, TOL, "cascade: sbdb.out");
}
