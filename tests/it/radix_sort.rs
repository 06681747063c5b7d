//! radix_sort.wgsl (with scan.wgsl) against reference::radix_sort (std's stable sort): sizes around the
//! workgroup (256) and the tiles (2048, 4096), 1M pairs, keys with all bits set, many duplicates (the
//! values, the input positions, show stability), subsets of the key bits, 4- and 8-bit digits, odd
//! pass counts, a count read from the GPU, the portable variant and bad arguments. Sorting moves
//! values and never computes them: results must match exactly.
use crate::common;

use bevdilation::ops::radix_sort::RadixSort;
use bevdilation::ops::Count;
use bevdilation::reference::{radix_sort as reference, Rng};
use bevdilation::{DType, Gpu};
use common::{gpu, gpu_without_subgroups};

fn random_keys(n: usize, below: u64, seed: u64) -> Vec<u32> {
    let mut rng = Rng::new(seed);
    (0..n).map(|_| rng.below(below) as u32).collect()
}

/// Sorts `keys` with values = input positions and compares keys and values with the stable reference.
fn check_with(gpu: &Gpu, sort: &RadixSort, keys: &[u32], key_bits: u32, what: &str) {
    let n = keys.len();
    let values: Vec<u32> = (0..n as u32).collect();
    let kt = gpu.upload(keys, &[n]).unwrap();
    let vt = gpu.upload(&values, &[n]).unwrap();
    gpu.run(&sort.kernels(gpu, &kt, &vt, Count::Host(n)).unwrap().kernels()).unwrap();
    let (want_k, want_v) = reference::sort_pairs(keys, &values, key_bits);
    let (got_k, got_v): (Vec<u32>, Vec<u32>) = (gpu.download(&kt).unwrap(), gpu.download(&vt).unwrap());
    if let Some(i) = (0..n).find(|&i| got_k[i] != want_k[i] || got_v[i] != want_v[i]) {
        panic!(
            "{what}: n={n}: pair {i} is ({:#x}, {}) but the reference says ({:#x}, {})",
            got_k[i], got_v[i], want_k[i], want_v[i]
        );
    }
}

fn check(gpu: &Gpu, keys: &[u32], key_bits: u32, digit_bits: u32, what: &str) {
    let sort = RadixSort::with_digit_bits(gpu, keys.len().max(1), key_bits, digit_bits).unwrap();
    check_with(gpu, &sort, keys, key_bits, &format!("{what} ({digit_bits}-bit digits)"));
}

#[test]
fn sizes_around_workgroup_and_tiles() {
    let gpu = gpu();
    for digit_bits in [4, 8] {
        for (i, n) in [1usize, 2, 255, 256, 257, 2047, 2048, 2049, 4095, 4096, 4097, 33_333].into_iter().enumerate() {
            check(gpu, &random_keys(n, 1 << 32, i as u64), 32, digit_bits, "random");
        }
    }
}

#[test]
fn one_million_pairs() {
    let gpu = gpu();
    let keys = random_keys(1 << 20, 1 << 32, 100);
    check(gpu, &keys, 32, 4, "1M");
    check(gpu, &keys, 32, 8, "1M");
}

#[test]
fn all_bits_set_and_extremes() {
    let gpu = gpu();
    let mut keys = vec![u32::MAX; 3000];
    keys.extend([0, 1, u32::MAX - 1, 0x8000_0000, 0x7FFF_FFFF, 0, u32::MAX]);
    keys.extend(random_keys(5000, 1 << 32, 7));
    for digit_bits in [4, 8] {
        check(gpu, &keys, 32, digit_bits, "extremes");
    }
}

#[test]
fn many_duplicates_are_stable() {
    // Few distinct keys, so nearly every key has thousands of equals: the values (input positions)
    // must come out increasing within each key, across tiles.
    let gpu = gpu();
    for digit_bits in [4, 8] {
        check(gpu, &random_keys(50_000, 3, 8), 32, digit_bits, "3 distinct keys");
        let spread: Vec<u32> = random_keys(50_000, 16, 9).iter().map(|k| k << 28 | 0x0ABC_DEF0).collect();
        check(gpu, &spread, 32, digit_bits, "16 distinct high nibbles");
        check(gpu, &vec![42; 10_000], 32, digit_bits, "one key");
    }
}

#[test]
fn subsets_of_the_key_bits() {
    // Bits above key_bits are not sorted on but travel with the key; 20 and 12 bits with 8-bit digits
    // end in a 4-bit pass, 20 bits with 4-bit digits and 4 bits make an odd number of passes (final copy).
    let gpu = gpu();
    let keys = random_keys(20_000, 1 << 32, 10);
    for (key_bits, digit_bits) in [(20, 4), (20, 8), (12, 8), (4, 4), (1, 4), (3, 8), (31, 4), (24, 8)] {
        check(gpu, &keys, key_bits, digit_bits, &format!("{key_bits} bits"));
    }
}

#[test]
fn reused_for_several_sizes() {
    // One prepared sort (one set of ping-pong buffers) serves any count up to its capacity.
    let gpu = gpu();
    let sort = RadixSort::new(gpu, 10_000, 32).unwrap();
    for (i, n) in [10_000usize, 1, 5000, 4097].into_iter().enumerate() {
        check_with(gpu, &sort, &random_keys(n, 1 << 32, 20 + i as u64), 32, "reused");
    }
}

