//! Sparse 3-D convolution at the model's sizes on a surface-like sparse pattern: SubM 3x3x3 over 100k
//! voxels of the 41 x 1440 x 1440 grid at 24 -> 24, SubM 3x3x3 over 25k voxels of 5 x 180 x 180 at
//! 192 -> 192, and the stride-2 3x3x3 down convolution 24 -> 48 over the 100k voxels; then the first
//! encoder layers of a nuScenes-like synthetic frame (`synth`: 32-beam LiDAR, 10 sweeps, voxelized on the
//! CPU twin with the nuScenes config): `conv_input` 5 -> 24... as 24 -> 24, the first down convolution
//! 24 -> 48 and stage 2's SubM 48 -> 48 on its outputs. Each layer runs twice in the same process: over
//! all 27 taps in the map's order ("all taps", the kernel before tap skipping) and skipping a tile's empty
//! taps ("skip"); the outputs must agree bit for bit. GFLOP/s count useful work only: 2 * cin * cout per
//! (output, tap) pair whose input exists. Per layer the summary gives the non-empty share of the
//! (output, tap) pairs and the taps a 64-row tile runs per row (all taps: 27; skip: its union's). The
//! neighbour-map build is timed separately (one submission of all its passes, wall clock). Each layer's
//! "skip by tile height" runs the skipping kernel with every tile height it has (`with_tile_rows`: 64, 128,
//! 256 rows on the 64-column tile; the narrow tile has 64), in turn round by round, best of 3. Two more cases
//! are real sites: stages 3 and 4 of the `bevdilation bench` frame (96 -> 96, 192 -> 192), cropped in x to
//! 40k and 25k sites (their density kept).
//! First, on the CPU, the same counts for every 3x3x3 layer of the nuScenes encoder on two frames: the
//! `synth` frame and the `bevdilation bench` frame (`SyntheticFrame`, 250k points, 15 % uniform noise).
//! `cargo bench --bench sparse_conv`.

use std::collections::HashSet;

use bevdilation::model::profile::SyntheticFrame;
use std::time::{Duration, Instant};

use bevdilation::model::config::Config;
use bevdilation::ops::elementwise::Act;
use bevdilation::ops::matmul::Epilogue;
use bevdilation::ops::sparse_conv::{NeighbourMap, SparseConv3d, SparseConvDesc, EMPTY};
use bevdilation::ops::voxelize::VoxelizeDesc;
use bevdilation::ops::{Count, Passes};
use bevdilation::reference::voxelize::voxelize;
use bevdilation::reference::Rng;
use bevdilation::synth::{scan, LidarParams, Scene, SceneParams};
use bevdilation::{DType, Gpu, Kernel, Tensor};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};

/// `n` distinct voxels on flat patches: ground tiles (one z, 24 x 24 in y, x) and walls (a z range by
/// 24 along y or x), as LiDAR returns lie on surfaces.
fn surface_sites(rng: &mut Rng, shape: [usize; 3], n: usize) -> Vec<i32> {
    let mut seen = HashSet::new();
    let mut out = Vec::with_capacity(4 * n);
    let [d, h, w] = shape.map(|v| v as i64);
    'fill: loop {
        let (cz, cy, cx) = (rng.below(d as u64) as i64, rng.below(h as u64) as i64, rng.below(w as u64) as i64);
        let kind = rng.below(3);
        for a in 0..24 {
            for b in 0..24 {
                let (z, y, x) = match kind {
                    0 => (cz, cy + a, cx + b),
                    1 => (cz + a / 3, cy + b, cx),
                    _ => (cz + a / 3, cy, cx + b),
                };
                if z >= d || y >= h || x >= w || rng.below(5) == 0 {
                    continue;
                }
                if seen.insert((z, y, x)) {
                    out.extend([0, z as i32, y as i32, x as i32]);
                    if out.len() == 4 * n {
                        break 'fill;
                    }
                }
            }
        }
    }
    out
}

struct Case {
    name: String,
    map: NeighbourMap,
    /// Every tap in the map's row order, then skipping empty taps.
    convs: [Passes; 2],
    /// Skipping empty taps with each tile height the layer has (forced through `with_tile_rows`).
    tiles: Vec<(usize, Passes)>,
    pairs: usize,
    flops: f64,
    /// Taps a 64-row tile runs per row when it skips empty taps (the old kernel: 27).
    tile_taps: f64,
    n_out: usize,
    _tensors: Vec<Tensor>,
}

