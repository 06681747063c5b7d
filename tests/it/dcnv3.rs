//! dcnv3.wgsl against reference::dcnv3 (the PyTorch formulation: padded input, grid_sample with
//! align_corners=False): random offsets that push samples fully and partially outside the map,
//! offsets landing exactly on pixel centres, half pixels and the borders, G in {1,2,4,16},
//! Cg in {1,3,5,16}, K in {1,3,5}, 1x1 / 1xN / Nx1 maps, stride/dilation/pad/offset_scale, the
//! packed offset+mask layout, views, the mask softmax chain, grids past 65535 workgroups, bad input.
use crate::common;

use bevdilation::ops::dcnv3::{dcnv3, dcnv3_packed, Dcnv3};
use bevdilation::reference::dcnv3::random_inputs;
use bevdilation::reference::{dcnv3 as reference, Rng, Tol};
use bevdilation::{DType, Gpu, Tensor};
use common::{assert_close, gpu};

/// Random offsets. The GPU forms the sample position in f32 (x0 + (i*dil + off)*s: two roundings of a
/// value below 64 in these tests, <= 2 * 2^-19 = 3.8e-6 px) where the reference is exact in f64; with
/// v in [-1, 1) the bilinear slope is at most 2 per pixel, so each point may differ by ~7.6e-6 times its
/// mask weight, and the weights of a group sum to 1 (softmax). Add ~30 f32 roundings of the corner
/// weights and the sum (< 1e-6). Measured worst: 5.7e-6 (40x40 maps, offsets up to 3 px).
const TOL: Tol = Tol { abs: 1e-5, rel: 1e-5 };
/// Positions on a 1/4-pixel lattice are exact in f32 and so are the corner weights; only the
/// products and the sum over K*K points round (each < 2^-24 relative of values <= 1).
const EXACT_POS: Tol = Tol { abs: 1e-6, rel: 1e-6 };

fn same_pad(groups: usize, k: usize) -> Dcnv3 {
    Dcnv3 { kernel: k, pad: k / 2, ..Dcnv3::model(groups) }
}

struct Case {
    v: Tensor,
    offset: Tensor,
    mask: Tensor,
    out: Tensor,
}

/// Uploads the inputs; `v` sits inside a larger buffer between guard values (more than a row plus a
/// pixel on each side, so a read one row or pixel outside the map finds a guard and not the
/// robust-access zero that an out-of-buffer read gives).
fn upload(gpu: &Gpu, cfg: &Dcnv3, [h, w, c]: [usize; 3], v: &[f32], offset: &[f32], mask: &[f32]) -> Case {
    let (ho, wo) = cfg.out_size(h, w).unwrap();
    let gp = cfg.groups * cfg.points();
    let guard = ((w + 1) * c).div_ceil(4) * 4;
    let padded = [vec![1e3; guard], v.to_vec(), vec![1e3; guard]].concat();
    Case {
        v: gpu.upload(&padded, &[padded.len()]).unwrap().view(guard, &[h, w, c]).unwrap(),
        offset: gpu.upload(offset, &[ho, wo, 2 * gp]).unwrap(),
        mask: gpu.upload(mask, &[ho, wo, gp]).unwrap(),
        out: gpu.zeros(&[ho, wo, c], DType::F32).unwrap(),
    }
}

/// Runs the GPU op and the reference on the same inputs and compares them.
fn check(cfg: &Dcnv3, shape: [usize; 3], v: &[f32], offset: &[f32], mask: &[f32], tol: Tol, what: &str) {
    let gpu = gpu();
    let t = upload(gpu, cfg, shape, v, offset, mask);
    let k = dcnv3(gpu, cfg, &t.v, &t.offset, &t.mask, &t.out).unwrap();
    gpu.run(&[&k]).unwrap();
    let want = reference::dcnv3(cfg, v, shape, offset, mask);
    assert_close(gpu, &t.out, &want, tol, &format!("{what} ({})", k.label));
}

