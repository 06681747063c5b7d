//! hash_table.wgsl against reference::hash_table (a HashMap): present and absent keys, voxel-grid
//! keys, keys chosen to share one home slot (long probe chains, wrapping past the last slot),
//! duplicates (smallest value wins), a table filled to its element bound, the reserved key, counts
//! read from the GPU, reuse after clear, and bad arguments. Values are moved, not computed: exact.
use crate::common;

use bevdilation::ops::hash_table::{HashTable, EMPTY};
use bevdilation::ops::Count;
use bevdilation::reference::{hash_table as reference, Rng};
use bevdilation::{DType, Gpu};
use common::gpu;

/// Clears `table`, inserts the pairs, looks up `queries`, and checks against the HashMap.
fn check(gpu: &Gpu, table: &HashTable, keys: &[u32], values: &[u32], queries: &[u32], what: &str) {
    let (n, m) = (keys.len(), queries.len());
    let kt = gpu.upload(keys, &[n]).unwrap();
    let vt = gpu.upload(values, &[n]).unwrap();
    let qt = gpu.upload(queries, &[m]).unwrap();
    let out = gpu.zeros(&[m], DType::U32).unwrap();
    let clear = table.clear(gpu).unwrap();
    let insert = table.insert(gpu, &kt, &vt, Count::Host(n)).unwrap();
    let lookup = table.lookup(gpu, &qt, &out, Count::Host(m)).unwrap();
    let mut kernels = vec![&clear];
    kernels.extend(insert.kernels());
    kernels.extend(lookup.kernels());
    gpu.run(&kernels).unwrap();
    let want = reference::lookup(&reference::build(keys, values), queries);
    let got: Vec<u32> = gpu.download(&out).unwrap();
    if let Some(i) = (0..m).find(|&i| got[i] != want[i]) {
        panic!("{what}: query {i} (key {:#x}) gives {:#x} but the reference says {:#x}", queries[i], got[i], want[i]);
    }
    let rejected = keys.iter().filter(|&&k| k == EMPTY).count() as u32;
    assert_eq!(gpu.download::<u32>(table.status()).unwrap(), vec![rejected], "{what}: rejected keys");
}

/// Linearised voxel keys z * Y * X + y * X + x of a grid.
fn voxel_keys(n: usize, (z, y, x): (u64, u64, u64), seed: u64) -> Vec<u32> {
    let mut rng = Rng::new(seed);
    (0..n).map(|_| ((rng.below(z) * y + rng.below(y)) * x + rng.below(x)) as u32).collect()
}

#[test]
fn present_and_absent_keys() {
    let gpu = gpu();
    for (i, n) in [1usize, 255, 256, 257, 10_000].into_iter().enumerate() {
        let table = HashTable::new(gpu, n).unwrap();
        assert!(table.capacity().is_power_of_two() && table.capacity() >= 2 * n);
        // Distinct keys: a shuffled range, values their positions.
        let mut rng = Rng::new(i as u64);
        let mut keys: Vec<u32> = (0..n as u32).map(|k| k * 7 + 3).collect();
        for j in (1..n).rev() {
            keys.swap(j, rng.below(j as u64 + 1) as usize);
        }
        let values: Vec<u32> = (0..n as u32).collect();
        // Every present key, then as many absent ones (including 0 and the neighbours of present keys).
        let mut queries = keys.clone();
        queries.extend((0..n as u32).map(|k| k * 7 + 4));
        queries.extend([0, 1, 2, u32::MAX - 1, EMPTY]);
        check(gpu, &table, &keys, &values, &queries, &format!("n={n}"));
    }
}

#[test]
fn voxel_grid_keys_with_duplicates() {
    // Random voxels of a 41 x 1440 x 1440 grid, many repeated: each key keeps its smallest value.
    let gpu = gpu();
    let n = 100_000;
    let mut keys = voxel_keys(n / 2, (41, 1440, 1440), 1);
    let again = keys.clone();
    keys.extend(again.iter().rev());
    let mut rng = Rng::new(2);
    let values: Vec<u32> = (0..n).map(|_| rng.below(1 << 30) as u32).collect();
    let table = HashTable::new(gpu, n).unwrap();
    let mut queries = keys.clone();
    queries.extend(voxel_keys(n, (41, 1440, 1440), 3));
    check(gpu, &table, &keys, &values, &queries, "voxels");
}

