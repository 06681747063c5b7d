//! CPU twin of `shaders/upsample_nearest.wgsl`: PyTorch's nearest interpolation to a given size.

/// PyTorch's source index for output index `dst`: `min(floor(dst * (input as f32 / output as f32)), input - 1)`
/// in f32 (this also gives PyTorch's special cases: identity for equal sizes, `dst >> 1` for twice the size).
pub fn source_index(dst: usize, input: usize, output: usize) -> usize {
    let scale = input as f32 / output as f32;
    ((dst as f32 * scale).floor() as usize).min(input - 1)
}

/// Nearest resize of `planes` `[hi, wi]` images to `[ho, wo]`; returns `[planes, ho, wo]`.
pub fn upsample_nearest(x: &[f32], [planes, hi, wi]: [usize; 3], [ho, wo]: [usize; 2]) -> Vec<f32> {
    assert_eq!(x.len(), planes * hi * wi);
    let mut out = Vec::with_capacity(planes * ho * wo);
    for p in 0..planes {
        for oy in 0..ho {
            let sy = source_index(oy, hi, ho);
            for ox in 0..wo {
                out.push(x[(p * hi + sy) * wi + source_index(ox, wi, wo)]);
            }
        }
    }
    out
}
