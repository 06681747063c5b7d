//! scan.wgsl against reference::scan: one, two and three levels, sizes around the workgroup (256)
//! and the block (4096), the empty scan, wrapping sums, counts read from the GPU, the portable
//! (no-subgroup) variant, and bad arguments. Results are integers: they must match exactly.
use crate::common;

use bevdilation::ops::scan::{Scan, BLOCK};
use bevdilation::ops::Count;
use bevdilation::reference::{scan as reference, Rng};
use bevdilation::{DType, Gpu};
use common::{gpu, gpu_without_subgroups};

fn random(n: usize, below: u64, seed: u64) -> Vec<u32> {
    let mut rng = Rng::new(seed);
    (0..n).map(|_| rng.below(below) as u32).collect()
}

/// Scans `x` with a scan prepared for `capacity` and checks output and total.
fn check(gpu: &Gpu, x: &[u32], capacity: usize, what: &str) {
    let n = x.len();
    let scan = Scan::new(gpu, capacity).unwrap();
    let xt = gpu.upload(x, &[n]).unwrap();
    let out = gpu.zeros(&[n], DType::U32).unwrap();
    let total = gpu.upload(&[0xDEAD_BEEFu32], &[1]).unwrap();
    let passes = scan.kernels(gpu, &xt, &out, &total, Count::Host(n)).unwrap();
    gpu.run(&passes.kernels()).unwrap();
    let (want, sum) = reference::exclusive_scan(x);
    let got: Vec<u32> = gpu.download(&out).unwrap();
    if let Some(i) = (0..n).find(|&i| got[i] != want[i]) {
        panic!("{what}: n={n}: element {i} is {} but the reference says {}", got[i], want[i]);
    }
    assert_eq!(gpu.download::<u32>(&total).unwrap(), vec![sum], "{what}: n={n}: total");
}

#[test]
fn sizes_around_workgroup_and_block() {
    let gpu = gpu();
    for (i, n) in [1usize, 2, 255, 256, 257, 1000, 4095, 4096, 4097, 8191, 12345, 77777].into_iter().enumerate() {
        check(gpu, &random(n, 1 << 20, i as u64), n, "random");
    }
}

#[test]
fn empty_scan_writes_zero_total() {
    // n = 0: nothing is written to the output, the total is 0.
    let gpu = gpu();
    let scan = Scan::new(gpu, 100).unwrap();
    let x = gpu.upload(&[7u32; 4], &[4]).unwrap();
    let out = gpu.upload(&[9u32; 4], &[4]).unwrap();
    let total = gpu.upload(&[5u32], &[1]).unwrap();
    gpu.run(&scan.kernels(gpu, &x, &out, &total, Count::Host(0)).unwrap().kernels()).unwrap();
    assert_eq!(gpu.download::<u32>(&total).unwrap(), vec![0]);
    assert_eq!(gpu.download::<u32>(&out).unwrap(), vec![9; 4]);
}

#[test]
fn one_million_and_wrapping_sums() {
    let gpu = gpu();
    check(gpu, &random(1 << 20, 1000, 20), 1 << 20, "1M");
    // Values near 2^32 wrap the running sum many times; prepared for a larger capacity than used.
    check(gpu, &random(100_003, u32::MAX as u64 + 1, 21), 1 << 20, "wrapping");
    check(gpu, &[u32::MAX; 5000], 5000, "all bits set");
}

#[test]
fn three_levels() {
    // More than BLOCK^2 elements need a second level of block sums.
    let gpu = gpu();
    let n = BLOCK * BLOCK + 4097;
    check(gpu, &random(n, 16, 30), n, "3 levels");
}

