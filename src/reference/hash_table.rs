//! CPU twin of `shaders/hash_table.wgsl`: a `HashMap`, plus the shader's slot function (to build
//! colliding keys in the tests).

use std::collections::HashMap;

/// The reserved key / absent value.
pub const EMPTY: u32 = u32::MAX;

/// The map the table holds after inserting `(keys[i], values[i])`: the key `EMPTY` is skipped and
/// duplicate keys keep their smallest value.
pub fn build(keys: &[u32], values: &[u32]) -> HashMap<u32, u32> {
    let mut map = HashMap::new();
    for (&k, &v) in keys.iter().zip(values) {
        if k != EMPTY {
            let e = map.entry(k).or_insert(v);
            *e = (*e).min(v);
        }
    }
    map
}

/// The value of each query, `EMPTY` when absent.
pub fn lookup(map: &HashMap<u32, u32>, queries: &[u32]) -> Vec<u32> {
    queries.iter().map(|q| map.get(q).copied().unwrap_or(EMPTY)).collect()
}

/// The first slot probed for `key` in a table of `capacity` (a power of two) slots: MurmurHash3's
/// 32-bit finaliser, masked.
pub fn home_slot(key: u32, capacity: usize) -> usize {
    let mut h = key;
    h ^= h >> 16;
    h = h.wrapping_mul(0x85EB_CA6B);
    h ^= h >> 13;
    h = h.wrapping_mul(0xC2B2_AE35);
    h ^= h >> 16;
    h as usize & (capacity - 1)
}
