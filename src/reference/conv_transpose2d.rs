//! CPU twin of ConvTranspose2d with kernel = stride, no padding: each input pixel scatters an s x s block.

/// `x [cin, h, w]`, `weight [cin, cout, s, s]` (PyTorch) -> `[cout, h*s, w*s]`.
#[allow(clippy::too_many_arguments)]
pub fn conv_transpose2d(
    x: &[f32],
    cin: usize,
    h: usize,
    w: usize,
    weight: &[f32],
    cout: usize,
    s: usize,
    bias: Option<&[f32]>,
) -> Vec<f32> {
    let (ho, wo) = (h * s, w * s);
    let mut out = vec![0.0; cout * ho * wo];
    for co in 0..cout {
        for oy in 0..ho {
            for ox in 0..wo {
                let (iy, ky, ix, kx) = (oy / s, oy % s, ox / s, ox % s);
                let mut acc = bias.map_or(0.0, |b| b[co] as f64);
                for ci in 0..cin {
                    acc += x[(ci * h + iy) * w + ix] as f64 * weight[((ci * cout + co) * s + ky) * s + kx] as f64;
                }
                out[(co * ho + oy) * wo + ox] = acc as f32;
            }
        }
    }
    out
}