#[test]
fn random_offsets_over_groups_channels_kernels_and_map_shapes() {
    let mut seed = 100;
    for k in [1, 3, 5] {
        for g in [1, 2, 4, 16] {
            for cg in [1, 3, 5, 16] {
                for (h, w) in [(1, 1), (1, 7), (6, 1), (6, 5)] {
                    let cfg = same_pad(g, k);
                    let c = g * cg;
                    // Offsets up to 1.5 map sizes: many samples land partly or wholly outside.
                    let spread = 1.5 * h.max(w) as f32 + 1.0;
                    seed += 1;
                    let [v, offset, mask] = random_inputs(&cfg, h, w, c, spread, seed);
                    check(&cfg, [h, w, c], &v, &offset, &mask, TOL, &format!("K{k} G{g} Cg{cg} {h}x{w}"));
                }
            }
        }
    }
}

#[test]
fn model_layer_with_realistic_offsets() {
    // The tiny model's layer (C 32, G 4) and the nuScenes one (C 256, G 16) on maps not a multiple of
    // the workgroup; offsets within +-2.6 px as in the golden case.
    for (g, c, h, w) in [(4, 32, 13, 11), (16, 256, 9, 7)] {
        let cfg = Dcnv3::model(g);
        let [v, offset, mask] = random_inputs(&cfg, h, w, c, 2.6, 7 + g as u64);
        check(&cfg, [h, w, c], &v, &offset, &mask, TOL, &format!("G{g} C{c} {h}x{w}"));
    }
}

/// Offsets that put sample `p` of every pixel at a position drawn from `targets` (in un-padded pixels),
/// for the 'same'-padded configuration (x = wo + i - K/2 + off_x).
fn offsets_to(cfg: &Dcnv3, ho: usize, wo: usize, xs: &[f32], ys: &[f32], rng: &mut Rng) -> Vec<f32> {
    let (k, half) = (cfg.kernel, cfg.kernel as i64 / 2);
    let mut off = Vec::new();
    for y in 0..ho {
        for x in 0..wo {
            for _g in 0..cfg.groups {
                for i in 0..k {
                    for j in 0..k {
                        let tx = xs[rng.below(xs.len() as u64) as usize];
                        let ty = ys[rng.below(ys.len() as u64) as usize];
                        off.push(tx - (x as i64 + i as i64 - half) as f32);
                        off.push(ty - (y as i64 + j as i64 - half) as f32);
                    }
                }
            }
        }
    }
    off
}

#[test]
fn samples_exactly_on_centres_half_pixels_and_borders() {
    let mut rng = Rng::new(5);
    for (g, cg, k, h, w) in [(2, 3, 3, 5, 6), (4, 16, 3, 4, 5), (1, 5, 5, 1, 6), (16, 1, 3, 6, 1), (2, 16, 1, 3, 3)] {
        let cfg = same_pad(g, k);
        let c = g * cg;
        let border = |n: usize| {
            let n = n as f32;
            // Outside by a full pixel or more, the edge cases of the CUDA bounds test (-1 and n exactly),
            // partially outside, exact centres (0, n-1), half pixels, quarter pixels.
            vec![-2.0, -1.25, -1.0, -0.75, -0.5, 0.0, 0.25, 0.5, 1.0, n - 1.5, n - 1.0, n - 0.5, n - 0.25, n, n + 0.5]
        };
        let [v, _, mask] = random_inputs(&cfg, h, w, c, 0.0, rng.next_u64());
        let offset = offsets_to(&cfg, h, w, &border(w), &border(h), &mut rng);
        check(&cfg, [h, w, c], &v, &offset, &mask, EXACT_POS, &format!("G{g} Cg{cg} K{k} {h}x{w}"));
    }
}

