//! CPU twin of `shaders/layer_norm.wgsl` (f64 statistics, two passes).

use super::elementwise::activate;
use crate::types::act::Act;

/// `act((x - mean) / sqrt(var + eps) * w + b)` per row of `c` values, the variance biased.
pub fn layer_norm(x: &[f32], c: usize, w: &[f32], b: &[f32], eps: f32, act: Act) -> Vec<f32> {
    assert!(x.len().is_multiple_of(c) && w.len() == c && b.len() == c);
    let mut out = Vec::with_capacity(x.len());
    for row in x.chunks(c) {
        let mean = row.iter().map(|&v| v as f64).sum::<f64>() / c as f64;
        let var = row.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / c as f64;
        let rstd = 1.0 / (var + eps as f64).sqrt();
        for (j, &v) in row.iter().enumerate() {
            let y = (v as f64 - mean) * rstd * w[j] as f64 + b[j] as f64;
            out.push(activate(y as f32, act));
        }
    }
    out
}