const MODES: [&str; 2] = ["all taps", "skip"];

/// A layer on the sites `coords` (the first `n`, or the device count `count`) with random weights.
#[allow(clippy::too_many_arguments)]
fn setup(
    gpu: &Gpu,
    name: &str,
    shape: [usize; 3],
    coords: &Tensor,
    count: &Tensor,
    desc: SparseConvDesc,
    cin: usize,
    cout: usize,
) -> Case {
    let mut rng = Rng::new(7);
    let n = coords.shape()[0];
    let cap_out = if desc.subm { None } else { Some(n) };
    let map = NeighbourMap::new(gpu, desc, coords, Count::Device(count), shape, cap_out).unwrap();
    gpu.run(&map.kernels()).unwrap();
    let n_out = gpu.download::<u32>(&map.out_count()).unwrap()[0] as usize;
    let dropped = gpu.download::<u32>(&map.dropped()).unwrap()[0];
    assert_eq!(dropped, 0, "{name}: outputs past the capacity");
    let kvol = desc.kvol();
    let nbr: Vec<u32> = gpu.download(map.neighbours()).unwrap();
    let pairs = nbr[..n_out * kvol].iter().filter(|&&v| v != EMPTY).count();
    assert_eq!(gpu.download::<u32>(&map.pairs()).unwrap()[0] as usize, pairs, "{name}: the map's pair count");
    let (plan, _, masks_off) = map.plan().expect("27 taps have a plan");
    let plan: Vec<u32> = gpu.download(plan).unwrap();
    let tiles = n_out.div_ceil(64);
    let run_taps: usize = (0..tiles).map(|j| plan[masks_off + j].count_ones() as usize * 64.min(n_out - 64 * j)).sum();
    let w = rng.vec(cout * kvol * cin, -0.1, 0.1);
    let x = gpu.upload(&rng.vec(n * cin, -1.0, 1.0), &[n, cin]).unwrap();
    let outs = [0, 1].map(|_| gpu.zeros(&[map.cap_out(), cout], DType::F32).unwrap());
    let convs = [0, 1].map(|i| {
        let layer = SparseConv3d::new(gpu, desc, cin, cout, &w, None, None).unwrap().with_tap_skipping(i == 1);
        layer.kernels(gpu, &map, &x, &outs[i], &Epilogue::act(Act::Relu)).unwrap()
    });
    // The first dispatch JIT-compiles on lavapipe: keep it out of the measurement.
    for c in &convs {
        gpu.run(&c.kernels()).unwrap();
    }
    gpu.sync().unwrap();
    let tile_out = gpu.zeros(&[map.cap_out(), cout], DType::F32).unwrap();
    let tiles: Vec<(usize, Passes)> = [64, 128, 256]
        .into_iter()
        .filter_map(|r| {
            let l = SparseConv3d::new(gpu, desc, cin, cout, &w, None, None).unwrap().with_tile_rows(Some(r));
            l.kernels(gpu, &map, &x, &tile_out, &Epilogue::act(Act::Relu)).ok().map(|k| (r, k))
        })
        .collect();
    for (_, k) in &tiles {
        gpu.run(&k.kernels()).unwrap();
    }
    let [a, b] = [0, 1].map(|i| gpu.download::<f32>(&outs[i]).unwrap());
    let same = a[..n_out * cout].iter().zip(&b[..n_out * cout]).all(|(u, v)| u.to_bits() == v.to_bits());
    assert!(same, "{name}: skipping empty taps changed the result");
    eprintln!(
        "{name}: {n_out} outputs, {pairs} valid pairs = {:.1} per output = {:.1} % of the {kvol} taps; a tile \
         skipping empty taps runs {:.1} taps per row ({:.2}x the needed, {:.1} % of all)",
        pairs as f64 / n_out as f64,
        100.0 * pairs as f64 / (n_out * kvol) as f64,
        run_taps as f64 / n_out as f64,
        run_taps as f64 / pairs as f64,
        100.0 * run_taps as f64 / (n_out * kvol) as f64,
    );
    let flops = 2.0 * (cin * cout * pairs) as f64;
    let tile_taps = run_taps as f64 / n_out as f64;
    let name = name.to_string();
    let [o0, o1] = outs;
    Case { name, map, convs, tiles, pairs, flops, tile_taps, n_out, _tensors: vec![x, o0, o1, tile_out] }
}

