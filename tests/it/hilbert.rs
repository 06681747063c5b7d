//! hilbert.wgsl (Skilling's transpose) and reference::hilbert (classic rotate-and-flip) against the
//! official curve's values (tests/data/hilbert-reference.json, a copy of the project's shared file) and
//! against each other at every rank 0..=16; the grid's corners and edges, out-of-grid cells, views,
//! counts below capacity, N = 0 and 1, sizes that are not a multiple of the workgroup, bad input.
//! Keys are integers: every comparison is exact.
use crate::common;

use bevdilation::ops::hilbert::{hilbert, rank_for, OUT_OF_GRID};
use bevdilation::ops::permute::gather;
use bevdilation::reference::{hilbert as reference, permute as ref_permute, Rng};
use bevdilation::{DType, Gpu};
use common::gpu;

/// The reference file: `rank4_table[y][x]` (16 x 16) and `rank8_samples` as `[y, x, index]`.
struct Official {
    rank4: Vec<Vec<u32>>,
    rank8: Vec<[u32; 3]>,
}

/// The integers of the JSON array that follows `"key":` (nested lists flattened in order).
fn numbers_after(json: &str, key: &str) -> Vec<u32> {
    let at = json.find(&format!("\"{key}\"")).unwrap_or_else(|| panic!("{key} missing"));
    let rest = &json[at + key.len() + 2..];
    let start = rest.find('[').unwrap();
    let mut depth = 0;
    let mut end = start;
    for (i, ch) in rest[start..].char_indices() {
        match ch {
            '[' => depth += 1,
            ']' => depth -= 1,
            _ => {}
        }
        if depth == 0 {
            end = start + i;
            break;
        }
    }
    rest[start..end]
        .split(|ch: char| !ch.is_ascii_digit())
        .filter(|s| !s.is_empty())
        .map(|s| s.parse().unwrap())
        .collect()
}

fn official() -> Official {
    let json = include_str!("../data/hilbert-reference.json");
    let t = numbers_after(json, "rank4_table");
    assert_eq!(t.len(), 256);
    let s = numbers_after(json, "rank8_samples");
    assert!(s.len().is_multiple_of(3) && !s.is_empty());
    Official {
        rank4: t.chunks(16).map(|r| r.to_vec()).collect(),
        rank8: s.chunks(3).map(|c| [c[0], c[1], c[2]]).collect(),
    }
}

/// `(b, z, y, x)` rows for cells `(y, x)`.
fn rows(cells: &[(i32, i32)]) -> Vec<i32> {
    cells.iter().flat_map(|&(y, x)| [0, 0, y, x]).collect()
}

/// GPU keys of `cells` at `rank`.
fn gpu_keys(gpu: &Gpu, cells: &[(i32, i32)], rank: u32) -> Vec<u32> {
    let n = cells.len();
    let ct = gpu.upload(&rows(cells), &[n, 4]).unwrap();
    let keys = gpu.zeros(&[n], DType::U32).unwrap();
    gpu.run(&[&hilbert(gpu, &ct, rank, n, &keys).unwrap()]).unwrap();
    gpu.download(&keys).unwrap()
}

#[test]
fn matches_the_official_curve_exactly() {
    let gpu = gpu();
    let off = official();
    let mut cells = Vec::new();
    let mut want = Vec::new();
    for (y, row) in off.rank4.iter().enumerate() {
        for (x, &d) in row.iter().enumerate() {
            cells.push((y as i32, x as i32));
            want.push(d);
        }
    }
    // The 16 x 16 table is a Hilbert curve: a permutation of 0..256.
    let mut sorted = want.clone();
    sorted.sort();
    assert_eq!(sorted, (0..256).collect::<Vec<u32>>());
    let cpu: Vec<u32> = cells.iter().map(|&(y, x)| reference::hilbert_index(y, x, 4)).collect();
    assert_eq!(cpu, want, "CPU reference, rank 4 table");
    assert_eq!(gpu_keys(gpu, &cells, 4), want, "GPU, rank 4 table");

    let cells8: Vec<(i32, i32)> = off.rank8.iter().map(|s| (s[0] as i32, s[1] as i32)).collect();
    let want8: Vec<u32> = off.rank8.iter().map(|s| s[2]).collect();
    let cpu8: Vec<u32> = cells8.iter().map(|&(y, x)| reference::hilbert_index(y, x, 8)).collect();
    assert_eq!(cpu8, want8, "CPU reference, rank 8 samples");
    assert_eq!(gpu_keys(gpu, &cells8, 8), want8, "GPU, rank 8 samples");
}

