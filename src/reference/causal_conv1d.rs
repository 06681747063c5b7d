//! CPU twin of `shaders/causal_conv1d.wgsl`: the direct causal depthwise convolution, in f64.

use super::elementwise::activate;
use crate::types::act::Act;

/// `out [l, d]`: `out[t,c] = act(bias[c] + sum_{j<k} w[c*k + j] * x[t-k+1+j, c])`, zero input before t = 0.
/// `x` is `[l, d]` channels-last, `w` PyTorch's `[d, 1, k]`.
pub fn causal_conv1d(x: &[f32], w: &[f32], bias: &[f32], l: usize, d: usize, k: usize, act: Act) -> Vec<f32> {
    let mut out = vec![0.0f32; l * d];
    for t in 0..l {
        for c in 0..d {
            let mut acc = bias[c] as f64;
            for j in 0..k {
                // Input time t - (k - 1) + j; skip the ones before the start.
                if t + j + 1 >= k {
                    let s = t + j + 1 - k;
                    acc += w[c * k + j] as f64 * x[s * d + c] as f64;
                }
            }
            out[t * d + c] = activate(acc as f32, act);
        }
    }
    out
}
