//! CPU twin of `shaders/dcnv3.wgsl`, written the way InternImage's `dcnv3_core_pytorch` states the
//! operation (not the CUDA kernel's way): zero-pad the input by `pad`, put each output pixel's
//! reference point at `half + 0.5 + o*stride` and kernel point `i` at `-half + i*dilation` in padded
//! pixel units (`half = dilation*(K-1)/2`), move it by `offset*offset_scale`, and sample with
//! `grid_sample(mode=bilinear, padding_mode=zeros, align_corners=False)`, i.e. at pixel coordinate
//! `location - 0.5` of the padded map, every corner outside it counting 0. f64 throughout.

use crate::types::dcnv3::Dcnv3;
use crate::types::Rng;

/// Softmax over consecutive runs of `n` values (f64, max subtracted), as `F.softmax(mask, -1)` on
/// `[.., G, K*K]`.
pub fn softmax_groups(logits: &[f32], n: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(logits.len());
    for run in logits.chunks(n) {
        let max = run.iter().fold(f64::NEG_INFINITY, |a, &b| a.max(b as f64));
        let e: Vec<f64> = run.iter().map(|&x| (x as f64 - max).exp()).collect();
        let sum: f64 = e.iter().sum();
        out.extend(e.iter().map(|x| (x / sum) as f32));
    }
    out
}

/// `v [h, w, c]`, `offset [ho, wo, G*K*K*2]` ((x, y) per point, points x-major), `mask [ho, wo, G*K*K]`
/// (logits when `cfg.softmax_mask`) → `[ho, wo, c]`.
pub fn dcnv3(cfg: &Dcnv3, v: &[f32], [h, w, c]: [usize; 3], offset: &[f32], mask: &[f32]) -> Vec<f32> {
    let (k, g_n) = (cfg.kernel, cfg.groups);
    let pts = k * k;
    let cg = c / g_n;
    let (hp, wp) = (h + 2 * cfg.pad, w + 2 * cfg.pad);
    let mut padded = vec![0.0f64; hp * wp * c];
    for y in 0..h {
        for x in 0..w {
            for ch in 0..c {
                padded[((y + cfg.pad) * wp + x + cfg.pad) * c + ch] = v[(y * w + x) * c + ch] as f64;
            }
        }
    }
    let (ho, wo) = cfg.out_size(h, w).expect("kernel fits the map");
    let mask = if cfg.softmax_mask { softmax_groups(mask, pts) } else { mask.to_vec() };
    let half = (cfg.dilation * (k - 1) / 2) as f64;
    let scale = cfg.offset_scale as f64;
    // Zero-padded bilinear at padded pixel coordinates (px, py) of channel ch.
    let sample = |px: f64, py: f64, ch: usize| -> f64 {
        let (fx, fy) = (px.floor(), py.floor());
        let (ax, ay) = (px - fx, py - fy);
        let mut val = 0.0;
        for (cy, wy) in [(fy, 1.0 - ay), (fy + 1.0, ay)] {
            for (cx, wx) in [(fx, 1.0 - ax), (fx + 1.0, ax)] {
                if cy >= 0.0 && cx >= 0.0 && cy < hp as f64 && cx < wp as f64 {
                    val += wy * wx * padded[(cy as usize * wp + cx as usize) * c + ch];
                }
            }
        }
        val
    };
    let mut out = vec![0.0f32; ho * wo * c];
    for oy in 0..ho {
        for ox in 0..wo {
            let pix = oy * wo + ox;
            let ref_x = half + 0.5 + (ox * cfg.stride) as f64;
            let ref_y = half + 0.5 + (oy * cfg.stride) as f64;
            for g in 0..g_n {
                for ch in g * cg..(g + 1) * cg {
                    let mut acc = 0.0f64;
                    for i in 0..k {
                        for j in 0..k {
                            let pt = i * k + j;
                            let o = (pix * g_n + g) * pts + pt;
                            let grid_x = -half + (i * cfg.dilation) as f64;
                            let grid_y = -half + (j * cfg.dilation) as f64;
                            let loc_x = ref_x + grid_x * scale + offset[2 * o] as f64 * scale;
                            let loc_y = ref_y + grid_y * scale + offset[2 * o + 1] as f64 * scale;
                            acc += mask[o] as f64 * sample(loc_x - 0.5, loc_y - 0.5, ch);
                        }
                    }
                    out[pix * c + ch] = acc as f32;
                }
            }
        }
    }
    out
}

/// Random inputs for tests, self-check and benches: `v` in [-1, 1), offsets in `[-spread, spread)`,
/// masks softmax-normalised per group from logits in [-2, 2) (like the model's).
pub fn random_inputs(cfg: &Dcnv3, h: usize, w: usize, c: usize, spread: f32, seed: u64) -> [Vec<f32>; 3] {
    let mut rng = Rng::new(seed);
    let (ho, wo) = cfg.out_size(h, w).unwrap_or((0, 0));
    let gp = cfg.groups * cfg.points();
    let v = rng.vec(h * w * c, -1.0, 1.0);
    let offset = rng.vec(ho * wo * gp * 2, -spread, spread);
    let logits = rng.vec(ho * wo * gp, -2.0, 2.0);
    [v, offset, softmax_groups(&logits, cfg.points())]
}