#[test]
fn count_read_from_the_gpu() {
    let gpu = gpu();
    let cap = 3 * BLOCK + 5;
    let x = random(cap, 1 << 16, 40);
    let scan = Scan::new(gpu, cap).unwrap();
    let xt = gpu.upload(&x, &[cap]).unwrap();
    // The count sits at element 2 of a small buffer, as a counter written by another kernel would.
    let counts = gpu.zeros(&[4], DType::U32).unwrap();
    let count = counts.view(2, &[1]).unwrap();
    let out = gpu.zeros(&[cap], DType::U32).unwrap();
    let total = gpu.zeros(&[1], DType::U32).unwrap();
    let passes = scan.kernels(gpu, &xt, &out, &total, Count::Device(&count)).unwrap();
    for n in [0usize, 1, 4096, 5000, cap, cap + 1000] {
        gpu.write(&count, &[n as u32]).unwrap();
        gpu.write(&out, &vec![0xAAAA_AAAAu32; cap]).unwrap();
        gpu.run(&passes.kernels()).unwrap();
        // Counts above the capacity are clamped to it.
        let m = n.min(cap);
        let (mut want, sum) = reference::exclusive_scan(&x[..m]);
        want.resize(cap, 0xAAAA_AAAA);
        assert_eq!(gpu.download::<u32>(&out).unwrap(), want, "count {n}");
        assert_eq!(gpu.download::<u32>(&total).unwrap(), vec![sum], "count {n}: total");
    }
}

#[test]
fn windows_of_larger_buffers() {
    // Offsets that are not multiples of 4 take the element-by-element path, the others the vec4 views.
    let gpu = gpu();
    let x = random(6000, 100, 50);
    for (src_off, dst_off) in [(3, 7), (4, 8), (0, 5)] {
        let xt = gpu.upload(&x, &[6000]).unwrap();
        let out = gpu.zeros(&[6000], DType::U32).unwrap();
        let totals = gpu.zeros(&[3], DType::U32).unwrap();
        let scan = Scan::new(gpu, 5000).unwrap();
        let (src, dst) = (xt.view(src_off, &[5000]).unwrap(), out.view(dst_off, &[5000]).unwrap());
        let total = totals.view(1, &[1]).unwrap();
        gpu.run(&scan.kernels(gpu, &src, &dst, &total, Count::Host(4999)).unwrap().kernels()).unwrap();
        let (want, sum) = reference::exclusive_scan(&x[src_off..src_off + 4999]);
        let got: Vec<u32> = gpu.download(&out).unwrap();
        assert_eq!(&got[dst_off..dst_off + 4999], &want[..], "offsets {src_off}, {dst_off}");
        assert!(got[..dst_off].iter().chain(&got[dst_off + 4999..]).all(|&v| v == 0), "wrote outside the window");
        assert_eq!(gpu.download::<u32>(&totals).unwrap(), vec![0, sum, 0]);
    }
}

#[test]
fn portable_variant_without_subgroups() {
    let gpu = gpu_without_subgroups();
    for n in [1usize, 257, 4097, 100_000] {
        check(gpu, &random(n, 1 << 20, n as u64), n, "portable");
    }
}

#[test]
fn bad_arguments_are_errors() {
    let gpu = gpu();
    let scan = Scan::new(gpu, 100).unwrap();
    let x = gpu.zeros(&[100], DType::U32).unwrap();
    let out = gpu.zeros(&[100], DType::U32).unwrap();
    let total = gpu.zeros(&[1], DType::U32).unwrap();
    let f = gpu.zeros(&[100], DType::F32).unwrap();
    let err = |r: bevdilation::Result<_>| r.map(|_: bevdilation::ops::Passes| ()).unwrap_err().to_string();
    assert!(err(scan.kernels(gpu, &x, &out, &total, Count::Host(101))).contains("capacity"));
    assert!(err(scan.kernels(gpu, &f, &out, &total, Count::Host(10))).contains("u32"));
    assert!(err(scan.kernels(gpu, &x, &x, &total, Count::Host(10))).contains("alias"));
    let short = gpu.zeros(&[50], DType::U32).unwrap();
    assert!(err(scan.kernels(gpu, &x, &short, &total, Count::Host(60))).contains("fewer"));
    // A device count needs room for the whole capacity.
    assert!(err(scan.kernels(gpu, &x, &short, &total, Count::Device(&total))).contains("fewer"));
    assert!(err(scan.kernels(gpu, &x, &out, &total, Count::Device(&f))).contains("u32"));
}
