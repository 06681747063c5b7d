//! CPU twin of `shaders/max_pool2d.wgsl`: PyTorch's max_pool2d (`ceil_mode=False`, no dilation).

/// Max pooling of `planes` `[h, w]` images (row-major); positions in the padding are skipped
/// (they count as -inf). Returns `[planes, H_out, W_out]`.
pub fn max_pool2d(
    x: &[f32],
    [planes, h, w]: [usize; 3],
    [kh, kw]: [usize; 2],
    [sh, sw]: [usize; 2],
    [ph, pw]: [usize; 2],
) -> Vec<f32> {
    assert_eq!(x.len(), planes * h * w);
    let ho = (h + 2 * ph - kh) / sh + 1;
    let wo = (w + 2 * pw - kw) / sw + 1;
    let mut out = Vec::with_capacity(planes * ho * wo);
    for p in 0..planes {
        for oy in 0..ho {
            for ox in 0..wo {
                let mut m = f32::NEG_INFINITY;
                for ky in 0..kh {
                    for kx in 0..kw {
                        let (y, xx) = ((oy * sh + ky) as isize - ph as isize, (ox * sw + kx) as isize - pw as isize);
                        if y >= 0 && (y as usize) < h && xx >= 0 && (xx as usize) < w {
                            m = m.max(x[(p * h + y as usize) * w + xx as usize]);
                        }
                    }
                }
                out.push(m);
            }
        }
    }
    out
}
