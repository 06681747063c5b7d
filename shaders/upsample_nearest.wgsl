// Nearest upsampling to a given size, PyTorch `F.interpolate(mode='nearest', size=...)`:
//   out[pl, oy, ox] = x[pl, sy(oy), sx(ox)] (+ add[pl, oy, ox] when MODE = 1, + out[pl, oy, ox] when MODE = 2)
// with sy(oy) = min(floor(f32(oy) * scale_h), H_in - 1), scale_h = f32(H_in) / f32(H_out) computed on
// the host in IEEE f32 as PyTorch does (likewise x). MODE 2 accumulates in place (FPN top-down).
// Layout: NCHW seen as planes [N*C, H, W] row-major, from element offsets; add has the output shape.
// One invocation per output element, 256 per workgroup; grid split over x, y, z
// (linear workgroup index x + nx * (y + ny * z)).

override MODE: u32 = 0u;

struct Params {
    n: u32, hi: u32, wi: u32, ho: u32, wo: u32, scale_h: f32, scale_w: f32,
    x_off: u32, add_off: u32, out_off: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<f32>;
@group(0) @binding(2) var<storage, read> add: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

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
    let sy = min(u32(floor(f32(oy) * p.scale_h)), p.hi - 1u);
    let sx = min(u32(floor(f32(ox) * p.scale_w)), p.wi - 1u);
    var v = x[p.x_off + (plane * p.hi + sy) * p.wi + sx];
    if (MODE == 1u) {
        v += add[p.add_off + i];
    } else if (MODE == 2u) {
        v += out[p.out_off + i];
    }
    out[p.out_off + i] = v;
}
