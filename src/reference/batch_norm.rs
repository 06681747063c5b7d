//! CPU twin of eval-mode BatchNorm applied directly (the oracle for `ops::batch_norm`'s folding).

use crate::types::batch_norm::BatchNorm;

/// `(x - mean) / sqrt(var + eps) * weight + bias` on `x` laid out `[C, inner]`, in f64.
pub fn batch_norm(x: &[f32], inner: usize, bn: &BatchNorm) -> Vec<f32> {
    assert_eq!(x.len(), bn.weight.len() * inner);
    x.iter()
        .enumerate()
        .map(|(i, &v)| {
            let c = i / inner;
            let y = (v as f64 - bn.running_mean[c] as f64) / (bn.running_var[c] as f64 + bn.eps as f64).sqrt()
                * bn.weight[c] as f64
                + bn.bias[c] as f64;
            y as f32
        })
        .collect()
}