#[test]
fn colliding_keys() {
    // Keys sharing one home slot form one probe chain; with the home slot near the end the chain
    // wraps to slot 0. Other keys with home slots inside the chain must still be found.
    let gpu = gpu();
    let table = HashTable::new(gpu, 200).unwrap();
    let cap = table.capacity();
    for home in [5, cap - 3] {
        let same: Vec<u32> = (0..u32::MAX).filter(|&k| reference::home_slot(k, cap) == home).take(60).collect();
        let near: Vec<u32> =
            (0..u32::MAX).filter(|&k| (home..home + 40).contains(&reference::home_slot(k, cap))).take(100).collect();
        let mut keys = same.clone();
        keys.extend(&near);
        keys.sort_unstable();
        keys.dedup();
        keys.truncate(200);
        let values: Vec<u32> = (0..keys.len() as u32).map(|v| v * 3).collect();
        let mut queries = keys.clone();
        // Absent keys with the same home slot walk the whole chain.
        queries.extend((0..u32::MAX).filter(|&k| reference::home_slot(k, cap) == home && !keys.contains(&k)).take(20));
        check(gpu, &table, &keys, &values, &queries, &format!("home slot {home}"));
    }
}

#[test]
fn filled_to_the_element_bound() {
    // max_elements distinct keys: the load factor reaches its bound (1/2 for a power-of-two bound).
    let gpu = gpu();
    let n = 4096;
    let table = HashTable::new(gpu, n).unwrap();
    assert_eq!(table.capacity(), 2 * n);
    let keys: Vec<u32> = (0..n as u32).map(|k| k.wrapping_mul(2_654_435_761)).collect();
    let values: Vec<u32> = (0..n as u32).rev().collect();
    let mut queries = keys.clone();
    queries.extend((0..n as u32).map(|k| k.wrapping_mul(2_654_435_761) ^ 1));
    check(gpu, &table, &keys, &values, &queries, "full");
    let (slot_keys, _) = table.slots();
    let used = gpu.download::<u32>(slot_keys).unwrap().iter().filter(|&&k| k != EMPTY).count();
    assert_eq!(used, n, "every key in one slot");
}

#[test]
fn reserved_key_is_skipped_and_counted() {
    let gpu = gpu();
    let table = HashTable::new(gpu, 10).unwrap();
    let keys = [5, EMPTY, 6, EMPTY, EMPTY, 7];
    let values = [50, 1, 60, 2, 3, 70];
    check(gpu, &table, &keys, &values, &[5, 6, 7, EMPTY, 8], "reserved");
}

#[test]
fn counts_read_from_the_gpu_and_reuse_after_clear() {
    let gpu = gpu();
    let cap = 1000;
    let table = HashTable::new(gpu, cap).unwrap();
    let keys = voxel_keys(cap, (10, 100, 100), 4);
    let values: Vec<u32> = (0..cap as u32).collect();
    let (kt, vt) = (gpu.upload(&keys, &[cap]).unwrap(), gpu.upload(&values, &[cap]).unwrap());
    let out = gpu.zeros(&[cap], DType::U32).unwrap();
    let counts = gpu.zeros(&[2], DType::U32).unwrap();
    let (n_insert, n_lookup) = (counts.view(0, &[1]).unwrap(), counts.view(1, &[1]).unwrap());
    let clear = table.clear(gpu).unwrap();
    let insert = table.insert(gpu, &kt, &vt, Count::Device(&n_insert)).unwrap();
    let lookup = table.lookup(gpu, &kt, &out, Count::Device(&n_lookup)).unwrap();
    for (ni, nl) in [(0usize, 10usize), (cap, cap), (300, cap), (cap + 50, 700)] {
        gpu.write(&counts, &[ni as u32, nl as u32]).unwrap();
        gpu.write(&out, &vec![123u32; cap]).unwrap();
        let mut kernels = vec![&clear];
        kernels.extend(insert.kernels());
        kernels.extend(lookup.kernels());
        gpu.run(&kernels).unwrap();
        // Insert counts above the bound are clamped to it.
        let map = reference::build(&keys[..ni.min(cap)], &values[..ni.min(cap)]);
        let mut want = reference::lookup(&map, &keys[..nl]);
        want.resize(cap, 123);
        assert_eq!(gpu.download::<u32>(&out).unwrap(), want, "insert {ni}, lookup {nl}");
    }
}

