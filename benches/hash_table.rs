//! The GPU hash table at the sparse encoder's size (`cargo bench --bench hash_table`): 160k distinct
//! voxel keys (linearised `(z, y, x)` of the 41 x 1440 x 1440 grid) inserted, then 27 queries per key
//! (each key's 3x3x3 neighbourhood, mostly absent, as a submanifold map asks). Timed: submit + wait of
//! the prepared kernels (clear + insert, and lookup); reports keys or queries per second.

use std::time::{Duration, Instant};

use bevdilation::ops::hash_table::HashTable;
use bevdilation::ops::Count;
use bevdilation::reference::{hash_table as reference, Rng};
use bevdilation::{DType, Gpu, Kernel};
use criterion::{criterion_group, criterion_main, Criterion, Throughput};

const N: usize = 160_000;
const GRID: [u32; 3] = [41, 1440, 1440];

fn gpu() -> &'static Gpu {
    static GPU: std::sync::OnceLock<Gpu> = std::sync::OnceLock::new();
    GPU.get_or_init(|| Gpu::new().expect("a GPU adapter (install mesa-vulkan-drivers for lavapipe)"))
}

fn bench(c: &mut Criterion) {
    let gpu = gpu();
    let mut rng = Rng::new(9);
    let key = |z: u32, y: u32, x: u32| (z * GRID[1] + y) * GRID[2] + x;
    let mut seen = std::collections::HashSet::new();
    let mut keys = Vec::with_capacity(N);
    while keys.len() < N {
        let (z, y, x) = (rng.below(GRID[0] as u64) as u32, rng.below(1438) as u32 + 1, rng.below(1438) as u32 + 1);
        if z > 0 && z + 1 < GRID[0] && seen.insert(key(z, y, x)) {
            keys.push((z, y, x));
        }
    }
    let linear: Vec<u32> = keys.iter().map(|&(z, y, x)| key(z, y, x)).collect();
    let values: Vec<u32> = (0..N as u32).collect();
    let queries: Vec<u32> = keys
        .iter()
        .flat_map(|&(z, y, x)| (0..27u32).map(move |k| key(z + k / 9 - 1, y + k / 3 % 3 - 1, x + k % 3 - 1)))
        .collect();
    let m = queries.len();
    let (kt, vt) = (gpu.upload(&linear, &[N]).unwrap(), gpu.upload(&values, &[N]).unwrap());
    let (qt, out) = (gpu.upload(&queries, &[m]).unwrap(), gpu.zeros(&[m], DType::U32).unwrap());
    let table = HashTable::new(gpu, N).unwrap();
    let clear = table.clear(gpu).unwrap();
    let insert = table.insert(gpu, &kt, &vt, Count::Host(N)).unwrap();
    let lookup = table.lookup(gpu, &qt, &out, Count::Host(m)).unwrap();
    let build: Vec<&Kernel> = std::iter::once(&clear).chain(insert.kernels()).collect();

    let time = |kernels: &[&Kernel]| {
        gpu.sync().unwrap();
        let t = Instant::now();
        gpu.run(kernels).unwrap();
        gpu.sync().unwrap();
        t.elapsed()
    };
    time(&build);
    time(&lookup.kernels());
    let want = reference::lookup(&reference::build(&linear, &values), &queries);
    assert_eq!(gpu.download::<u32>(&out).unwrap(), want, "lookups differ from the reference");

    let mut group = c.benchmark_group("hash_table");
    group.sample_size(10).warm_up_time(Duration::from_millis(300)).measurement_time(Duration::from_secs(3));
    let mut summary = Vec::new();
    for (name, kernels, n) in [("clear+insert 160k keys", build, N), ("lookup 27 x 160k queries", lookup.kernels(), m)]
    {
        group.throughput(Throughput::Elements(n as u64));
        group.bench_function(name, |b| b.iter_custom(|iters| (0..iters).map(|_| time(&kernels)).sum()));
        let mut t: Vec<f64> = (0..5).map(|_| time(&kernels).as_secs_f64()).collect();
        t.sort_by(f64::total_cmp);
        summary.push(format!("  {name}: median of 5 {:.2} ms, {:.1} M/s", t[2] * 1e3, n as f64 / t[2] * 1e-6));
    }
    group.finish();
    println!("\nSummary ({}), capacity {} slots:\n{}", gpu.info().name, table.capacity(), summary.join("\n"));
}

criterion_group!(benches, bench);
criterion_main!(benches);