#[test]
fn empty_sort_is_a_no_op() {
    let gpu = gpu();
    let sort = RadixSort::new(gpu, 100, 32).unwrap();
    let keys = gpu.upload(&[3u32, 2, 1], &[3]).unwrap();
    let vals = gpu.upload(&[7u32, 8, 9], &[3]).unwrap();
    gpu.run(&sort.kernels(gpu, &keys, &vals, Count::Host(0)).unwrap().kernels()).unwrap();
    assert_eq!(gpu.download::<u32>(&keys).unwrap(), vec![3, 2, 1]);
    assert_eq!(gpu.download::<u32>(&vals).unwrap(), vec![7, 8, 9]);
}

#[test]
fn count_read_from_the_gpu() {
    // Prepared once for a device count; each run sorts only the first `n` pairs and leaves the rest.
    let gpu = gpu();
    let cap = 10_000;
    let keys = random_keys(cap, 1 << 32, 30);
    let values: Vec<u32> = (0..cap as u32).collect();
    for digit_bits in [4, 8] {
        let sort = RadixSort::with_digit_bits(gpu, cap, 28, digit_bits).unwrap();
        let (kt, vt) = (gpu.zeros(&[cap], DType::U32).unwrap(), gpu.zeros(&[cap], DType::U32).unwrap());
        let count = gpu.zeros(&[1], DType::U32).unwrap();
        let passes = sort.kernels(gpu, &kt, &vt, Count::Device(&count)).unwrap();
        for n in [0usize, 1, 2048, 4097, cap] {
            gpu.write(&kt, &keys).unwrap();
            gpu.write(&vt, &values).unwrap();
            gpu.write(&count, &[n as u32]).unwrap();
            gpu.run(&passes.kernels()).unwrap();
            let (mut want_k, mut want_v) = reference::sort_pairs(&keys[..n], &values[..n], 28);
            want_k.extend(&keys[n..]);
            want_v.extend(&values[n..]);
            assert_eq!(gpu.download::<u32>(&kt).unwrap(), want_k, "{digit_bits}-bit, count {n}: keys");
            assert_eq!(gpu.download::<u32>(&vt).unwrap(), want_v, "{digit_bits}-bit, count {n}: values");
        }
    }
}

#[test]
fn windows_of_larger_buffers() {
    // Offsets that are not multiples of 4 take the element-by-element path, the others the vec4 views.
    let gpu = gpu();
    let keys = random_keys(7000, 1 << 32, 40);
    let positions: Vec<u32> = (0..7000).collect();
    for (koff, voff, digit_bits) in [(5, 1000, 8), (8, 1000, 4), (4, 12, 8)] {
        let kt = gpu.upload(&keys, &[7000]).unwrap();
        let vt = gpu.upload(&positions, &[7000]).unwrap();
        let sort = RadixSort::with_digit_bits(gpu, 5000, 20, digit_bits).unwrap();
        let (k, v) = (kt.view(koff, &[5000]).unwrap(), vt.view(voff, &[5000]).unwrap());
        gpu.run(&sort.kernels(gpu, &k, &v, Count::Host(4999)).unwrap().kernels()).unwrap();
        let (want_k, want_v) = reference::sort_pairs(&keys[koff..koff + 4999], &positions[voff..voff + 4999], 20);
        let (got_k, got_v): (Vec<u32>, Vec<u32>) = (gpu.download(&kt).unwrap(), gpu.download(&vt).unwrap());
        let what = format!("offsets {koff}, {voff}");
        assert_eq!(&got_k[koff..koff + 4999], &want_k[..], "{what}");
        assert_eq!(&got_v[voff..voff + 4999], &want_v[..], "{what}");
        assert_eq!(&got_k[..koff], &keys[..koff], "{what}");
        assert_eq!(&got_k[koff + 4999..], &keys[koff + 4999..], "{what}");
        assert_eq!(&got_v[..voff], &positions[..voff], "{what}");
        assert_eq!(&got_v[voff + 4999..], &positions[voff + 4999..], "{what}");
    }
}

#[test]
fn portable_variant_without_subgroups() {
    let gpu = gpu_without_subgroups();
    for digit_bits in [4, 8] {
        check(gpu, &random_keys(10_001, 1 << 32, 50), 32, digit_bits, "portable");
        check(gpu, &random_keys(10_001, 5, 51), 32, digit_bits, "portable duplicates");
    }
}

#[test]
fn bad_arguments_are_errors() {
    let gpu = gpu();
    assert!(RadixSort::new(gpu, 10, 0).is_err());
    assert!(RadixSort::new(gpu, 10, 33).is_err());
    assert!(RadixSort::with_digit_bits(gpu, 10, 32, 5).is_err());
    let sort = RadixSort::new(gpu, 100, 32).unwrap();
    let k = gpu.zeros(&[100], DType::U32).unwrap();
    let v = gpu.zeros(&[100], DType::U32).unwrap();
    let f = gpu.zeros(&[100], DType::F32).unwrap();
    let short = gpu.zeros(&[10], DType::U32).unwrap();
    let err = |r: bevdilation::Result<bevdilation::ops::Passes>| r.unwrap_err().to_string();
    assert!(err(sort.kernels(gpu, &k, &v, Count::Host(101))).contains("capacity"));
    assert!(err(sort.kernels(gpu, &f, &v, Count::Host(10))).contains("u32"));
    assert!(err(sort.kernels(gpu, &k, &k, Count::Host(10))).contains("alias"));
    assert!(err(sort.kernels(gpu, &k, &short, Count::Host(11))).contains("fewer"));
    assert!(err(sort.kernels(gpu, &k, &v, Count::Device(&f))).contains("u32"));
}
