//! compact.wgsl (with scan.wgsl) against reference::compact: flag densities from none to all, sizes
//! around the workgroup and block, values vs indices, f32 payloads, a count read from the GPU, the
//! portable variant and bad arguments. Kept values are moved, not computed: they must match exactly.
use crate::common;

use bevdilation::ops::compact::Compact;
use bevdilation::ops::scan::BLOCK;
use bevdilation::ops::Count;
use bevdilation::reference::{compact as reference, Rng};
use bevdilation::{DType, Gpu};
use common::{gpu, gpu_without_subgroups};

/// Flags with about `density` in 1000 nonzero (nonzero flags take varied values, not only 1).
fn flags(n: usize, density: u64, seed: u64) -> Vec<u32> {
    let mut rng = Rng::new(seed);
    (0..n).map(|_| if rng.below(1000) < density { 1 + rng.below(7) as u32 } else { 0 }).collect()
}

fn check(gpu: &Gpu, f: &[u32], with_values: bool, what: &str) {
    let n = f.len();
    let mut rng = Rng::new(n as u64);
    let values: Vec<u32> = (0..n).map(|_| rng.next_u64() as u32).collect();
    let compact = Compact::new(gpu, n.max(1)).unwrap();
    let ft = gpu.upload(f, &[n]).unwrap();
    let vt = gpu.upload(&values, &[n]).unwrap();
    let out = gpu.upload(&vec![0xCDCD_CDCDu32; n], &[n]).unwrap();
    let kept = gpu.upload(&[0xFFFFu32], &[1]).unwrap();
    let v = with_values.then_some(&vt);
    gpu.run(&compact.kernels(gpu, &ft, v, &out, &kept, Count::Host(n)).unwrap().kernels()).unwrap();
    let mut want = reference::compact(f, with_values.then_some(&values[..]));
    let m = want.len();
    assert_eq!(gpu.download::<u32>(&kept).unwrap(), vec![m as u32], "{what}: n={n}: kept count");
    // Past the kept elements the output is untouched.
    want.resize(n, 0xCDCD_CDCD);
    let got: Vec<u32> = gpu.download(&out).unwrap();
    if let Some(i) = (0..n).find(|&i| got[i] != want[i]) {
        panic!("{what}: n={n}: element {i} is {} but the reference says {}", got[i], want[i]);
    }
}

#[test]
fn densities_and_sizes() {
    let gpu = gpu();
    for (i, n) in [1usize, 255, 256, 257, 4095, 4096, 4097, 10_001, 1 << 20].into_iter().enumerate() {
        for density in [0, 1, 300, 999, 1000] {
            if n == 1 << 20 && density != 300 {
                continue;
            }
            check(gpu, &flags(n, density, (i * 10) as u64 + density), true, &format!("density {density}"));
        }
    }
}

#[test]
fn indices_instead_of_values() {
    let gpu = gpu();
    check(gpu, &flags(3 * BLOCK + 17, 500, 1), false, "indices");
}

#[test]
fn empty_input_keeps_nothing() {
    let gpu = gpu();
    let compact = Compact::new(gpu, 10).unwrap();
    let f = gpu.upload(&[1u32; 10], &[10]).unwrap();
    let out = gpu.upload(&[3u32; 10], &[10]).unwrap();
    let kept = gpu.upload(&[77u32], &[1]).unwrap();
    gpu.run(&compact.kernels(gpu, &f, None, &out, &kept, Count::Host(0)).unwrap().kernels()).unwrap();
    assert_eq!(gpu.download::<u32>(&kept).unwrap(), vec![0]);
    assert_eq!(gpu.download::<u32>(&out).unwrap(), vec![3; 10]);
}

#[test]
fn f32_values_move_bit_exactly() {
    let gpu = gpu();
    let n = 5000;
    let f = flags(n, 400, 5);
    let values: Vec<f32> = (0..n).map(|i| if i % 7 == 0 { f32::NAN } else { i as f32 * -0.37 }).collect();
    let compact = Compact::new(gpu, n).unwrap();
    let (ft, vt) = (gpu.upload(&f, &[n]).unwrap(), gpu.upload(&values, &[n]).unwrap());
    let out = gpu.zeros(&[n], DType::F32).unwrap();
    let kept = gpu.zeros(&[1], DType::U32).unwrap();
    gpu.run(&compact.kernels(gpu, &ft, Some(&vt), &out, &kept, Count::Host(n)).unwrap().kernels()).unwrap();
    let bits: Vec<u32> = values.iter().map(|v| v.to_bits()).collect();
    let want = reference::compact(&f, Some(&bits));
    let got: Vec<u32> = gpu.download::<f32>(&out).unwrap().iter().map(|v| v.to_bits()).collect();
    assert_eq!(&got[..want.len()], &want[..]);
}

#[test]
fn count_read_from_the_gpu() {
    let gpu = gpu();
    let cap = 2 * BLOCK + 100;
    let f = flags(cap, 500, 6);
    let compact = Compact::new(gpu, cap).unwrap();
    let ft = gpu.upload(&f, &[cap]).unwrap();
    let count = gpu.zeros(&[1], DType::U32).unwrap();
    let out = gpu.zeros(&[cap], DType::U32).unwrap();
    let kept = gpu.zeros(&[1], DType::U32).unwrap();
    let passes = compact.kernels(gpu, &ft, None, &out, &kept, Count::Device(&count)).unwrap();
    for n in [0usize, 1, BLOCK, BLOCK + 1, cap] {
        gpu.write(&count, &[n as u32]).unwrap();
        gpu.run(&passes.kernels()).unwrap();
        let want = reference::compact(&f[..n], None);
        assert_eq!(gpu.download::<u32>(&kept).unwrap(), vec![want.len() as u32], "count {n}");
        assert_eq!(&gpu.download::<u32>(&out).unwrap()[..want.len()], &want[..], "count {n}");
    }
}

#[test]
fn portable_variant_without_subgroups() {
    let gpu = gpu_without_subgroups();
    check(gpu, &flags(3 * BLOCK + 5, 500, 7), true, "portable");
}

#[test]
fn bad_arguments_are_errors() {
    let gpu = gpu();
    let compact = Compact::new(gpu, 100).unwrap();
    let f = gpu.zeros(&[100], DType::U32).unwrap();
    let v = gpu.zeros(&[100], DType::F32).unwrap();
    let out = gpu.zeros(&[100], DType::U32).unwrap();
    let kept = gpu.zeros(&[1], DType::U32).unwrap();
    let err = |r: bevdilation::Result<bevdilation::ops::Passes>| r.unwrap_err().to_string();
    assert!(err(compact.kernels(gpu, &f, Some(&v), &out, &kept, Count::Host(10))).contains("out is"));
    assert!(err(compact.kernels(gpu, &f, None, &f, &kept, Count::Host(10))).contains("alias"));
    assert!(err(compact.kernels(gpu, &f, None, &out, &kept, Count::Host(1000))).contains("capacity"));
    let short = gpu.zeros(&[5], DType::U32).unwrap();
    assert!(err(compact.kernels(gpu, &f, None, &short, &kept, Count::Host(10))).contains("fewer"));
}
