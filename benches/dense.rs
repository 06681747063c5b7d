//! Dense operator throughput on the default adapter (lavapipe here): GEMM on every matmul core beside
//! a threaded CPU baseline (`matrixmultiply`), and conv2d at the model's shapes on every core.
//! Criterion's "elem/s" are FLOP/s (2 per multiply-add): read "Gelem/s" as GFLOP/s. The `-f16` variants store
//! the weight operand (GEMM: B, as a Linear's; conv2d: the filters) as f16 (`WeightStorage::F16`).

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use std::time::Duration;

use bevdilation::ops::conv2d::{Conv2d, Conv2dDesc};
use bevdilation::ops::gemm::{gemm, GemmDesc};
use bevdilation::ops::matmul::{Epilogue, MatmulCore, WeightStorage};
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
        let at = gpu.upload(&a, &[n, n]).unwrap();
        let out = gpu.zeros(&[n, n], DType::F32).unwrap();
        for core in MatmulCore::available(&gpu) {
            for (storage, suffix) in [(WeightStorage::F32, ""), (WeightStorage::F16, "-f16")] {
                let bt = storage.upload(&gpu, &b, &[n, n]).unwrap();
                let desc = GemmDesc { core: Some(core), ..Default::default() };
                let k = gemm(&gpu, &at, &bt, &out, &desc, &Epilogue::default()).unwrap();
                group.bench_with_input(BenchmarkId::new(format!("gpu-{core:?}{suffix}"), n), &n, |bch, _| {
                    bch.iter(|| {
                        gpu.run(&[&k]).unwrap();
                        gpu.sync().unwrap();
                    })
                });
            }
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

/// The model's convolution shapes: (cin, cout, k, h, w).
const CONV_SHAPES: [(usize, usize, usize, usize, usize); 3] =
    [(256, 256, 3, 180, 180), (64, 64, 3, 112, 200), (256, 1024, 1, 112, 200)];

fn conv_bench(c: &mut Criterion) {
    let gpu = Gpu::new().expect("a GPU adapter");
    let mut group = c.benchmark_group("conv2d");
    group.sample_size(10).warm_up_time(Duration::from_secs(1)).measurement_time(Duration::from_secs(4));
    for (cin, cout, k, h, w) in CONV_SHAPES {
        let mut rng = Rng::new(cin as u64);
        let d = Conv2dDesc::square(cin, cout, k, 1, k / 2);
        let x = gpu.upload(&rng.vec(cin * h * w, -1.0, 1.0), &[cin, h, w]).unwrap();
        let out = gpu.zeros(&[cout, h, w], DType::F32).unwrap();
        let wt = rng.vec(cout * cin * k * k, -1.0, 1.0);
        group.throughput(Throughput::Elements(2 * (cin * cout * k * k * h * w) as u64));
        for core in MatmulCore::available(&gpu) {
            for (storage, suffix) in [(WeightStorage::F32, ""), (WeightStorage::F16, "-f16")] {
                let conv = Conv2d::new_stored(&gpu, d, &wt, None, MatmulCore::for_gpu(&gpu), storage).unwrap();
                let kern = conv.with_core(core).kernel(&gpu, &x, &out, &Epilogue::default()).unwrap();
                let id = BenchmarkId::new(format!("gpu-{core:?}{suffix}"), format!("{cin}-{cout}-k{k}-{h}x{w}"));
                group.bench_function(id, |bch| {
                    bch.iter(|| {
                        gpu.run(&[&kern]).unwrap();
                        gpu.sync().unwrap();
                    })
                });
            }
        }
    }
    group.finish();
}

criterion_group!(benches, gemm_bench, conv_bench);
criterion_main!(benches);
