// conv2d operands for the matmul cores: NCHW convolution as an implicit GEMM, per group g:
// out[co, oy, ox] = sum over (ky, kx, ci) of w[co, ky, kx, ci] * x[g*cg + ci, oy*sh - ph + ky*dh, ox*sw - pw + kx*dw]
// (zeros outside the image), then the fused epilogue with channel co.
// GEMM view: rows m = output channel within the group (mg = cout / groups), columns n = oy*wo + ox,
// k = (ky*kw + kx)*cg + ci. The weight is stored [cout, kh*kw*cg padded to a multiple of 4] (permuted
// from PyTorch's [cout, cg, kh, kw] at load) so A rows are contiguous vec4s; B is gathered from the image.
// Single image (batch 1): x at x_off as [cin, h, w], out at out_off as [cout, ho, wo].
// The weight is f32 words, or packed halves when WT_F16 (packed_weights.wgsl); indices count elements.

struct Params {
    cin: u32, h: u32, w: u32, cout: u32,
    ho: u32, wo: u32, kh: u32, kw: u32,
    sh: u32, sw: u32, ph: u32, pw: u32,
    dh: u32, dw: u32, groups: u32, x_off: u32,
    out_off: u32, res_off: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> wt: array<vec4<u32>>;
@group(0) @binding(2) var<storage, read> x: array<f32>;

fn mm_dims() -> vec4<u32> {
    return vec4<u32>(div_small(p.cout, p.groups), p.ho * p.wo, div_small(p.cin, p.groups) * p.kh * p.kw, p.groups);
}

// Weight rows are padded with zeros to a multiple of 4 (kp) so they can be read as vec4s. When WT_ROW3,
// the weight is in conv2d_row3.wgsl's layout instead ([cout, kh, cgp, 4]: tap kx in lane kx of a vec4, cg
// padded to cgp = a multiple of 8) and is read one value at a time (A_VEC4 off).
override WT_ROW3: bool = false;
override WT_F16: bool = false;

// Weight element i (clamped into the binding: callers mask what lies outside).
fn wt_at(i: u32) -> f32 {
    let v = min(packed_vec(i, WT_F16), arrayLength(&wt) - 1u);
    return packed_value(wt[v][packed_lane(i, WT_F16)], i, WT_F16);
}

fn load_a(g: u32, m: u32, k: u32) -> f32 {
    let d = mm_dims();
    if (WT_ROW3) {
        let cg = div_small(p.cin, p.groups);
        let t = div_small(k, cg);
        let ci = k - t * cg;
        let ky = div_small(t, p.kw);
        let kx = t - ky * p.kw;
        let cgp = (cg + 7u) & ~7u;
        let j = (((g * d.x + m) * p.kh + ky) * cgp + ci) * 4u + kx;
        return select(0.0, wt_at(j), m < d.x && k < d.z);
    }
    let kp = (d.z + 3u) & ~3u;
    let i = (g * d.x + m) * kp + k;
    return select(0.0, wt_at(i), m < d.x && k < kp);
}

fn load_a4(g: u32, m: u32, k: u32) -> vec4<f32> {
    let d = mm_dims();
    let kp = (d.z + 3u) & ~3u;
    let i = (g * d.x + m) * kp + k;
    let v = packed_value4(wt[min(packed_vec(i, WT_F16), arrayLength(&wt) - 1u)], i, WT_F16);
    return select(vec4<f32>(0.0), v, m < d.x && k < kp);
}

// Input value for output pixel n at tap (ky, kx) of input plane `plane`; 0 in the padding or past the end.
// Branch-free (the index is clamped and the value selected): a data-dependent return in the operand loads
// costs llvmpipe's subgroup core orders of magnitude (CHANGELOG.md, "Dense kernels").
fn tap(plane: u32, n: u32, iy0: i32, ix0: i32) -> f32 {
    let oy = div_small(n, p.wo);
    let ox = n - oy * p.wo;
    let iy = i32(oy * p.sh) + iy0;
    let ix = i32(ox * p.sw) + ix0;
    let inside = n < p.ho * p.wo && iy >= 0 && iy < i32(p.h) && ix >= 0 && ix < i32(p.w);
    let i = plane + u32(clamp(iy, 0, i32(p.h) - 1)) * p.w + u32(clamp(ix, 0, i32(p.w) - 1));
    return select(0.0, x[min(i, arrayLength(&x) - 1u)], inside);
}

fn load_b4(g: u32, k: u32, n: u32) -> vec4<f32> {
    let cg = div_small(p.cin, p.groups);
    let kk = cg * p.kh * p.kw;
    let kc = min(k, kk - 1u);
    let t = div_small(kc, cg);
    let ci = kc - t * cg;
    let ky = div_small(t, p.kw);
    let kx = t - ky * p.kw;
    let plane = p.x_off + (g * cg + ci) * p.h * p.w;
    let iy0 = i32(ky * p.dh) - i32(p.ph);
    let ix0 = i32(kx * p.dw) - i32(p.pw);
    let v = vec4<f32>(tap(plane, n, iy0, ix0), tap(plane, n + 1u, iy0, ix0), tap(plane, n + 2u, iy0, ix0),
                      tap(plane, n + 3u, iy0, ix0));
    return select(vec4<f32>(0.0), v, k < kk);
}

fn store(g: u32, m: u32, n: u32, v: f32) {
    let co = g * div_small(p.cout, p.groups) + m;
    epilogue_store(co * p.ho * p.wo + n, co, v);
}
