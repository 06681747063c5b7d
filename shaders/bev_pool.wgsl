// BEV pool v2 (lift-splat, ARCHITECTURE.md §2.5): out[c, cell] = sum over the frustum points of the cell
// of depth[rank_depth] * context[feat_base + c * hw]; cells without points get 0 (every cell is written,
// so the output needs no clearing).
// The host sorts the frustum points by cell once per calibration: ranges [cells, 2] u32 holds each
// cell's (start, length) in ranks [kept, 2] u32 = (index into depth [ncam, D, h, w],
// cam * C * hw + i * w + j into context [ncam, C, h, w]). out is [C, cells] f32 (cells = Y * X).
// One thread per (cell, group of CG channels), the cell fastest; CG (1..8) trades the per-point index
// and depth loads, repeated for every channel group, against parallelism. Tensors start at element
// offsets. 256 threads per workgroup; the grid may be split over x, y, z (linear index = x + nx * (y + ny * z)).

override CG: u32 = 1u;

struct Params { cells: u32, channels: u32, hw: u32, groups: u32, depth_off: u32, ctx_off: u32, out_off: u32 }

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> ranges: array<u32>;
@group(0) @binding(2) var<storage, read> ranks: array<u32>;
@group(0) @binding(3) var<storage, read> depth: array<f32>;
@group(0) @binding(4) var<storage, read> context: array<f32>;
@group(0) @binding(5) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) t: u32) {
    let i = (wid.x + nwg.x * (wid.y + nwg.y * wid.z)) * 256u + t;
    if (i >= p.cells * p.groups) {
        return;
    }
    let cell = i % p.cells;
    let c0 = (i / p.cells) * CG;
    let nc = min(CG, p.channels - c0);
    let start = ranges[2u * cell];
    let end = start + ranges[2u * cell + 1u];
    var acc = array<f32, 8>(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    for (var r = start; r < end; r++) {
        let d = depth[p.depth_off + ranks[2u * r]];
        let f = p.ctx_off + ranks[2u * r + 1u] + c0 * p.hw;
        for (var g = 0u; g < CG; g++) {
            if (g < nc) {
                acc[g] += d * context[f + g * p.hw];
            }
        }
    }
    for (var g = 0u; g < CG; g++) {
        if (g < nc) {
            out[p.out_off + (c0 + g) * p.cells + cell] = acc[g];
        }
    }
}
