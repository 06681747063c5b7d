// Direct NCHW convolution, one thread per output element, for grouped convolutions whose groups have
// few output channels (depthwise above all), where an implicit GEMM's 64-row tiles would sit idle:
// out[co, oy, ox] = sum over (ci in the group, ky, kx) of w[co, ci, ky, kx] * x[g*cg + ci, oy*sh - ph + ky*dh, ox*sw - pw + kx*dw]
// with g = co / (cout / groups), zeros outside the image, then the fused epilogue (channel co).
// Weight in PyTorch's [cout, cg, kh, kw] layout; x at x_off as [cin, h, w]; out at out_off as [cout, ho, wo].
// 256 threads per workgroup over a split grid.

struct Params {
    cin: u32, h: u32, w: u32, cout: u32,
    ho: u32, wo: u32, kh: u32, kw: u32,
    sh: u32, sw: u32, ph: u32, pw: u32,
    dh: u32, dw: u32, groups: u32, x_off: u32,
    out_off: u32, res_off: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> wt: array<vec4<u32>>;

// The weight is f32 words, or packed halves when WT_F16 (packed_weights.wgsl).
override WT_F16: bool = false;

fn wt_at(i: u32) -> f32 {
    let v = min(packed_vec(i, WT_F16), arrayLength(&wt) - 1u);
    return packed_value(wt[v][packed_lane(i, WT_F16)], i, WT_F16);
}
@group(0) @binding(2) var<storage, read> x: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) t: u32) {
    let i = (wid.x + nwg.x * (wid.y + nwg.y * wid.z)) * 256u + t;
    let hw = p.ho * p.wo;
    if (i >= p.cout * hw) {
        return;
    }
    let co = i / hw;
    let n = i - co * hw;
    let oy = n / p.wo;
    let ox = n - oy * p.wo;
    let cg = p.cin / p.groups;
    let g = co / (p.cout / p.groups);
    var acc = 0.0;
    for (var ci = 0u; ci < cg; ci++) {
        let plane = p.x_off + (g * cg + ci) * p.h * p.w;
        let wrow = (co * cg + ci) * p.kh * p.kw;
        for (var ky = 0u; ky < p.kh; ky++) {
            let iy = i32(oy * p.sh + ky * p.dh) - i32(p.ph);
            if (iy < 0 || iy >= i32(p.h)) {
                continue;
            }
            for (var kx = 0u; kx < p.kw; kx++) {
                let ix = i32(ox * p.sw + kx * p.dw) - i32(p.pw);
                if (ix >= 0 && ix < i32(p.w)) {
                    acc += wt_at(wrow + ky * p.kw + kx) * x[plane + u32(iy) * p.w + u32(ix)];
                }
            }
        }
    }
    epilogue_store(i, co, acc);
}
