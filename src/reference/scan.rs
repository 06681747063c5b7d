//! CPU twin of `shaders/scan.wgsl`'s prefix sum: a plain running sum.

/// The exclusive prefix sum of `x` and its total, both wrapping modulo 2^32 like the shader.
pub fn exclusive_scan(x: &[u32]) -> (Vec<u32>, u32) {
    let mut out = Vec::with_capacity(x.len());
    let mut sum = 0u32;
    for &v in x {
        out.push(sum);
        sum = sum.wrapping_add(v);
    }
    (out, sum)
}
