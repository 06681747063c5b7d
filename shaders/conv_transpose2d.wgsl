// ConvTranspose2d with kernel = stride = s and no padding (the BEV decoders' upsampling), NCHW, batch 1,
// as a GEMM on the matmul cores: every input pixel scatters an s x s block,
// out[co, iy*s + ky, ix*s + kx] = sum over ci of w[ci, co, ky, kx] * x[ci, iy, ix], then the epilogue (channel co).
// GEMM view: rows m = (co, ky, kx) (M = cout*s*s), columns n = iy*w + ix, k = ci. The weight is stored
// [cout*s*s, cin padded to a multiple of 4] (transposed from PyTorch's [cin, cout, s, s] at load); x at x_off as [cin, h, w];
// out at out_off as [cout, h*s, w*s]. The weight is f32 words, or packed halves when WT_F16 (packed_weights.wgsl).

struct Params {
    cin: u32, h: u32, w: u32, cout: u32,
    s: u32, x_off: u32, out_off: u32, res_off: u32,
}

override B_VEC4: bool = false;

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> wt: array<vec4<u32>>;
@group(0) @binding(2) var<storage, read> x: array<vec4<f32>>;

fn mm_dims() -> vec4<u32> {
    return vec4<u32>(p.cout * p.s * p.s, p.h * p.w, p.cin, 1u);
}

override WT_F16: bool = false;

// Weight rows are padded with zeros to a multiple of 4 (kp) so they can be read as vec4s.
fn load_a(g: u32, m: u32, k: u32) -> f32 {
    let kp = (p.cin + 3u) & ~3u;
    let i = m * kp + k;
    let word = wt[min(packed_vec(i, WT_F16), arrayLength(&wt) - 1u)][packed_lane(i, WT_F16)];
    return select(0.0, packed_value(word, i, WT_F16), m < p.cout * p.s * p.s && k < kp);
}

fn load_a4(g: u32, m: u32, k: u32) -> vec4<f32> {
    let kp = (p.cin + 3u) & ~3u;
    let i = m * kp + k;
    let v = packed_value4(wt[min(packed_vec(i, WT_F16), arrayLength(&wt) - 1u)], i, WT_F16);
    return select(vec4<f32>(0.0), v, m < p.cout * p.s * p.s && k < kp);
}

// Branch-free like every operand load (a data-dependent return here made llvmpipe's subgroup core take
// ~2000x longer on small maps). With B_VEC4 (host-checked: h*w and x_off multiples of 4) a column group
// n..n+4 lies in one row of x and is read as one vec4.
fn load_b4(g: u32, k: u32, n: u32) -> vec4<f32> {
    let hw = p.h * p.w;
    let ok = k < p.cin;
    let i = p.x_off + min(k, p.cin - 1u) * hw + n;
    if (B_VEC4) {
        return select(vec4<f32>(0.0), x[min(i >> 2u, arrayLength(&x) - 1u)], ok && n < hw);
    }
    return vec4<f32>(x_at(i, ok && n < hw), x_at(i + 1u, ok && n + 1u < hw), x_at(i + 2u, ok && n + 2u < hw),
                     x_at(i + 3u, ok && n + 3u < hw));
}

fn x_at(i: u32, inside: bool) -> f32 {
    return select(0.0, x[min(i, arrayLength(&x) * 4u - 1u) >> 2u][i & 3u], inside);
}

fn store(g: u32, m: u32, n: u32, v: f32) {
    let ss = p.s * p.s;
    let co = div_small(m, ss);
    let r = m - co * ss;
    let ky = div_small(r, p.s);
    let kx = r - ky * p.s;
    let iy = div_small(n, p.w);
    let ix = n - iy * p.w;
    let wo = p.w * p.s;
    epilogue_store((co * p.h * p.s + iy * p.s + ky) * wo + ix * p.s + kx, co, v);
}