/// `n` surface-like sites of `shape` and their count on the GPU.
fn surface_case(gpu: &Gpu, shape: [usize; 3], n: usize) -> (Tensor, Tensor) {
    let sites = surface_sites(&mut Rng::new(7), shape, n);
    (gpu.upload(&sites, &[n, 4]).unwrap(), gpu.upload(&[n as u32], &[1]).unwrap())
}

/// The voxels of a nuScenes-like synthetic frame (seed 1) in the nuScenes config's grid.
fn synth_voxels(gpu: &Gpu) -> ([usize; 3], Tensor, Tensor) {
    let cfg = Config::load(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/bevdilation-nuscenes.json")).unwrap();
    let scene = Scene::random(&cfg, &SceneParams::default(), 1).unwrap();
    let points = scan(&scene, &LidarParams::default(), 1).points;
    let voxels = voxelize(&points, &VoxelizeDesc::from_config(&cfg));
    let n = voxels.coords.len();
    eprintln!("synth frame: {} points, {n} voxels", points.len() / cfg.lidar.point_features);
    let flat: Vec<i32> = voxels.coords.iter().flatten().copied().collect();
    (cfg.derived.sparse_shape, gpu.upload(&flat, &[n, 4]).unwrap(), gpu.upload(&[n as u32], &[1]).unwrap())
}

/// Best wall time of one submission of `ks` (and its wait), in ms.
fn best_wall_ms(gpu: &Gpu, ks: &[&Kernel], runs: usize) -> f64 {
    (0..runs)
        .map(|_| {
            let t = Instant::now();
            gpu.run(ks).unwrap();
            gpu.sync().unwrap();
            t.elapsed().as_secs_f64() * 1e3
        })
        .fold(f64::INFINITY, f64::min)
}

type Site = [i64; 3];

/// The tap masks (bit t: the input at tap t exists) of the outputs of a 3x3x3 convolution over `sites`:
/// submanifold (the outputs are the sites) or stride 2 with `pad` (the outputs ascending), and the outputs.
fn tap_masks(sites: &[Site], shape: [i64; 3], stride2_pad: Option<[i64; 3]>) -> (Vec<Site>, Vec<u32>, [i64; 3]) {
    let set: HashSet<Site> = sites.iter().copied().collect();
    let tap = |t: i64| [t / 9, (t / 3) % 3, t % 3];
    let (outs, s, pad, out_shape) = match stride2_pad {
        None => (sites.to_vec(), 1, [1; 3], shape),
        Some(pad) => {
            let out_shape = [0, 1, 2].map(|a| (shape[a] + 2 * pad[a] - 3) / 2 + 1);
            let mut outs = HashSet::new();
            for c in sites {
                for t in 0..27 {
                    let o = [0, 1, 2].map(|a| c[a] + pad[a] - tap(t)[a]);
                    let inside = (0..3).all(|a| o[a] >= 0 && o[a] % 2 == 0 && o[a] / 2 < out_shape[a]);
                    if inside {
                        outs.insert(o.map(|v| v / 2));
                    }
                }
            }
            let mut outs: Vec<Site> = outs.into_iter().collect();
            outs.sort();
            (outs, 2, pad, out_shape)
        }
    };
    let masks = outs
        .iter()
        .map(|o| {
            (0..27)
                .filter(|&t| set.contains(&[0, 1, 2].map(|a| o[a] * s - pad[a] + tap(t)[a])))
                .fold(0, |m, t| m | 1 << t)
        })
        .collect();
    (outs, masks, out_shape)
}

/// Taps a 64-row tile runs per row, with its rows in the given order or sorted by mask (stably).
fn tile_taps(masks: &[u32], sorted: bool) -> f64 {
    let mut order: Vec<u32> = masks.to_vec();
    if sorted {
        order.sort();
    }
    let run: usize = order.chunks(64).map(|t| t.iter().fold(0u32, |u, m| u | m).count_ones() as usize * t.len()).sum();
    run as f64 / masks.len() as f64
}

/// The non-empty share of (output, tap) pairs of every 3x3x3 layer of the nuScenes encoder on `points`;
/// returns each stage's grid and sites (as the GPU's `[0, z, y, x]` rows).
fn encoder_tap_stats(cfg: &Config, name: &str, points: &[f32]) -> Vec<([usize; 3], Vec<[i32; 4]>)> {
    let voxels = voxelize(points, &VoxelizeDesc::from_config(cfg));
    eprintln!("{name}: {} points, {} voxels", points.len() / cfg.lidar.point_features, voxels.coords.len());
    let mut sites: Vec<Site> = voxels.coords.iter().map(|c| [c[1], c[2], c[3]].map(i64::from)).collect();
    let mut shape = cfg.derived.sparse_shape.map(|v| v as i64);
    let mut layers = Vec::new();
    let mut stages = Vec::new();
    for (i, st) in cfg.derived.encoder.iter().enumerate() {
        let rows = sites.iter().map(|s| [0, s[0] as i32, s[1] as i32, s[2] as i32]).collect();
        stages.push((shape.map(|v| v as usize), rows));
        let (_, masks, _) = tap_masks(&sites, shape, None);
        layers.push((format!("stage {} subm x{}", i + 1, 1 + 2 * st.basic_blocks - usize::from(i > 0)), masks));
        if let Some(down) = &st.down {
            let (outs, masks, out_shape) = tap_masks(&sites, shape, Some(down.padding_zyx.map(|v| v as i64)));
            layers.push((format!("down {}", i + 1), masks));
            (sites, shape) = (outs, out_shape);
        }
    }
    for (layer, masks) in layers {
        let pairs: usize = masks.iter().map(|m| m.count_ones() as usize).sum();
        let n = masks.len();
        eprintln!(
            "  {layer:>16}: {n:>7} outputs, {:>4.1} % of (output, tap) pairs non-empty ({:.1} per row); \
             taps a 64-row tile needs per row: {:.1} in map order, {:.1} sorted by tap mask",
            100.0 * pairs as f64 / (27 * n) as f64,
            pairs as f64 / n as f64,
            tile_taps(&masks, false),
            tile_taps(&masks, true),
        );
    }
    stages
}

/// The sites of `sites` with the `n` smallest x (ties at the cut kept out), as a GPU site list and count: a
/// crop that keeps the frame's density.
fn crop_x(gpu: &Gpu, sites: &[[i32; 4]], n: usize) -> (Tensor, Tensor) {
    let mut xs: Vec<i32> = sites.iter().map(|s| s[3]).collect();
    xs.sort_unstable();
    let cut = xs[n.min(xs.len() - 1)];
    let kept: Vec<i32> = sites.iter().filter(|s| s[3] < cut).flatten().copied().collect();
    let k = kept.len() / 4;
    (gpu.upload(&kept, &[k, 4]).unwrap(), gpu.upload(&[k as u32], &[1]).unwrap())
}

fn bench(c: &mut Criterion) {
    let cfg = Config::load(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/bevdilation-nuscenes.json")).unwrap();
    let scene = Scene::random(&cfg, &SceneParams::default(), 1).unwrap();
    encoder_tap_stats(&cfg, "synth frame", &scan(&scene, &LidarParams::default(), 1).points);
    let stages = encoder_tap_stats(&cfg, "bench frame", &SyntheticFrame::new(&cfg, 250_000, 1).unwrap().points);
    let gpu = Gpu::new().expect("a GPU adapter");
    eprintln!("adapter: {:?}", gpu);
    let subm = SparseConvDesc::subm(3);
    let down = SparseConvDesc::strided([3; 3], [2; 3], [1; 3]);
    let big = [41, 1440, 1440];
    let (c100k, n100k) = surface_case(&gpu, big, 100_000);
    let (c25k, n25k) = surface_case(&gpu, [5, 180, 180], 25_000);
    let (synth_shape, synth, n_synth) = synth_voxels(&gpu);
    let mut cases = vec![
        setup(&gpu, "subm3 100k 24->24", big, &c100k, &n100k, subm, 24, 24),
        setup(&gpu, "subm3 25k 192->192", [5, 180, 180], &c25k, &n25k, subm, 192, 192),
        setup(&gpu, "subm3 25k 96->96", [5, 180, 180], &c25k, &n25k, subm, 96, 96),
        setup(&gpu, "down3/2 100k 24->48", big, &c100k, &n100k, down, 24, 48),
        setup(&gpu, "synth subm3 24->24", synth_shape, &synth, &n_synth, subm, 24, 24),
        setup(&gpu, "synth down3/2 24->48", synth_shape, &synth, &n_synth, down, 24, 48),
    ];
    let stage2_shape = down.out_shape(synth_shape).unwrap();
    let synth_down = cases.iter().find(|c| c.name == "synth down3/2 24->48").expect("the synth down case");
    let (s2, n2) = (synth_down.map.out_coords().clone(), synth_down.map.out_count());
    cases.push(setup(&gpu, "synth stage2 subm3 48->48", stage2_shape, &s2, &n2, subm, 48, 48));
    // Stages 3 and 4 of the bench frame (96 and 192 channels, the encoder's heaviest layers), cropped in x.
    let (c3, n3) = crop_x(&gpu, &stages[2].1, 40_000);
    cases.push(setup(&gpu, "bench stage3 crop subm3 96->96", stages[2].0, &c3, &n3, subm, 96, 96));
    let (c4, n4) = crop_x(&gpu, &stages[3].1, 25_000);
    cases.push(setup(&gpu, "bench stage4 crop subm3 192->192", stages[3].0, &c4, &n4, subm, 192, 192));
    let mut group = c.benchmark_group("sparse_conv");
    group.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(4));
    let mut summary = Vec::new();
    for case in &cases {
        group.throughput(Throughput::Elements(case.pairs as u64));
        let mut ms = [0.0; 2];
        for (mode, conv) in MODES.iter().zip(&case.convs) {
            group.bench_function(BenchmarkId::new(&case.name, mode), |b| {
                b.iter_custom(|iters| {
                    let ks: Vec<&Kernel> = (0..iters).flat_map(|_| conv.kernels()).collect();
                    let t = Instant::now();
                    gpu.run(&ks).unwrap();
                    gpu.sync().unwrap();
                    t.elapsed()
                })
            });
        }
        for (i, conv) in case.convs.iter().enumerate() {
            ms[i] = best_wall_ms(&gpu, &conv.kernels(), 3);
        }
        let map_ms = best_wall_ms(&gpu, &case.map.kernels(), 3);
        // The plan (tap masks, their sort, the sorted rows, the tile masks) is the tail from tap_masks on.
        let times = gpu.run_profiled(&case.map.kernels()).unwrap();
        let plan_from = times.iter().position(|t| t.label == "sparse_conv.tap_masks").unwrap_or(times.len());
        let total: f64 = times.iter().map(|t| t.ms).sum();
        let plan_share = 100.0 * times[plan_from..].iter().map(|t| t.ms).sum::<f64>() / total;
        let gflops = |ms: f64| case.flops / (ms * 1e-3) / 1e9;
        // The tile heights in turn, round by round (machine drift hits them alike), best of 3.
        let mut tile_ms = vec![f64::INFINITY; case.tiles.len()];
        for _ in 0..3 {
            for (i, (_, k)) in case.tiles.iter().enumerate() {
                tile_ms[i] = tile_ms[i].min(best_wall_ms(&gpu, &k.kernels(), 1));
            }
        }
        let tiles: Vec<String> =
            case.tiles.iter().zip(&tile_ms).map(|((r, _), ms)| format!("{r} rows {ms:.1} ms")).collect();
        summary.push(format!(
            "{:>26}: {} rows, all taps {:.1} ms ({:.2} GFLOP/s useful), skip {:.1} ms ({:.2} GFLOP/s useful, {:.2}x; \
             tiles run {:.1} of 27 taps per row); skip by tile height: {}; map build {map_ms:.1} ms wall ({} \
             passes, the plan's {} {plan_share:.0} % of their time)",
            case.name,
            case.n_out,
            ms[0],
            gflops(ms[0]),
            ms[1],
            gflops(ms[1]),
            ms[0] / ms[1],
            case.tile_taps,
            tiles.join(", "),
            case.map.kernels().len(),
            times.len() - plan_from,
        ));
    }
    group.finish();
    for line in summary {
        eprintln!("{line}");
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
