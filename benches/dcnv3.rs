//! DCNv3 sampling core at the nuScenes model's SBDB sizes (C 256, G 16, 3x3): 90x90 (level /2) and
//! 45x45 (level /4), plus thread-mapping variants at 90x90. Effective bandwidth counts v, offsets and
//! masks read once and out written once (`ops::dcnv3::bytes_moved`).
//! `cargo bench --bench dcnv3`; `DCNV3_VARIANTS=1 cargo bench --bench dcnv3` adds the variants.

use std::time::{Duration, Instant};

use bevdilation::ops::dcnv3::{bytes_moved, dcnv3, Dcnv3};
use bevdilation::reference::dcnv3::random_inputs;
use bevdilation::{DType, Gpu, Kernel, Tensor};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};

struct Setup {
    kernel: Kernel,
    _tensors: Vec<Tensor>,
}

fn setup(gpu: &Gpu, cfg: &Dcnv3, h: usize, w: usize, c: usize, v_offset: usize) -> Setup {
    let [v, offset, mask] = random_inputs(cfg, h, w, c, 2.6, 1);
    let gp = cfg.groups * cfg.points();
    let vt = gpu.upload(&[vec![0.0; v_offset], v].concat(), &[v_offset + h * w * c]).unwrap();
    let vt = vt.view(v_offset, &[h, w, c]).unwrap();
    let ot = gpu.upload(&offset, &[h, w, 2 * gp]).unwrap();
    let mt = gpu.upload(&mask, &[h, w, gp]).unwrap();
    let out = gpu.zeros(&[h, w, c], DType::F32).unwrap();
    let kernel = dcnv3(gpu, cfg, &vt, &ot, &mt, &out).unwrap();
    // First dispatch JIT-compiles the shader on lavapipe: keep it out of the measurement.
    gpu.run(&[&kernel]).unwrap();
    gpu.sync().unwrap();
    Setup { kernel, _tensors: vec![vt, ot, mt, out] }
}

/// Best of several single-kernel GPU times (timestamp queries where the adapter has them).
fn best_ms(gpu: &Gpu, k: &Kernel) -> (f64, bool) {
    let times = gpu.run_profiled(&[k, k, k, k, k]).unwrap();
    (times.iter().map(|t| t.ms).fold(f64::INFINITY, f64::min), times[0].timestamp)
}

fn bench(c: &mut Criterion) {
    let gpu = Gpu::new().expect("a GPU adapter");
    eprintln!("adapter: {:?}", gpu);
    let ch = 256;
    let model = Dcnv3::model(16);
    let mut cases: Vec<(String, Dcnv3, usize, usize)> = Vec::new();
    for n in [90, 45] {
        cases.push((format!("{n}x{n}x{ch}"), model, n, 0));
    }
    // Variants at 90x90: vec4 elements per thread (1 = 4 channels, 4 = the whole 16-channel group, the
    // default), and the scalar path (v misaligned by one element) with 2 or 4 channels per thread.
    let variants = [("vec4-e1", 1, 0), ("vec4-e2", 2, 0), ("scalar-e2", 2, 1), ("scalar-e4", 4, 1)];
    for (name, ept, lead) in variants.into_iter().filter(|_| std::env::var_os("DCNV3_VARIANTS").is_some()) {
        cases.push((format!("90x90x{ch}-{name}"), Dcnv3 { elems_per_thread: Some(ept), ..model }, 90, lead));
    }
    let mut group = c.benchmark_group("dcnv3");
    group.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(4));
    let mut summary = Vec::new();
    for (name, cfg, n, lead) in &cases {
        let s = setup(&gpu, cfg, *n, *n, ch, *lead);
        let bytes = bytes_moved(cfg, *n, *n, ch);
        group.throughput(Throughput::Bytes(bytes));
        // `iters` dispatches in one submission: the submit+wait cost is shared, the per-dispatch cost is not.
        group.bench_function(BenchmarkId::from_parameter(name), |b| {
            b.iter_custom(|iters| {
                let ks = vec![&s.kernel; iters as usize];
                let t = Instant::now();
                gpu.run(&ks).unwrap();
                gpu.sync().unwrap();
                t.elapsed()
            })
        });
        let (ms, ts) = best_ms(&gpu, &s.kernel);
        summary.push(format!(
            "{name:>22} ({}): best {ms:.2} ms, {:.2} GB/s effective ({} MB){}",
            s.kernel.label,
            bytes as f64 / (ms * 1e-3) / 1e9,
            bytes / 1_000_000,
            if ts { " [timestamps]" } else { " [wall clock]" }
        ));
    }
    group.finish();
    for line in summary {
        eprintln!("{line}");
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