#[test]
fn gpu_matches_reference_at_every_rank() {
    let gpu = gpu();
    let mut rng = Rng::new(1);
    for rank in 0..=16u32 {
        let side = 1u64 << rank;
        // Random cells plus the corners and edge midpoints (coordinates at the grid's max).
        let m = side as i32 - 1;
        let mut cells = vec![(0, 0), (0, m), (m, 0), (m, m), (m / 2, m), (m, m / 2)];
        cells.extend((0..995).map(|_| (rng.below(side) as i32, rng.below(side) as i32)));
        let want: Vec<u32> = cells.iter().map(|&(y, x)| reference::hilbert_index(y, x, rank)).collect();
        assert_eq!(gpu_keys(gpu, &cells, rank), want, "rank {rank}");
    }
}

#[test]
fn every_cell_once_and_neighbours_adjacent() {
    // Small ranks in full: the keys are a permutation of 0..4^r, consecutive keys are grid neighbours,
    // the curve starts at (0, 0) and (as in the official template) ends at (2^r - 1, 0).
    let gpu = gpu();
    for rank in [1u32, 2, 3, 5, 6] {
        let side = 1i32 << rank;
        let cells: Vec<(i32, i32)> = (0..side).flat_map(|y| (0..side).map(move |x| (y, x))).collect();
        let keys = gpu_keys(gpu, &cells, rank);
        let mut at = vec![None; cells.len()];
        for (c, &k) in cells.iter().zip(&keys) {
            assert!(at[k as usize].replace(*c).is_none(), "rank {rank}: key {k} twice");
        }
        let at: Vec<(i32, i32)> = at.into_iter().map(Option::unwrap).collect();
        for w in at.windows(2) {
            assert_eq!((w[0].0 - w[1].0).abs() + (w[0].1 - w[1].1).abs(), 1, "rank {rank}: {:?}", w);
        }
        assert_eq!((at[0], *at.last().unwrap()), ((0, 0), (side - 1, 0)), "rank {rank}");
    }
}

#[test]
fn model_grid_180_in_full() {
    // Every cell of the model's 180 x 180 BEV at rank 8: distinct keys, equal to the reference.
    let gpu = gpu();
    let rank = rank_for(180);
    assert_eq!(rank, 8);
    assert_eq!((rank_for(1), rank_for(2), rank_for(128), rank_for(129)), (0, 1, 7, 8));
    let cells: Vec<(i32, i32)> = (0..180).flat_map(|y| (0..180).map(move |x| (y, x))).collect();
    let keys = gpu_keys(gpu, &cells, rank);
    let want: Vec<u32> = cells.iter().map(|&(y, x)| reference::hilbert_index(y, x, rank)).collect();
    assert_eq!(keys, want);
    let mut sorted = keys.clone();
    sorted.sort();
    sorted.dedup();
    assert_eq!(sorted.len(), keys.len(), "keys must be distinct");
}

#[test]
fn out_of_grid_cells_get_the_sentinel() {
    let gpu = gpu();
    let cells = [(-1, 0), (0, -1), (256, 0), (0, 256), (i32::MIN, i32::MAX), (255, 255), (0, 0)];
    let keys = gpu_keys(gpu, &cells, 8);
    let want: Vec<u32> = cells.iter().map(|&(y, x)| reference::hilbert_index(y, x, 8)).collect();
    assert_eq!(keys, want);
    assert_eq!(&keys[..5], &[OUT_OF_GRID; 5]);
    assert!(keys[5] < OUT_OF_GRID && keys[6] == 0);
    // At rank 16, 65535 is in the grid and 65536 is not.
    let keys = gpu_keys(gpu, &[(65535, 65535), (65536, 0), (0, 65536)], 16);
    assert_eq!(keys, vec![reference::hilbert_index(65535, 65535, 16), OUT_OF_GRID, OUT_OF_GRID]);
}