#[test]
fn one_hot_masks_pick_exact_shifted_pixels() {
    // Independent of the reference: with a one-hot mask at point p = i*K + j and integer offsets (dx, dy),
    // out[y, x] must be v[y + j - 1 + dy, x + i - 1 + dx] exactly, or 0 outside the map. This pins the
    // x-major point order and the (x, y) interleaving of the offsets.
    let gpu = gpu();
    let (h, w, g, cg) = (5, 7, 2, 3);
    let c = g * cg;
    let cfg = Dcnv3::model(g);
    let mut rng = Rng::new(9);
    let v = rng.vec(h * w * c, -1.0, 1.0);
    for (pt, dx, dy) in [(4, 0, 0), (7, 0, 0), (5, 0, 0), (0, 2, -1), (8, -3, 1), (3, 1, 0)] {
        let (i, j) = (pt / 3, pt % 3);
        let mut offset = vec![0.0f32; h * w * g * 18];
        let mut mask = vec![0.0f32; h * w * g * 9];
        for px in 0..h * w {
            for gi in 0..g {
                // Group 0 gets (dx, dy); group 1 gets (dy, dx) so that a swap of x and y cannot pass.
                let (ox, oy) = if gi == 0 { (dx, dy) } else { (dy, dx) };
                let o = (px * g + gi) * 9 + pt;
                offset[2 * o] = ox as f32;
                offset[2 * o + 1] = oy as f32;
                mask[o] = 1.0;
            }
        }
        let t = upload(gpu, &cfg, [h, w, c], &v, &offset, &mask);
        gpu.run(&[&dcnv3(gpu, &cfg, &t.v, &t.offset, &t.mask, &t.out).unwrap()]).unwrap();
        let mut want = vec![0.0f32; h * w * c];
        for y in 0..h as i64 {
            for x in 0..w as i64 {
                for gi in 0..g {
                    let (ox, oy) = if gi == 0 { (dx, dy) } else { (dy, dx) };
                    let (sx, sy) = (x + i as i64 - 1 + ox, y + j as i64 - 1 + oy);
                    if (0..w as i64).contains(&sx) && (0..h as i64).contains(&sy) {
                        for ch in gi * cg..(gi + 1) * cg {
                            want[((y * w as i64 + x) as usize) * c + ch] = v[((sy * w as i64 + sx) as usize) * c + ch];
                        }
                    }
                }
            }
        }
        let exact = Tol { abs: 0.0, rel: 0.0 };
        assert_close(gpu, &t.out, &want, exact, &format!("point {pt} offset ({dx}, {dy})"));
    }
}

#[test]
fn mask_logits_through_softmax() {
    // The chain of the original: mask logits -> softmax per group -> core. Once with the reference
    // softmax feeding the normalised-mask kernel, once with the kernel's own softmax (softmax_mask).
    let gpu = gpu();
    for (g, cg, k, h, w) in [(4, 16, 3, 7, 9), (2, 5, 5, 4, 3), (16, 1, 3, 1, 6)] {
        let cfg = same_pad(g, k);
        let c = g * cg;
        let mut rng = Rng::new(40 + g as u64);
        let v = rng.vec(h * w * c, -1.0, 1.0);
        let offset = rng.vec(h * w * g * k * k * 2, -2.5, 2.5);
        let logits = rng.vec(h * w * g * k * k, -6.0, 6.0);
        let fused = Dcnv3 { softmax_mask: true, ..cfg };
        let want = reference::dcnv3(&fused, &v, [h, w, c], &offset, &logits);
        let normalised = reference::softmax_groups(&logits, k * k);
        assert_eq!(want, reference::dcnv3(&cfg, &v, [h, w, c], &offset, &normalised), "reference chain");

        let t = upload(gpu, &cfg, [h, w, c], &v, &offset, &normalised);
        gpu.run(&[&dcnv3(gpu, &cfg, &t.v, &t.offset, &t.mask, &t.out).unwrap()]).unwrap();
        assert_close(gpu, &t.out, &want, TOL, &format!("reference softmax, G{g} Cg{cg} K{k}"));

        let t = upload(gpu, &fused, [h, w, c], &v, &offset, &logits);
        gpu.run(&[&dcnv3(gpu, &fused, &t.v, &t.offset, &t.mask, &t.out).unwrap()]).unwrap();
        // f32 exp and division in the kernel: a few ulp more per weight, within TOL.
        assert_close(gpu, &t.out, &want, TOL, &format!("in-kernel softmax, G{g} Cg{cg} K{k}"));
    }
}

