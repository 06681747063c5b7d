//! The DAL head (`model::head::Head`) on the golden tiny cases, fed the golden `sbdb.out`, `img.bev`
//! and `img.fpn` with the official weights: every `head.*` and `final.*` name of the dump. Two cases:
//! the independent golden (identity ego poses) and `tests/data/tiny-seed7-ego` (per-camera ego poses, f16
//! weights), where the head's image sampling must use `sensor2keyego` (§6.4's `sensor2ego` reading
//! moves `head.query_feat_img` by 0.21 relative there, see tools/torch_ref/REFERENCE.md). Plus the
//! box decoding against its CPU twin on random proposals. Skips the golden checks without the files.
use crate::common;
use crate::golden;

use std::path::PathBuf;

use bevdilation::model::head::Head;
use bevdilation::model::{Config, Weights};
use bevdilation::ops::box_decode::{det_words, BoxDecode, DecodeTensors, Detections, REG, ROW};
use bevdilation::reference::box_decode::{decode, Geometry};
use bevdilation::reference::{compare, Rng, Tol};
use bevdilation::{DType, Gpu};
use common::{check_into, gpu};
use golden::Golden;

/// The golden README: ~1e-6 relative per operator, up to ~1e-4 through deep stacks. The head is ~8
/// convolutions (K up to 360) and 6 Conv1d layers deep behind the golden `sbdb.out`; values are O(1)
/// (the ego case's camera features up to ~10, hence the relative part).
const TOL: Tol = Tol { abs: 1e-4, rel: 1e-4 };

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn check_int(got: &[i64], want: &[i64], what: &str, failures: &mut Vec<String>) {
    let bad = got.iter().zip(want).filter(|(a, b)| a != b).count();
    eprintln!("{what}: {bad} of {} entries differ", want.len());
    if got.len() != want.len() || bad > 0 {
        failures.push(format!("{what}: got {got:?}, expected {want:?}"));
    }
}

/// `[rows, cols]` row-major -> `[cols, rows]`, optionally a column range only.
fn columns(x: &[f32], cols: usize, range: std::ops::Range<usize>) -> Vec<f32> {
    let rows = x.len() / cols;
    range.flat_map(|c| (0..rows).map(move |r| x[r * cols + c])).collect()
}

