//! CPU twin of the test-time image warp (docs/model.md §1): OpenCV 4.x `warpAffine` INTER_LINEAR with a
//! constant-0 border on an 8-bit RGB image, output float32. Written pixel by pixel from the formula:
//! the source position of every output pixel is computed in float64 and quantised to 1/32 px, the
//! bilinear weights are OpenCV's float32 table entries `(1 - fy/32)(1 - fx/32)` etc.

/// The inverse of the forward map `m` (destination = `m * (x, y, 1)`) exactly as OpenCV's `warpAffine`
/// computes it in float64: `D = 1/(m00 m11 - m01 m10)`, `A = [m11 D, -m01 D; -m10 D, m00 D]`,
/// `b = -A (m02, m12)`. `None` when the map is singular.
pub fn opencv_inverse(m: &[[f64; 3]; 2]) -> Option<[[f64; 3]; 2]> {
    let det = m[0][0] * m[1][1] - m[0][1] * m[1][0];
    if det == 0.0 || !det.is_finite() {
        return None;
    }
    let d = 1.0 / det;
    let (a11, a12, a21, a22) = (m[1][1] * d, m[0][1] * -d, m[1][0] * -d, m[0][0] * d);
    let b1 = -a11 * m[0][2] - a12 * m[1][2];
    let b2 = -a21 * m[0][2] - a22 * m[1][2];
    Some([[a11, a12, b1], [a21, a22, b2]])
}

/// Warps `src` (`[h, w, 3]` u8, row-major) by the forward map `m` into `[3, out_h, out_w]` f32 (RGB,
/// values 0..255). Panics on a singular map (a test oracle, not an input path).
pub fn warp_affine(src: &[u8], src_hw: [usize; 2], m: &[[f64; 3]; 2], out_hw: [usize; 2]) -> Vec<f32> {
    let [h, w] = src_hw;
    assert_eq!(src.len(), h * w * 3);
    let a = opencv_inverse(m).expect("singular warp");
    let [oh, ow] = out_hw;
    let mut out = vec![0.0f32; 3 * oh * ow];
    let fixed = |v: f64| (v * 1024.0).round_ties_even() as i64;
    for y in 0..oh {
        for x in 0..ow {
            // Source position in 1/32 px: (rint(row term) + rint(column term) + 16) / 32, rounded down.
            let qx = (fixed(a[0][1] * y as f64 + a[0][2]) + fixed(a[0][0] * x as f64) + 16).div_euclid(32);
            let qy = (fixed(a[1][1] * y as f64 + a[1][2]) + fixed(a[1][0] * x as f64) + 16).div_euclid(32);
            let (x0, y0) = (qx.div_euclid(32), qy.div_euclid(32));
            let (fx, fy) = (qx.rem_euclid(32) as f32 / 32.0, qy.rem_euclid(32) as f32 / 32.0);
            let weights = [(1.0 - fy) * (1.0 - fx), (1.0 - fy) * fx, fy * (1.0 - fx), fy * fx];
            let corners = [(y0, x0), (y0, x0 + 1), (y0 + 1, x0), (y0 + 1, x0 + 1)];
            for c in 0..3 {
                let mut v = 0.0f32;
                for (&(yy, xx), &wt) in corners.iter().zip(&weights) {
                    let inside = yy >= 0 && xx >= 0 && (yy as usize) < h && (xx as usize) < w;
                    let s = if inside { src[(yy as usize * w + xx as usize) * 3 + c] as f32 } else { 0.0 };
                    v += s * wt;
                }
                out[(c * oh + y) * ow + x] = v;
            }
        }
    }
    out
}

/// The network input's channel `c` from a warped RGB image: `(rgb[2 - c] - mean[c]) * (1/std[c])`
/// (docs/model.md §1's reversed channels, mean/std in the listed order, float32 reciprocal).
pub fn normalize(rgb: &[f32], hw: [usize; 2], mean: [f32; 3], std: [f32; 3]) -> Vec<f32> {
    let plane = hw[0] * hw[1];
    let mut out = vec![0.0f32; 3 * plane];
    for c in 0..3 {
        let recip = 1.0f32 / std[c];
        for i in 0..plane {
            out[c * plane + i] = (rgb[(2 - c) * plane + i] - mean[c]) * recip;
        }
    }
    out
}