#[test]
fn stride_dilation_pad_and_offset_scale() {
    let base = Dcnv3::model(2);
    let cases = [
        Dcnv3 { stride: 2, pad: 2, dilation: 2, offset_scale: 0.5, ..base },
        Dcnv3 { kernel: 5, pad: 0, offset_scale: 2.0, ..base },
        Dcnv3 { stride: 3, pad: 0, ..base },
        Dcnv3 { kernel: 3, pad: 3, dilation: 3, offset_scale: 1.5, ..base },
        Dcnv3 { kernel: 1, stride: 2, pad: 1, ..base },
    ];
    for (n, cfg) in cases.iter().enumerate() {
        for (h, w, cg) in [(9, 8, 3), (7, 11, 4)] {
            let c = cfg.groups * cg;
            let [v, offset, mask] = random_inputs(cfg, h, w, c, 3.0, 60 + n as u64);
            check(cfg, [h, w, c], &v, &offset, &mask, TOL, &format!("{cfg:?} {h}x{w} Cg{cg}"));
        }
    }
}

#[test]
fn threads_per_group_and_both_element_paths() {
    // Chunks of a group over several threads with a ragged last chunk, scalar and vec4 elements.
    let gpu = gpu();
    let (h, w) = (5, 6);
    for (g, cg) in [(2, 20), (3, 16), (2, 7)] {
        let c = g * cg;
        let base = Dcnv3::model(g);
        let [v, offset, mask] = random_inputs(&base, h, w, c, 2.0, 70 + cg as u64);
        let want = reference::dcnv3(&base, &v, [h, w, c], &offset, &mask);
        for ept in [None, Some(1), Some(2), Some(3), Some(4)] {
            let cfg = Dcnv3 { elems_per_thread: ept, ..base };
            let t = upload(gpu, &cfg, [h, w, c], &v, &offset, &mask);
            let k = dcnv3(gpu, &cfg, &t.v, &t.offset, &t.mask, &t.out).unwrap();
            gpu.run(&[&k]).unwrap();
            assert_close(gpu, &t.out, &want, TOL, &format!("G{g} Cg{cg} {ept:?} ({})", k.label));
        }
    }
}

#[test]
fn packed_offset_mask_and_views() {
    let gpu = gpu();
    let (h, w, g, cg) = (6, 7, 4, 16);
    let c = g * cg;
    let cfg = Dcnv3::model(g);
    let gp = g * 9;
    let [v, offset, mask] = random_inputs(&cfg, h, w, c, 2.0, 80);
    let want = reference::dcnv3(&cfg, &v, [h, w, c], &offset, &mask);

    // One Linear's output with the offset and mask columns side by side.
    let mut packed = Vec::new();
    for px in 0..h * w {
        packed.extend_from_slice(&offset[px * 2 * gp..(px + 1) * 2 * gp]);
        packed.extend_from_slice(&mask[px * gp..(px + 1) * gp]);
    }
    let vt = gpu.upload(&v, &[h, w, c]).unwrap();
    let pt = gpu.upload(&packed, &[h, w, 3 * gp]).unwrap();
    let out = gpu.zeros(&[h, w, c], DType::F32).unwrap();
    gpu.run(&[&dcnv3_packed(gpu, &cfg, &vt, &pt, &out).unwrap()]).unwrap();
    assert_close(gpu, &out, &want, TOL, "packed");

    // Every tensor a window of a bigger buffer; lead 4 keeps the vec4 path, lead 1 forces the scalar one.
    for lead in [4, 1] {
        let pad = |x: &[f32]| [vec![9.0; lead], x.to_vec(), vec![9.0; 3]].concat();
        let view = |t: Tensor, shape: &[usize]| t.view(lead, shape).unwrap();
        let vt = view(gpu.upload(&pad(&v), &[v.len() + lead + 3]).unwrap(), &[h, w, c]);
        let ot = view(gpu.upload(&pad(&offset), &[offset.len() + lead + 3]).unwrap(), &[h, w, 2 * gp]);
        let mt = view(gpu.upload(&pad(&mask), &[mask.len() + lead + 3]).unwrap(), &[h, w, gp]);
        let big = gpu.upload(&vec![7.0f32; want.len() + lead + 3], &[want.len() + lead + 3]).unwrap();
        let k = dcnv3(gpu, &cfg, &vt, &ot, &mt, &view(big.clone(), &[h, w, c])).unwrap();
        assert!(k.label.contains(if lead == 4 { "x4" } else { "x1" }), "{}", k.label);
        gpu.run(&[&k]).unwrap();
        let all = [vec![7.0; lead], want.clone(), vec![7.0; 3]].concat();
        assert_close(gpu, &big, &all, TOL, &format!("views at {lead}"));
    }
}

