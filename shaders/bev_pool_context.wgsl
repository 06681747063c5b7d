// BEV pool v2, first pass: the context [pixels = ncam * hw, C] channels-last as vec4 rows for
// bev_pool.wgsl. ctx_out[pixel * c4 + q] = (context[cam, 4q + l, ij] for l = 0..3), zero for
// channels >= C (c4 quads per pixel, padded). context [ncam, C, hw] f32 from an element offset.
// One thread per output quad; 256 threads per workgroup; the grid may be split over x, y, z
// (linear index = x + nx * (y + ny * z)).

struct ContextParams { pixels: u32, hw: u32, channels: u32, c4: u32, ctx_off: u32 }

@group(0) @binding(0) var<uniform> p: ContextParams;
@group(0) @binding(1) var<storage, read> context: array<f32>;
@group(0) @binding(2) var<storage, read_write> ctx_out: array<vec4<f32>>;

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) t: u32) {
    let i = (wid.x + nwg.x * (wid.y + nwg.y * wid.z)) * 256u + t;
    if (i >= p.pixels * p.c4) {
        return;
    }
    let pixel = i / p.c4;
    let q = i % p.c4;
    let cam = pixel / p.hw;
    let ij = pixel % p.hw;
    var v = vec4<f32>(0.0);
    for (var l = 0u; l < 4u; l++) {
        let c = 4u * q + l;
        if (c < p.channels) {
            v[l] = context[p.ctx_off + (cam * p.channels + c) * p.hw + ij];
        }
    }
    ctx_out[i] = v;
}