fn run_case(g: &Golden, ego: bool) {
    let gpu = gpu();
    let cfg = Config::load(root().join("configs/bevdilation-tiny.json")).unwrap();
    let w = Weights::load_prefixed(&g.path, &cfg, "weights/").unwrap();
    let cams = if ego { g.cameras_keyego() } else { g.cameras() };
    let head = Head::load(gpu, &w, &cfg).unwrap();
    let up = |name: &str| {
        let (d, s) = g.f32(&format!("expected/{name}"));
        gpu.upload(&d, &s).unwrap()
    };
    let (sbdb, img_bev, fpn) = (up("sbdb.out"), up("img.bev"), up("img.fpn"));
    let run = head.kernels(gpu, &sbdb, &img_bev, &fpn, &cams).unwrap();
    gpu.run(&run.kernels()).unwrap();
    let dl = |t| gpu.download::<f32>(t).unwrap();
    let dlu = |t| gpu.download::<u32>(t).unwrap().into_iter().map(i64::from).collect::<Vec<_>>();
    let want = |name: &str| g.f32(&format!("expected/{name}")).0;
    let want_i = |name: &str| g.i32(&format!("expected/{name}")).0.into_iter().map(i64::from).collect::<Vec<_>>();
    let mut f = Vec::new();
    let (n, ncls, c) = (head.num_proposals, head.num_classes, head.channels);
    for (name, t) in [
        ("head.shared_feat", &run.shared_feat),
        ("head.dense_fuse_feat", &run.dense_fuse_feat),
        ("head.dense_heatmap", &run.dense_heatmap),
    ] {
        check_into(&dl(t), &want(name), TOL, name, &mut f);
    }
    check_into(&dl(&run.nms), &want("head.heatmap_nms_flat"), TOL, "head.heatmap_nms_flat", &mut f);
    let (class, cell) = (dlu(&run.class), dlu(&run.cell));
    check_int(&class, &want_i("head.proposal_class"), "head.proposal_class", &mut f);
    check_int(&cell, &want_i("head.proposal_index"), "head.proposal_index", &mut f);
    check_into(
        &columns(&dl(&run.query_lidar), c, 0..c),
        &want("head.query_feat_lidar"),
        TOL,
        "head.query_feat_lidar",
        &mut f,
    );
    let reg = dl(&run.reg);
    // The dump's centre includes the cell position (x + 0.5, y + 0.5).
    let mut center = columns(&reg, REG, 0..2);
    for i in 0..n {
        center[i] += (cell[i] as usize % head.nx) as f32 + 0.5;
        center[n + i] += (cell[i] as usize / head.nx) as f32 + 0.5;
    }
    check_into(&center, &want("head.res.center"), TOL, "head.res.center", &mut f);
    for (name, r) in [("height", 2..3), ("dim", 3..6), ("rot", 6..8), ("vel", 8..10)] {
        check_into(
            &columns(&reg, REG, r),
            &want(&format!("head.res.{name}")),
            TOL,
            &format!("head.res.{name}"),
            &mut f,
        );
    }
    check_int(&dlu(&run.query_cam), &want_i("head.query_cam"), "head.query_cam", &mut f);
    let cf = head.fpn_channels;
    check_into(
        &columns(&dl(&run.query_img), cf, 0..cf),
        &want("head.query_feat_img"),
        TOL,
        "head.query_feat_img",
        &mut f,
    );
    let ci = head.img_bev_channels;
    let qib = columns(&dl(&run.query_img_bev), ci, 0..ci);
    check_into(&qib, &want("head.query_feat_img_bev"), TOL, "head.query_feat_img_bev", &mut f);
    check_into(
        &columns(&dl(&run.query_fuse_feat), c, 0..c),
        &want("head.query_fuse_feat"),
        TOL,
        "head.query_fuse_feat",
        &mut f,
    );
    check_into(&columns(&dl(&run.logits), ncls, 0..ncls), &want("head.res.heatmap"), TOL, "head.res.heatmap", &mut f);
    let qhs = dl(&run.qhs);
    check_into(
        &columns(&qhs, ncls, 0..ncls),
        &want("head.query_heatmap_score_all"),
        TOL,
        "head.query_heatmap_score_all",
        &mut f,
    );
    let qhs1: Vec<f32> = (0..n).map(|i| qhs[i * ncls + class[i] as usize]).collect();
    check_into(&qhs1, &want("head.query_heatmap_score"), TOL, "head.query_heatmap_score", &mut f);
    let rows = gpu.download::<u32>(&run.rows).unwrap();
    let boxes: Vec<f32> = rows.chunks(ROW).flat_map(|r| r[..9].iter().map(|&w| f32::from_bits(w))).collect();
    check_into(&boxes, &want("head.boxes"), TOL, "head.boxes", &mut f);
    let scores: Vec<f32> = rows.chunks(ROW).map(|r| f32::from_bits(r[9])).collect();
    check_into(&scores, &want("head.scores"), TOL, "head.scores", &mut f);
    check_int(
        &rows.chunks(ROW).map(|r| r[10] as i64).collect::<Vec<_>>(),
        &want_i("head.labels"),
        "head.labels",
        &mut f,
    );
    let keep_want: Vec<i64> = g.u8("expected/head.keep").0.into_iter().map(i64::from).collect();
    check_int(&rows.chunks(ROW).map(|r| r[11] as i64).collect::<Vec<_>>(), &keep_want, "head.keep", &mut f);
    // The one readback a frame needs.
    let det = run.read_detections(gpu).unwrap();
    check_into(&det.boxes.concat(), &want("final.boxes"), TOL, "final.boxes", &mut f);
    check_into(&det.scores, &want("final.scores"), TOL, "final.scores", &mut f);
    check_int(
        &det.labels.iter().map(|&l| l as i64).collect::<Vec<_>>(),
        &want_i("final.labels"),
        "final.labels",
        &mut f,
    );
    assert!(f.is_empty(), "{} names off:\n{}", f.len(), f.join("\n"));
}

#[test]
fn golden_head_shared_case() {
    let g = Golden::open();
    run_case(&g, false);
}

#[test]
fn golden_head_ego_case() {
    let g = Golden::open_data("tiny-seed7-ego.safetensors");
    run_case(&g, true);
}

