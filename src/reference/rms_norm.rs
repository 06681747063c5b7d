//! CPU twin of `shaders/rms_norm.wgsl` (f64 statistics).

/// `x * rsqrt(mean(x^2) + eps) * w` per row of `c` values.
pub fn rms_norm(x: &[f32], c: usize, w: &[f32], eps: f32) -> Vec<f32> {
    assert!(x.len().is_multiple_of(c) && w.len() == c);
    let mut out = Vec::with_capacity(x.len());
    for row in x.chunks(c) {
        let ms = row.iter().map(|&v| (v as f64).powi(2)).sum::<f64>() / c as f64;
        let rstd = 1.0 / (ms + eps as f64).sqrt();
        out.extend(row.iter().zip(w).map(|(&v, &g)| (v as f64 * rstd * g as f64) as f32));
    }
    out
}
