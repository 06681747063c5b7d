//! Radix sort and scan throughput on the GPU beside the CPU's `sort_unstable` (`cargo bench --bench radix_sort`).
//!
//! GPU: random u32 keys with u32 values (their positions), sorted on all 32 bits with 4-bit and 8-bit
//! digits, 1M and 8M pairs (8M with 8-bit digits in the summary only); every timed run starts from
//! freshly uploaded random keys (the upload is not timed; the submit and the wait are). CPU: `slice::sort_unstable` of the same keys on one core,
//! and of the (key, value) pairs by key. Scan: exclusive u32 scan of 8M elements, GB/s counting
//! 8 bytes per element (one read, one write; the kernels read the input twice).
//! Samples are few (lavapipe is slow); the summary at the end prints keys/s and the GPU/CPU ratio.

use std::hint::black_box;
use std::time::{Duration, Instant};

use bevdilation::ops::radix_sort::RadixSort;
use bevdilation::ops::scan::Scan;
use bevdilation::ops::Count;
use bevdilation::reference::Rng;
use bevdilation::{DType, Gpu, Tensor};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};

const SIZES: [usize; 2] = [1 << 20, 8 << 20];

fn keys(n: usize, seed: u64) -> Vec<u32> {
    let mut rng = Rng::new(seed);
    (0..n).map(|_| rng.next_u64() as u32).collect()
}

struct GpuSort {
    gpu: &'static Gpu,
    keys: Vec<u32>,
    values: Vec<u32>,
    kt: Tensor,
    vt: Tensor,
    passes: bevdilation::ops::Passes,
    _sort: RadixSort,
}

impl GpuSort {
    fn new(gpu: &'static Gpu, n: usize, digit_bits: u32) -> GpuSort {
        let sort = RadixSort::with_digit_bits(gpu, n, 32, digit_bits).unwrap();
        let (kt, vt) = (gpu.zeros(&[n], DType::U32).unwrap(), gpu.zeros(&[n], DType::U32).unwrap());
        let passes = sort.kernels(gpu, &kt, &vt, Count::Host(n)).unwrap();
        GpuSort { gpu, keys: keys(n, 1), values: (0..n as u32).collect(), kt, vt, passes, _sort: sort }
    }
    /// Uploads the unsorted pairs and waits for the copy (untimed), then times one sort.
    fn run_once(&self) -> Duration {
        self.gpu.write(&self.kt, &self.keys).unwrap();
        self.gpu.write(&self.vt, &self.values).unwrap();
        self.gpu.run(&[]).unwrap();
        self.gpu.sync().unwrap();
        let t = Instant::now();
        self.gpu.run(&self.passes.kernels()).unwrap();
        self.gpu.sync().unwrap();
        t.elapsed()
    }
}

fn gpu() -> &'static Gpu {
    static GPU: std::sync::OnceLock<Gpu> = std::sync::OnceLock::new();
    GPU.get_or_init(|| Gpu::new().expect("a GPU adapter (install mesa-vulkan-drivers for lavapipe)"))
}

fn bench_sort(c: &mut Criterion) {
    let gpu = gpu();
    let mut group = c.benchmark_group("radix_sort");
    group.sample_size(10).warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(3));
    for n in SIZES {
        group.throughput(Throughput::Elements(n as u64));
        // 8-bit digits at 8M only in the summary: each sample takes seconds on lavapipe.
        for digit_bits in if n == SIZES[0] { &[4, 8][..] } else { &[4][..] } {
            let digit_bits = *digit_bits;
            let s = GpuSort::new(gpu, n, digit_bits);
            s.run_once(); // compiles the pipelines
            group.bench_function(BenchmarkId::new(format!("gpu_{digit_bits}bit"), n), |b| {
                b.iter_custom(|iters| (0..iters).map(|_| s.run_once()).sum())
            });
        }
        let data = keys(n, 1);
        group.bench_function(BenchmarkId::new("cpu_sort_unstable", n), |b| {
            b.iter_batched_ref(|| data.clone(), |k| k.sort_unstable(), criterion::BatchSize::LargeInput)
        });
    }
    group.finish();
}

