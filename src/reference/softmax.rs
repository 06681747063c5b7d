//! CPU twin of `shaders/softmax.wgsl` (f64, max subtracted).

use std::ops::Range;

/// Softmax of `x` seen as `[outer, a, inner]` along the middle axis, over `range` of it only;
/// returns the compact `[outer, range.len(), inner]`.
pub fn softmax(x: &[f32], [outer, a, inner]: [usize; 3], range: Range<usize>) -> Vec<f32> {
    assert_eq!(x.len(), outer * a * inner);
    let len = range.len();
    let mut out = vec![0.0; outer * len * inner];
    for o in 0..outer {
        for i in 0..inner {
            let at = |c: usize| x[(o * a + c) * inner + i] as f64;
            let m = range.clone().map(at).fold(f64::NEG_INFINITY, f64::max);
            let s: f64 = range.clone().map(|c| (at(c) - m).exp()).sum();
            for (k, c) in range.clone().enumerate() {
                out[(o * len + k) * inner + i] = ((at(c) - m).exp() / s) as f32;
            }
        }
    }
    out
}