#[test]
fn counts_sizes_and_views() {
    let gpu = gpu();
    let mut rng = Rng::new(2);
    for n in [1usize, 255, 256, 257, 1000] {
        let cells: Vec<(i32, i32)> = (0..n).map(|_| (rng.below(180) as i32, rng.below(180) as i32)).collect();
        let want: Vec<u32> = cells.iter().map(|&(y, x)| reference::hilbert_index(y, x, 8)).collect();
        assert_eq!(gpu_keys(gpu, &cells, 8), want, "n = {n}");
    }
    // count below the capacity: keys after count keep their contents.
    let cap = 300;
    let cells: Vec<(i32, i32)> = (0..cap).map(|_| (rng.below(256) as i32, rng.below(256) as i32)).collect();
    let ct = gpu.upload(&rows(&cells), &[cap, 4]).unwrap();
    let keys = gpu.upload(&vec![7u32; cap], &[cap]).unwrap();
    gpu.run(&[&hilbert(gpu, &ct, 8, 260, &keys).unwrap()]).unwrap();
    let mut want: Vec<u32> = cells.iter().map(|&(y, x)| reference::hilbert_index(y, x, 8)).collect();
    want[260..].fill(7);
    assert_eq!(gpu.download::<u32>(&keys).unwrap(), want);
    // N = 0: a kernel that does nothing.
    let k = hilbert(gpu, &ct, 8, 0, &keys).unwrap();
    gpu.run(&[&k]).unwrap();
    assert_eq!(gpu.download::<u32>(&keys).unwrap(), want);
    let empty = gpu.zeros(&[0, 4], DType::I32).unwrap();
    let no_keys = gpu.zeros(&[0], DType::U32).unwrap();
    gpu.run(&[&hilbert(gpu, &empty, 8, 0, &no_keys).unwrap()]).unwrap();
    // Windows: coords rows 3..13 of a bigger tensor, keys written from element 5.
    let big = gpu.upload(&rows(&cells[..20]), &[20, 4]).unwrap();
    let out = gpu.upload(&[9u32; 20], &[20]).unwrap();
    let k = hilbert(gpu, &big.view(12, &[10, 4]).unwrap(), 8, 10, &out.view(5, &[10]).unwrap()).unwrap();
    gpu.run(&[&k]).unwrap();
    let mut want = vec![9u32; 20];
    for i in 0..10 {
        want[5 + i] = reference::hilbert_index(cells[3 + i].0, cells[3 + i].1, 8);
    }
    assert_eq!(gpu.download::<u32>(&out).unwrap(), want);
}

#[test]
fn ordering_chain_with_a_cpu_sort() {
    // hilbert → (here a CPU stable sort; on the GPU the radix sort of (key, 0..N)) → gather of the
    // features: the gathered rows are the voxels in curve order.
    let gpu = gpu();
    let mut rng = Rng::new(3);
    let (n, c) = (777, 5);
    // Distinct cells of the 180 x 180 grid, in random order.
    let all = ref_permute::random_permutation(&mut rng, 180 * 180);
    let cells: Vec<(i32, i32)> = all[..n].iter().map(|&k| ((k / 180) as i32, (k % 180) as i32)).collect();
    let keys = gpu_keys(gpu, &cells, 8);
    let perm = ref_permute::sort_permutation(&keys);
    let feats = rng.vec(n * c, -1.0, 1.0);
    let (ft, pt) = (gpu.upload(&feats, &[n, c]).unwrap(), gpu.upload(&perm, &[n]).unwrap());
    let out = gpu.zeros(&[n, c], DType::F32).unwrap();
    gpu.run(&[&gather(gpu, &ft, &pt, n, false, &out).unwrap()]).unwrap();
    let got: Vec<f32> = gpu.download(&out).unwrap();
    let mut prev = None;
    for i in 0..n {
        let j = perm[i] as usize;
        assert_eq!(&got[i * c..(i + 1) * c], &feats[j * c..(j + 1) * c]);
        let k = reference::hilbert_index(cells[j].0, cells[j].1, 8);
        assert!(prev < Some(k), "keys must increase along the order");
        prev = Some(k);
    }
}

#[test]
fn bad_input_is_an_error() {
    let gpu = gpu();
    let coords = gpu.zeros(&[10, 4], DType::I32).unwrap();
    let keys = gpu.zeros(&[10], DType::U32).unwrap();
    assert!(hilbert(gpu, &coords, 17, 10, &keys).is_err(), "rank 17");
    assert!(hilbert(gpu, &coords, 8, 11, &keys).is_err(), "count above capacity");
    assert!(hilbert(gpu, &gpu.zeros(&[10, 3], DType::I32).unwrap(), 8, 10, &keys).is_err(), "[N, 3]");
    assert!(hilbert(gpu, &gpu.zeros(&[10, 4], DType::F32).unwrap(), 8, 10, &keys).is_err(), "f32 coords");
    assert!(hilbert(gpu, &coords, 8, 10, &gpu.zeros(&[10], DType::I32).unwrap()).is_err(), "i32 keys");
    assert!(hilbert(gpu, &coords, 8, 10, &gpu.zeros(&[9], DType::U32).unwrap()).is_err(), "short keys");
}
