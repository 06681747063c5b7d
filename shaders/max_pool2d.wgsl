// 2-D max pooling with PyTorch semantics (floor output size, no dilation): padding counts as -inf,
// so it never wins; every window holds at least one input element (padding <= kernel / 2).
//   out[pl, oy, ox] = max over (ky, kx) in the window of x[pl, oy * sy - py + ky, ox * sx - px + kx]
// Layout: NCHW seen as planes [N*C, H, W] row-major, from element offsets.
// One invocation per output element, 256 per workgroup; grid split over x, y, z
// (linear workgroup index x + nx * (y + ny * z)).

struct Params {
    n: u32, h: u32, w: u32, ho: u32, wo: u32,
    kh: u32, kw: u32, sh: u32, sw: u32, ph: u32, pw: u32,
    x_off: u32, out_off: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) t: u32) {
    let i = (wid.x + nwg.x * (wid.y + nwg.y * wid.z)) * 256u + t;
    if (i >= p.n) {
        return;
    }
    let ox = i % p.wo;
    let oy = (i / p.wo) % p.ho;
    let plane = i / (p.wo * p.ho);
    // Window bounds clipped to the image (signed: the window may start in the padding).
    let y0 = i32(oy * p.sh) - i32(p.ph);
    let x0 = i32(ox * p.sw) - i32(p.pw);
    let ya = u32(max(y0, 0));
    let yb = u32(min(y0 + i32(p.kh), i32(p.h)));
    let xa = u32(max(x0, 0));
    let xb = u32(min(x0 + i32(p.kw), i32(p.w)));
    let base = p.x_off + plane * p.h * p.w;
    // Start from the window's first element: an input -inf stays -inf.
    var m = x[base + ya * p.w + xa];
    for (var y = ya; y < yb; y++) {
        for (var xx = xa; xx < xb; xx++) {
            m = max(m, x[base + y * p.w + xx]);
        }
    }
    out[p.out_off + i] = m;
}
