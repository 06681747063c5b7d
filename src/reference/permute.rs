//! CPU twin of `shaders/permute.wgsl`: row gather, scatter, reversal and the inverse permutation.

use super::Rng;

/// The row `i` of the output reads (gather) or writes (scatter) `perm[i]`, or `perm[count-1-i]` with `reverse`.
fn target(perm: &[u32], i: usize, count: usize, reverse: bool) -> usize {
    perm[if reverse { count - 1 - i } else { i }] as usize
}

/// `out[i] = src[perm[i]]` for the first `count` rows of width `c`; the rest of `out` is kept.
/// Entries `>= count` give zero rows.
pub fn gather<T: Copy + Default>(src: &[T], perm: &[u32], count: usize, c: usize, reverse: bool, out: &mut [T]) {
    for i in 0..count {
        let j = target(perm, i, count, reverse);
        for k in 0..c {
            out[i * c + k] = if j < count { src[j * c + k] } else { T::default() };
        }
    }
}

/// `out[perm[i]] = src[i]` for the first `count` rows of width `c`; entries `>= count` are dropped.
pub fn scatter<T: Copy>(src: &[T], perm: &[u32], count: usize, c: usize, reverse: bool, out: &mut [T]) {
    for i in 0..count {
        let j = target(perm, i, count, reverse);
        if j < count {
            out[j * c..(j + 1) * c].copy_from_slice(&src[i * c..(i + 1) * c]);
        }
    }
}

/// `out[i] = src[count-1-i]` for the first `count` rows of width `c`.
pub fn reverse<T: Copy>(src: &[T], count: usize, c: usize, out: &mut [T]) {
    for i in 0..count {
        let j = count - 1 - i;
        out[i * c..(i + 1) * c].copy_from_slice(&src[j * c..(j + 1) * c]);
    }
}

/// `inv[perm[i]] = i` for `i < count`; entries `>= count` are dropped.
pub fn invert(perm: &[u32], count: usize, inv: &mut [u32]) {
    for (i, &j) in perm[..count].iter().enumerate() {
        if (j as usize) < count {
            inv[j as usize] = i as u32;
        }
    }
}

/// A uniformly random permutation of `0..n` (Fisher–Yates).
pub fn random_permutation(rng: &mut Rng, n: usize) -> Vec<u32> {
    let mut p: Vec<u32> = (0..n as u32).collect();
    for i in (1..n).rev() {
        p.swap(i, rng.below(i as u64 + 1) as usize);
    }
    p
}

/// The permutation that sorts `keys` stably (ties keep their order): `keys[perm[i]]` is non-decreasing.
pub fn sort_permutation(keys: &[u32]) -> Vec<u32> {
    let mut p: Vec<u32> = (0..keys.len() as u32).collect();
    p.sort_by_key(|&i| keys[i as usize]);
    p
}