fn bench_scan(c: &mut Criterion) {
    let gpu = gpu();
    let n = 8 << 20;
    let scan = Scan::new(gpu, n).unwrap();
    let x = gpu.upload(&keys(n, 2).iter().map(|k| k & 0xFFFF).collect::<Vec<_>>(), &[n]).unwrap();
    let (out, total) = (gpu.zeros(&[n], DType::U32).unwrap(), gpu.zeros(&[1], DType::U32).unwrap());
    let passes = scan.kernels(gpu, &x, &out, &total, Count::Host(n)).unwrap();
    let mut group = c.benchmark_group("scan");
    group.sample_size(10).warm_up_time(Duration::from_millis(500)).measurement_time(Duration::from_secs(3));
    group.throughput(Throughput::Bytes(8 * n as u64));
    group.bench_function(BenchmarkId::new("gpu_exclusive_u32", n), |b| {
        b.iter(|| {
            gpu.run(&passes.kernels()).unwrap();
            gpu.sync().unwrap();
        })
    });
    group.finish();
}

/// CPU time of this process's threads (lavapipe runs the kernels on its own threads), in seconds;
/// `None` off Linux. With other work on the machine it tells how much of the wall time was waiting.
fn cpu_time() -> Option<f64> {
    let mut ns = 0u64;
    for e in std::fs::read_dir("/proc/self/task").ok()? {
        let s = std::fs::read_to_string(e.ok()?.path().join("schedstat")).ok()?;
        ns += s.split_whitespace().next()?.parse::<u64>().ok()?;
    }
    Some(ns as f64 * 1e-9)
}

/// Median of `reps` timings of `f`.
fn median(reps: usize, mut f: impl FnMut() -> Duration) -> f64 {
    let mut t: Vec<f64> = (0..reps).map(|_| f().as_secs_f64()).collect();
    t.sort_by(f64::total_cmp);
    t[reps / 2]
}

fn summary(_: &mut Criterion) {
    let gpu = gpu();
    println!("\nSummary ({}; medians of 3 runs; CPU sorts on one core):", gpu.info().name);
    for n in SIZES {
        let data = keys(n, 1);
        let cpu = median(3, || {
            let mut k = data.clone();
            let t = Instant::now();
            k.sort_unstable();
            black_box(&k);
            t.elapsed()
        });
        let pairs: Vec<(u32, u32)> = data.iter().copied().zip(0..).collect();
        let cpu_pairs = median(3, || {
            let mut p = pairs.clone();
            let t = Instant::now();
            p.sort_unstable_by_key(|&(k, _)| k);
            black_box(&p);
            t.elapsed()
        });
        println!(
            "  {n:>8} keys: CPU sort_unstable {:7.1} Mkeys/s, pairs by key {:7.1} Mkeys/s",
            n as f64 / cpu / 1e6,
            n as f64 / cpu_pairs / 1e6
        );
        for digit_bits in [4, 8] {
            let s = GpuSort::new(gpu, n, digit_bits);
            s.run_once();
            let c0 = cpu_time();
            let t = median(3, || s.run_once());
            // CPU time per sort of all threads (lavapipe's workers do the GPU work), 3 sorts + uploads.
            let cpu_note = match (gpu.is_cpu(), c0, cpu_time()) {
                (true, Some(a), Some(b)) => format!(", {:.0} ms CPU per sort incl. upload", (b - a) / 3.0 * 1e3),
                _ => String::new(),
            };
            println!(
                "  {n:>8} pairs: GPU {digit_bits}-bit digits {:7.1} Mkeys/s ({:.0} ms) = {:.2}x sort_unstable, {:.2}x pairs{cpu_note}",
                n as f64 / t / 1e6,
                t * 1e3,
                cpu / t,
                cpu_pairs / t
            );
        }
    }
}

fn scan_summary(_: &mut Criterion) {
    let gpu = gpu();
    for n in SIZES {
        let scan = Scan::new(gpu, n).unwrap();
        let x = gpu.upload(&keys(n, 2).iter().map(|k| k & 0xFFFF).collect::<Vec<_>>(), &[n]).unwrap();
        let (out, total) = (gpu.zeros(&[n], DType::U32).unwrap(), gpu.zeros(&[1], DType::U32).unwrap());
        let passes = scan.kernels(gpu, &x, &out, &total, Count::Host(n)).unwrap();
        gpu.run(&passes.kernels()).unwrap();
        let t = median(3, || {
            gpu.sync().unwrap();
            let t = Instant::now();
            gpu.run(&passes.kernels()).unwrap();
            gpu.sync().unwrap();
            t.elapsed()
        });
        println!(
            "  {n:>8} u32: GPU exclusive scan {:.2} ms, {:.2} GB/s (8 bytes per element)",
            t * 1e3,
            8.0 * n as f64 / t / 1e9
        );
    }
}

criterion_group!(benches, bench_sort, bench_scan, summary, scan_summary);
criterion_main!(benches);
