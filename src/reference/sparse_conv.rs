//! CPU twin of the sparse 3-D convolution (`ops::sparse_conv`): a `HashMap` of the active sites, every
//! (output, tap) pair visited directly, sums in f64. Sites are `[b, z, y, x]` with `b = 0`; weights
//! `[cout, kd, kh, kw, cin]`.

use std::collections::{BTreeSet, HashMap};

use super::Rng;

fn row_of(sites: &[[i32; 4]]) -> HashMap<[i32; 3], usize> {
    sites.iter().enumerate().map(|(i, s)| ([s[1], s[2], s[3]], i)).collect()
}

/// The output grid: `floor((n + 2p - k) / s) + 1` per axis.
pub fn out_shape(shape: [usize; 3], kernel: [usize; 3], stride: [usize; 3], padding: [usize; 3]) -> [usize; 3] {
    [0, 1, 2].map(|a| (shape[a] + 2 * padding[a] - kernel[a]) / stride[a] + 1)
}

/// The active outputs of a strided convolution, ascending by `(z, y, x)`: every `o` inside the output
/// grid with an active input at `o * s - p + k` for some tap `k` (found from each input and tap).
pub fn out_sites(
    sites: &[[i32; 4]],
    shape: [usize; 3],
    kernel: [usize; 3],
    stride: [usize; 3],
    padding: [usize; 3],
) -> Vec<[i32; 4]> {
    let out = out_shape(shape, kernel, stride, padding);
    let mut set = BTreeSet::new();
    for s in sites {
        for kz in 0..kernel[0] as i32 {
            for ky in 0..kernel[1] as i32 {
                for kx in 0..kernel[2] as i32 {
                    let k = [kz, ky, kx];
                    let mut o = [0i32; 3];
                    let mut ok = true;
                    for a in 0..3 {
                        let num = s[a + 1] + padding[a] as i32 - k[a];
                        ok &= num >= 0 && num % stride[a] as i32 == 0 && num / (stride[a] as i32) < out[a] as i32;
                        o[a] = num.div_euclid(stride[a] as i32);
                    }
                    if ok {
                        set.insert(o);
                    }
                }
            }
        }
    }
    set.into_iter().map(|o| [0, o[0], o[1], o[2]]).collect()
}

/// `out[o, co] = bias[co] + sum over taps k and ci of w[co, k, ci] * x[row of o * s - p + k, ci]` for the
/// sites `outs`, as `[outs.len(), cout]` (a submanifold convolution: `outs = ins`, s = 1, p = k / 2).
#[allow(clippy::too_many_arguments)]
pub fn conv(
    ins: &[[i32; 4]],
    x: &[f32],
    cin: usize,
    outs: &[[i32; 4]],
    cout: usize,
    w: &[f32],
    bias: Option<&[f32]>,
    kernel: &[usize; 3],
    stride: &[usize; 3],
    padding: &[usize; 3],
) -> Vec<f32> {
    let rows = row_of(ins);
    let kvol = kernel.iter().product::<usize>();
    let mut out = vec![0.0; outs.len() * cout];
    for (o, site) in outs.iter().enumerate() {
        for co in 0..cout {
            let mut acc = bias.map_or(0.0, |b| b[co] as f64);
            for kz in 0..kernel[0] {
                for ky in 0..kernel[1] {
                    for kx in 0..kernel[2] {
                        let k = [kz, ky, kx];
                        let q: [i32; 3] =
                            [0, 1, 2].map(|a| site[a + 1] * stride[a] as i32 - padding[a] as i32 + k[a] as i32);
                        let Some(&r) = rows.get(&q) else { continue };
                        let t = (kz * kernel[1] + ky) * kernel[2] + kx;
                        for ci in 0..cin {
                            acc += w[(co * kvol + t) * cin + ci] as f64 * x[r * cin + ci] as f64;
                        }
                    }
                }
            }
            out[o * cout + co] = acc as f32;
        }
    }
    out
}

/// An eval-mode BatchNorm: `(weight, bias, running_mean, running_var, eps)`.
pub type BnRef<'a> = (&'a [f32], &'a [f32], &'a [f32], &'a [f32], f32);

/// Eval-mode BatchNorm per channel of `[rows, c]`, then `+ residual` (optional), then ReLU (optional).
pub fn bn_residual_relu(v: &[f32], c: usize, bn: Option<BnRef>, residual: Option<&[f32]>, relu: bool) -> Vec<f32> {
    v.iter()
        .enumerate()
        .map(|(i, &x)| {
            let ch = i % c;
            let mut y = x as f64;
            if let Some((w, b, mean, var, eps)) = bn {
                y = (y - mean[ch] as f64) / (var[ch] as f64 + eps as f64).sqrt() * w[ch] as f64 + b[ch] as f64;
            }
            if let Some(r) = residual {
                y += r[i] as f64;
            }
            if relu {
                y = y.max(0.0);
            }
            y as f32
        })
        .collect()
}

/// `n` distinct random sites of the grid `shape` (batch 0), in random order.
pub fn random_sites(rng: &mut Rng, shape: [usize; 3], n: usize) -> Vec<[i32; 4]> {
    let volume = shape.iter().product::<usize>();
    assert!(n <= volume, "{n} sites do not fit a grid of {volume}");
    let mut seen = std::collections::HashSet::new();
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        let k = rng.below(volume as u64) as usize;
        if seen.insert(k) {
            let (z, y, x) = (k / (shape[1] * shape[2]), (k / shape[2]) % shape[1], k % shape[2]);
            out.push([0, z as i32, y as i32, x as i32]);
        }
    }
    out
}