#[test]
fn empty_insert_and_lookup() {
    let gpu = gpu();
    let table = HashTable::new(gpu, 0).unwrap();
    check(gpu, &table, &[], &[], &[1, 2, 3], "nothing inserted");
    let kt = gpu.upload(&[1u32], &[1]).unwrap();
    let out = gpu.upload(&[9u32], &[1]).unwrap();
    gpu.run(&table.lookup(gpu, &kt, &out, Count::Host(0)).unwrap().kernels()).unwrap();
    assert_eq!(gpu.download::<u32>(&out).unwrap(), vec![9], "no lookups, nothing written");
}

#[test]
fn bad_arguments_are_errors() {
    let gpu = gpu();
    let table = HashTable::new(gpu, 10).unwrap();
    let k = gpu.zeros(&[10], DType::U32).unwrap();
    let v = gpu.zeros(&[10], DType::U32).unwrap();
    let f = gpu.zeros(&[10], DType::F32).unwrap();
    let err = |r: bevdilation::Result<bevdilation::ops::Passes>| r.unwrap_err().to_string();
    assert!(err(table.insert(gpu, &k, &v, Count::Host(11))).contains("capacity"));
    assert!(err(table.insert(gpu, &f, &v, Count::Host(5))).contains("u32"));
    assert!(err(table.insert(gpu, &k, &v.view(0, &[4]).unwrap(), Count::Host(5))).contains("fewer"));
    assert!(err(table.lookup(gpu, &k, &k, Count::Host(5))).contains("alias"));
    assert!(err(table.lookup(gpu, &k, &f, Count::Host(5))).contains("u32"));
    assert!(err(table.lookup(gpu, &k, &v, Count::Host(11))).contains("capacity"));
}

#[test]
fn indirect_grid_beyond_65535_workgroups() {
    // A device count of 65535 * 256 + 300 lookups needs 65537 workgroups: the dispatch arguments
    // written on the GPU split the grid over y, and the surplus workgroups must write nothing.
    let gpu = gpu();
    let table = HashTable::new(gpu, 3).unwrap();
    let kt = gpu.upload(&[10u32, 20, 30], &[3]).unwrap();
    let vt = gpu.upload(&[1u32, 2, 3], &[3]).unwrap();
    let n = 65535 * 256 + 300;
    let queries: Vec<u32> = (0..n as u32).map(|i| (i % 40) * 5).collect();
    let qt = gpu.zeros(&[n + 100], DType::U32).unwrap();
    gpu.write(&qt.view(0, &[n]).unwrap(), &queries).unwrap();
    let out = gpu.zeros(&[n + 100], DType::U32).unwrap();
    let count = gpu.upload(&[n as u32], &[1]).unwrap();
    let clear = table.clear(gpu).unwrap();
    let insert = table.insert(gpu, &kt, &vt, Count::Host(3)).unwrap();
    let lookup = table.lookup(gpu, &qt, &out, Count::Device(&count)).unwrap();
    assert!(matches!(lookup.list.last().unwrap().grid(), bevdilation::gpu::Grid::Indirect { .. }));
    let mut kernels = vec![&clear];
    kernels.extend(insert.kernels());
    kernels.extend(lookup.kernels());
    gpu.run(&kernels).unwrap();
    let got: Vec<u32> = gpu.download(&out).unwrap();
    for (i, (&g, &q)) in got.iter().zip(&queries).enumerate() {
        let want = match q {
            10 => 1,
            20 => 2,
            30 => 3,
            _ => EMPTY,
        };
        assert_eq!(g, want, "query {i} ({q})");
    }
    assert!(got[n..].iter().all(|&v| v == 0), "wrote past the count");
}
