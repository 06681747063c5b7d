//! Hilbert ordering at the model's largest size on the default adapter (lavapipe here): keys of every
//! cell of the 180 x 180 BEV grid, and gather / scatter / reverse of its [32400, 192] f32 features by
//! the Hilbert permutation of raster-ordered voxels (the model's case) and by a random permutation
//! (worst case). Throughput counts bytes read and written (perm reads included).

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use std::time::Duration;

use bevdilation::ops::hilbert::hilbert;
use bevdilation::ops::permute::{gather, reverse, scatter};
use bevdilation::reference::{hilbert as ref_hilbert, permute as ref_permute, Rng};
use bevdilation::{DType, Gpu, Kernel};

fn permute_bench(c: &mut Criterion) {
    let gpu = Gpu::new().expect("a GPU adapter");
    eprintln!("adapter: {:?}", gpu);
    let (w, ch) = (180usize, 192usize);
    let n = w * w;
    let mut rng = Rng::new(1);
    let coords: Vec<i32> = (0..n).flat_map(|i| [0, 0, (i / w) as i32, (i % w) as i32]).collect();
    let hil = ref_permute::sort_permutation(&ref_hilbert::hilbert(&coords, 8));
    let random = ref_permute::random_permutation(&mut rng, n);
    let x = rng.vec(n * ch, -1.0, 1.0);
    let xt = gpu.upload(&x, &[n, ch]).unwrap();
    let out = gpu.zeros(&[n, ch], DType::F32).unwrap();
    let ct = gpu.upload(&coords, &[n, 4]).unwrap();
    let keys = gpu.zeros(&[n], DType::U32).unwrap();

    let mut group = c.benchmark_group("permute");
    group.sample_size(10).warm_up_time(Duration::from_millis(300)).measurement_time(Duration::from_secs(1));
    let mut bench = |name: &str, k: &Kernel, bytes: usize| {
        group.throughput(Throughput::Bytes(bytes as u64));
        gpu.run(&[k]).unwrap();
        group.bench_function(BenchmarkId::new(name, n), |b| {
            b.iter(|| {
                gpu.run(&[k]).unwrap();
                gpu.sync().unwrap();
            })
        });
    };
    bench("hilbert-keys-r8", &hilbert(&gpu, &ct, 8, n, &keys).unwrap(), n * 20);
    let moved = 2 * n * ch * 4 + n * 4;
    for (pname, p) in [("hilbert", &hil), ("random", &random)] {
        let pt = gpu.upload(p, &[n]).unwrap();
        bench(&format!("gather-{pname}"), &gather(&gpu, &xt, &pt, n, false, &out).unwrap(), moved);
        bench(&format!("scatter-{pname}"), &scatter(&gpu, &xt, &pt, n, false, &out).unwrap(), moved);
    }
    bench("reverse", &reverse(&gpu, &xt, n, &out).unwrap(), 2 * n * ch * 4);
    group.finish();
}

criterion_group!(benches, permute_bench);
criterion_main!(benches);
