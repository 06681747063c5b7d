// BEV pool v2 (lift-splat, docs/model.md §2.5): out[c, cell] = sum over the frustum points of the cell
// of depth[rank_depth] * context[c] of the point's pixel; cells without points get 0 (every cell is
// written, so the output needs no clearing).
// The host sorts the frustum points by cell once per calibration: ranges [cells] vec2<u32> holds each
// cell's (start, length) in ranks [kept] vec2<u32> = (index into depth [ncam, D, h, w], pixel
// cam * h * w + i * w + j). The context comes channels-last from bev_pool_context.wgsl: ctx [pixels, c4]
// vec4 rows (c4 = channel quads, padded with zero channels to a multiple of V). out is [C, cells] f32
// (cells = Y * X). One thread per (cell, group of V channel quads), the group fastest: on GPUs (V = 1)
// neighbouring threads read neighbouring quads of a pixel; on CPU adapters (V = 8, one thread per cell)
// the per-point index and depth loads are not repeated per channel group. Tensors start at element
// offsets (depth, out). 256 threads per workgroup; the grid may be split over x, y, z
// (linear index = x + nx * (y + ny * z)).

override V: u32 = 1u;

struct Params { cells: u32, channels: u32, c4: u32, groups: u32, depth_off: u32, out_off: u32 }

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> ranges: array<vec2<u32>>;
@group(0) @binding(2) var<storage, read> ranks: array<vec2<u32>>;
@group(0) @binding(3) var<storage, read> depth: array<f32>;
@group(0) @binding(4) var<storage, read> ctx: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) t: u32) {
    let i = (wid.x + nwg.x * (wid.y + nwg.y * wid.z)) * 256u + t;
    if (i >= p.cells * p.groups) {
        return;
    }
    let cell = i / p.groups;
    let q0 = (i % p.groups) * V;
    let range = ranges[cell];
    var acc: array<vec4<f32>, 8>; // zero-initialised
    for (var r = range.x; r < range.x + range.y; r++) {
        let rank = ranks[r];
        let d = depth[p.depth_off + rank.x];
        let f = rank.y * p.c4 + q0;
        for (var v = 0u; v < V; v++) {
            acc[v] += d * ctx[f + v];
        }
    }
    for (var v = 0u; v < V; v++) {
        for (var l = 0u; l < 4u; l++) {
            let c = 4u * (q0 + v) + l;
            if (c < p.channels) {
                out[p.out_off + c * p.cells + cell] = acc[v][l];
            }
        }
    }
}
