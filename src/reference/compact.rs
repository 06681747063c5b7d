//! CPU twin of stream compaction (`shaders/scan.wgsl`, `compact_down`): a filter.

/// The elements of `values` (or their indices when `values` is `None`) whose flag is nonzero, in order.
pub fn compact(flags: &[u32], values: Option<&[u32]>) -> Vec<u32> {
    let mut out = Vec::new();
    for (i, &f) in flags.iter().enumerate() {
        if f != 0 {
            out.push(match values {
                Some(v) => v[i],
                None => i as u32,
            });
        }
    }
    out
}
