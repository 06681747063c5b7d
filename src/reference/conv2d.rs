//! CPU twin of conv2d: direct loops over PyTorch's layouts, f64 accumulation.

use crate::types::conv2d::Conv2dDesc;

/// `conv(x [cin, h, w]) + bias` with `weight [cout, cin/groups, kh, kw]`; returns `[cout, ho, wo]`.
pub fn conv2d(d: &Conv2dDesc, x: &[f32], h: usize, w: usize, weight: &[f32], bias: Option<&[f32]>) -> Vec<f32> {
    let (ho, wo) = d.out_size(h, w).expect("valid geometry");
    let [kh, kw] = d.kernel;
    let cg = d.cin / d.groups;
    let mg = d.cout / d.groups;
    let mut out = vec![0.0; d.cout * ho * wo];
    for co in 0..d.cout {
        let g = co / mg;
        for oy in 0..ho {
            for ox in 0..wo {
                let mut s = bias.map_or(0.0, |b| b[co] as f64);
                for ci in 0..cg {
                    for ky in 0..kh {
                        for kx in 0..kw {
                            let iy = (oy * d.stride[0] + ky * d.dilation[0]) as isize - d.padding[0] as isize;
                            let ix = (ox * d.stride[1] + kx * d.dilation[1]) as isize - d.padding[1] as isize;
                            if iy < 0 || ix < 0 || iy >= h as isize || ix >= w as isize {
                                continue;
                            }
                            let xv = x[((g * cg + ci) * h + iy as usize) * w + ix as usize];
                            s += xv as f64 * weight[((co * cg + ci) * kh + ky) * kw + kx] as f64;
                        }
                    }
                }
                out[(co * ho + oy) * wo + ox] = s as f32;
            }
        }
    }
    out
}
