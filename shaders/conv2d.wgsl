// conv2d operands for the matmul cores: NCHW convolution as an implicit GEMM, per group g:
// out[co, oy, ox] = sum over (ky, kx, ci) of w[co, ky, kx, ci] * x[g*cg + ci, oy*sh - ph + ky*dh, ox*sw - pw + kx*dw]
// (zeros outside the image), then the fused epilogue with channel co.
// GEMM view: rows m = output channel within the group (mg = cout / groups), columns n = oy*wo + ox,
// k = (ky*kw + kx)*cg + ci. The weight is stored [cout, kh, kw, cg] (permuted from PyTorch's
// [cout, cg, kh, kw] at load) so A rows are contiguous; B is gathered from the image on the fly.
// Single image (batch 1): x at x_off as [cin, h, w], out at out_off as [cout, ho, wo].

struct Params {
    cin: u32, h: u32, w: u32, cout: u32,
    ho: u32, wo: u32, kh: u32, kw: u32,
    sh: u32, sw: u32, ph: u32, pw: u32,
    dh: u32, dw: u32, groups: u32, x_off: u32,
    out_off: u32, res_off: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> wt: array<f32>;
@group(0) @binding(2) var<storage, read> x: array<f32>;

fn mm_dims() -> vec4<u32> {
    return vec4<u32>(p.cout / p.groups, p.ho * p.wo, (p.cin / p.groups) * p.kh * p.kw, p.groups);
}

fn load_a(g: u32, m: u32, k: u32) -> f32 {
    let d = mm_dims();
    if (m >= d.x || k >= d.z) {
        return 0.0;
    }
    return wt[(g * d.x + m) * d.z + k];
}

fn load_b4(g: u32, k: u32, n: u32) -> vec4<f32> {
    let cg = p.cin / p.groups;
    var v = vec4<f32>(0.0);
    if (k >= cg * p.kh * p.kw) {
        return v;
    }
    let tap = k / cg;
    let ci = k - tap * cg;
    let ky = tap / p.kw;
    let kx = tap - ky * p.kw;
    let plane = p.x_off + (g * cg + ci) * p.h * p.w;
    var oy = n / p.wo;
    var ox = n - oy * p.wo;
    let iy0 = i32(ky * p.dh) - i32(p.ph);
    let ix0 = i32(kx * p.dw) - i32(p.pw);
    for (var c = 0u; c < 4u; c++) {
        if (oy >= p.ho) {
            break;
        }
        let iy = i32(oy * p.sh) + iy0;
        let ix = i32(ox * p.sw) + ix0;
        if (iy >= 0 && iy < i32(p.h) && ix >= 0 && ix < i32(p.w)) {
            v[c] = x[plane + u32(iy) * p.w + u32(ix)];
        }
        ox += 1u;
        if (ox == p.wo) {
            ox = 0u;
            oy += 1u;
        }
    }
    return v;
}

fn store(g: u32, m: u32, n: u32, v: f32) {
    let co = g * (p.cout / p.groups) + m;
    epilogue_store(co * p.ho * p.wo + n, co, v);
}
