//! Dense operator throughput on the default adapter (lavapipe here): GEMM on every matmul core beside
//! a threaded CPU baseline (`matrixmultiply`), and conv2d at the model's shapes.
//! Criterion's "elem/s" are FLOP/s (2 per multiply-add): read "Gelem/s" as GFLOP/s.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use std::time::Duration;

use bevdilation::ops::gemm::{gemm, GemmDesc};
use bevdilation::ops::matmul::{Epilogue, MatmulCore};
use bevdilation::reference::Rng;
use bevdilation::{DType, Gpu};

fn gemm_bench(c: &mut Criterion) {
    let gpu = Gpu::new().expect("a GPU adapter");
    eprintln!("adapter: {:?}", gpu);
    let mut group = c.benchmark_group("gemm");
    group.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(4));
    for n in [1024usize, 2048] {
        let mut rng = Rng::new(n as u64);
        let a = rng.vec(n * n, -1.0, 1.0);
        let b = rng.vec(n * n, -1.0, 1.0);
        group.throughput(Throughput::Elements(2 * (n * n * n) as u64));
        let (at, bt) = (gpu.upload(&a, &[n, n]).unwrap(), gpu.upload(&b, &[n, n]).unwrap());
        let out = gpu.zeros(&[n, n], DType::F32).unwrap();
        for core in MatmulCore::available(&gpu) {
            let desc = GemmDesc { core: Some(core), ..Default::default() };
            let k = gemm(&gpu, &at, &bt, &out, &desc, &Epilogue::default()).unwrap();
            group.bench_with_input(BenchmarkId::new(format!("gpu-{core:?}"), n), &n, |bch, _| {
                bch.iter(|| {
                    gpu.run(&[&k]).unwrap();
                    gpu.sync().unwrap();
                })
            });
        }
        let mut cpu_out = vec![0.0f32; n * n];
        group.bench_with_input(BenchmarkId::new("cpu-matrixmultiply-threaded", n), &n, |bch, _| {
            bch.iter(|| unsafe {
                matrixmultiply::sgemm(
                    n,
                    n,
                    n,
                    1.0,
                    a.as_ptr(),
                    n as isize,
                    1,
                    b.as_ptr(),
                    n as isize,
                    1,
                    0.0,
                    cpu_out.as_mut_ptr(),
                    n as isize,
                    1,
                )
            })
        });
    }
    group.finish();
}

criterion_group!(benches, gemm_bench);
criterion_main!(benches);