/// Random proposals through split, points, decode and compact against the CPU twin: exp/atan2/sigmoid
/// of O(1) inputs are a few ulp apart between the driver and Rust's libm, and the world coordinates
/// (up to ~60 m) may be contracted into FMAs on the GPU, so 1e-5 relative.
#[test]
fn box_decode_matches_cpu_twin() {
    let gpu: &Gpu = gpu();
    let (n, ncls, nx, ny) = (37, 5, 13, 11);
    let plane = nx * ny;
    let geometry = Geometry {
        nx,
        ny,
        scale: 8.0,
        voxel: [0.2, 0.25],
        min: [-10.0, -12.0],
        // Some proposals fall outside in x and y, some below in z.
        range: [-8.0, -9.0, -1.0, 8.0, 9.0, 3.0],
    };
    let bd = BoxDecode::new(n, ncls, geometry).unwrap();
    let mut rng = Rng::new(5);
    // Distinct flat indices; the last two proposals get a zero heat (score 0: label 0).
    let mut top: Vec<u32> = Vec::new();
    while top.len() < n {
        let v = (rng.next_u64() % (ncls * plane) as u64) as u32;
        if !top.contains(&v) {
            top.push(v);
        }
    }
    let reg = rng.vec(n * REG, -1.5, 1.5);
    let logits = rng.vec(n * ncls, -4.0, 4.0);
    let mut heat = rng.vec(ncls * plane, 0.0, 1.0);
    for &t in &top[n - 2..] {
        heat[t as usize] = 0.0;
    }
    let (top_t, reg_t, logits_t, heat_t) = (
        gpu.upload(&top, &[n]).unwrap(),
        gpu.upload(&reg, &[n, REG]).unwrap(),
        gpu.upload(&logits, &[n, ncls]).unwrap(),
        gpu.upload(&heat, &[ncls, ny, nx]).unwrap(),
    );
    let prop = gpu.zeros(&[2, n], DType::U32).unwrap();
    let onehot = gpu.zeros(&[n, ncls], DType::F32).unwrap();
    let points = gpu.zeros(&[n, 3], DType::F32).unwrap();
    let rows = gpu.zeros(&[n, ROW], DType::U32).unwrap();
    let qhs = gpu.zeros(&[n, ncls], DType::F32).unwrap();
    let det = gpu.zeros(&[det_words(n)], DType::U32).unwrap();
    let t = DecodeTensors { prop: &prop, reg: &reg_t, logits: &logits_t, heat: &heat_t, rows: &rows, qhs: &qhs };
    let ks = [
        bd.split(gpu, &top_t, &prop, &onehot).unwrap(),
        bd.points(gpu, &prop, &reg_t, &points).unwrap(),
        bd.decode(gpu, t).unwrap(),
        bd.compact(gpu, &rows, &det).unwrap(),
    ];
    gpu.run(&ks.iter().collect::<Vec<_>>()).unwrap();
    let tol = Tol { abs: 1e-6, rel: 1e-5 };
    let prop_g = gpu.download::<u32>(&prop).unwrap();
    let rows_g = gpu.download::<u32>(&rows).unwrap();
    let (points_g, onehot_g, qhs_g) = (
        gpu.download::<f32>(&points).unwrap(),
        gpu.download::<f32>(&onehot).unwrap(),
        gpu.download::<f32>(&qhs).unwrap(),
    );
    let mut want = Detections::default();
    let (mut kept, mut dropped, mut zero) = (0, 0, 0);
    for i in 0..n {
        let (class, cell) = (top[i] as usize / plane, top[i] as usize % plane);
        assert_eq!((prop_g[i] as usize, prop_g[n + i] as usize), (class, cell), "proposal {i}: class, cell");
        let oh: Vec<f32> = (0..ncls).map(|k| (k == class) as u32 as f32).collect();
        assert_eq!(&onehot_g[i * ncls..][..ncls], oh.as_slice(), "onehot {i}");
        let qw: Vec<f32> = (0..ncls).map(|k| heat[k * plane + cell]).collect();
        assert_eq!(&qhs_g[i * ncls..][..ncls], qw.as_slice(), "qhs {i}");
        let r = &reg[i * REG..][..REG];
        let d = decode(&geometry, r, &logits[i * ncls..][..ncls], class, cell, heat[class * plane + cell]);
        let (x, y) = geometry.world(r[0], r[1], cell);
        compare(&points_g[3 * i..][..3], &[x, y, r[2]], tol)
            .map(|m| assert!(m.ratio <= 1.0, "points {i}: {m:?}"))
            .unwrap();
        let row = &rows_g[ROW * i..][..ROW];
        let got: Vec<f32> = row[..10].iter().map(|&w| f32::from_bits(w)).collect();
        let mut w: Vec<f32> = d.bbox.to_vec();
        w.push(d.score);
        compare(&got, &w, tol).map(|m| assert!(m.ratio <= 1.0, "row {i}: {m:?}")).unwrap();
        assert_eq!((row[10], row[11] != 0), (d.label, d.keep), "proposal {i}: label, keep");
        if d.keep {
            want.boxes.push(d.bbox);
            want.scores.push(d.score);
            want.labels.push(d.label);
            kept += 1;
        } else {
            dropped += 1;
        }
        zero += (d.score == 0.0 && d.label == 0) as usize;
    }
    assert!(kept > 0 && dropped > 0 && zero == 2, "the case covers kept, dropped and zero-score proposals");
    let got = Detections::from_words(&gpu.download::<u32>(&det).unwrap()).unwrap();
    assert_eq!(got.labels, want.labels);
    compare(&got.boxes.concat(), &want.boxes.concat(), tol)
        .map(|m| assert!(m.ratio <= 1.0, "final boxes: {m:?}"))
        .unwrap();
    compare(&got.scores, &want.scores, tol).map(|m| assert!(m.ratio <= 1.0, "final scores: {m:?}")).unwrap();
}
