//! CPU twin of `shaders/radix_sort.wgsl`: the standard library's stable sort.

/// `(keys, values)` reordered stably by `key & (2^key_bits - 1)` (equal keys keep their input order).
pub fn sort_pairs(keys: &[u32], values: &[u32], key_bits: u32) -> (Vec<u32>, Vec<u32>) {
    let mask = if key_bits >= 32 { u32::MAX } else { (1u32 << key_bits) - 1 };
    let mut pairs: Vec<(u32, u32)> = keys.iter().copied().zip(values.iter().copied()).collect();
    pairs.sort_by_key(|&(k, _)| k & mask);
    pairs.into_iter().unzip()
}