#[test]
fn grid_beyond_65535_workgroups() {
    // 1x1 kernel, 16 groups of one channel on 513x512: 4.2M threads = 65664 workgroups of 64.
    let gpu = gpu();
    let (h, w, g) = (513, 512, 16);
    let cfg = Dcnv3 { kernel: 1, pad: 0, ..Dcnv3::model(g) };
    let [v, offset, mask] = random_inputs(&cfg, h, w, g, 1.5, 90);
    let t = upload(gpu, &cfg, [h, w, g], &v, &offset, &mask);
    let k = dcnv3(gpu, &cfg, &t.v, &t.offset, &t.mask, &t.out).unwrap();
    assert!(matches!(k.grid(), bevdilation::gpu::Grid::Direct([_, y, _]) if *y > 1), "{:?}", k.grid());
    gpu.run(&[&k]).unwrap();
    // Positions up to 513 px: f32 rounding of up to 2 * 2^-15 px at slope <= 2.
    let tol = Tol { abs: 2e-4, rel: 1e-5 };
    assert_close(gpu, &t.out, &reference::dcnv3(&cfg, &v, [h, w, g], &offset, &mask), tol, "split grid");
}

#[test]
fn bad_shapes_are_errors() {
    let gpu = gpu();
    let cfg = Dcnv3::model(4);
    let z = |s: &[usize]| gpu.zeros(s, DType::F32).unwrap();
    let (v, off, mask, out) = (z(&[5, 6, 32]), z(&[5, 6, 72]), z(&[5, 6, 36]), z(&[5, 6, 32]));
    assert!(dcnv3(gpu, &cfg, &v, &off, &mask, &out).is_ok());
    let err = |r: bevdilation::Result<bevdilation::Kernel>| r.unwrap_err().to_string();
    assert!(err(dcnv3(gpu, &cfg, &v, &z(&[5, 6, 36]), &mask, &out)).contains("offset"));
    assert!(err(dcnv3(gpu, &cfg, &v, &off, &z(&[5, 6, 72]), &out)).contains("mask"));
    assert!(err(dcnv3(gpu, &cfg, &v, &off, &mask, &z(&[6, 5, 32]))).contains("out"));
    assert!(err(dcnv3(gpu, &cfg, &z(&[30, 32]), &off, &mask, &out)).contains("[H, W, C]"));
    assert!(err(dcnv3(gpu, &Dcnv3::model(3), &v, &off, &mask, &out)).contains("groups"));
    assert!(err(dcnv3_packed(gpu, &cfg, &v, &off, &out)).contains("offset_mask"));
    // A 5x5 kernel without padding does not fit a 3x3 map.
    let k5 = Dcnv3 { kernel: 5, pad: 0, ..cfg };
    assert!(err(dcnv3(gpu, &k5, &z(&[3, 3, 32]), &off, &mask, &out)).contains("does not fit"));
    for bad in [Dcnv3 { stride: 0, ..cfg }, Dcnv3 { groups: 0, ..cfg }, Dcnv3 { elems_per_thread: Some(5), ..cfg }] {
        assert!(dcnv3(gpu, &bad, &v, &off, &mask, &out).is_err(), "{bad:?}");
    }
    assert!(dcnv3(gpu, &Dcnv3 { offset_scale: f32::NAN, ..cfg }, &v, &off, &mask, &out).is_err());
    // Empty input: an error, not an empty dispatch.
    let e = err(dcnv3(gpu, &cfg, &z(&[0, 6, 32]), &z(&[0, 6, 72]), &z(&[0, 6, 36]), &z(&[0, 6, 32])));
    assert!(e.contains("empty") || e.contains("fit"), "{e}");
    let ints = gpu.zeros(&[5, 6, 36], DType::U32).unwrap();
    assert!(err(dcnv3(gpu, &cfg, &v, &off, &ints, &out)).contains("f32"));
    // In-place (out aliasing v) is rejected.
    assert!(err(dcnv3(gpu, &cfg, &v, &off, &mask, &v)).contains("shares"));
}

#[test]
fn self_check_passes() {
    let check = bevdilation::checks::dcnv3::self_check(gpu()).unwrap();
    assert!(check.passed, "{check:?}");
}
