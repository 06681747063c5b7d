// Strided block copy and fill of 4-byte elements (f32, u32, i32 alike, moved as bits).
// `copy_rows`: dst[dst_off + r * dst_stride + j] = src[src_off + r * src_stride + j] for r < rows,
// j < len — a [C,H,W] tensor into channels [c0, c0 + C) of a [C_total,H,W] one is 1 row of C*H*W
// elements at dst_off = c0*H*W; concatenation along axis a of [outer, A, inner] tensors is outer rows.
// `fill`: dst[dst_off + i] = value for i < n.
// `transpose`: dst[dst_off + j * dst_stride + i] = src[src_off + i * src_stride + j] for i < n rows,
// j < len columns ([C, H*W] <-> [H*W, C] between the NCHW convolutions and channels-last layers);
// one 16x16 tile per workgroup through workgroup memory so reads and writes both run along rows.
// Bindings: dst first (every entry), then src. copy_rows and fill: one element per invocation, 256
// per workgroup; grid split over x, y, z (linear workgroup index x + nx * (y + ny * z)).

struct Params { n: u32, len: u32, src_off: u32, src_stride: u32, dst_off: u32, dst_stride: u32, value: u32 }

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read_write> dst: array<u32>;
@group(0) @binding(2) var<storage, read> src: array<u32>;

@compute @workgroup_size(256)
fn copy_rows(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) t: u32) {
    let i = (wid.x + nwg.x * (wid.y + nwg.y * wid.z)) * 256u + t;
    if (i >= p.n) {
        return;
    }
    // One row (a plain copy, or a [C,H,W] block into a channel range): no division per element.
    if (p.len == p.n) {
        dst[p.dst_off + i] = src[p.src_off + i];
        return;
    }
    let r = i / p.len;
    let j = i - r * p.len;
    dst[p.dst_off + r * p.dst_stride + j] = src[p.src_off + r * p.src_stride + j];
}

@compute @workgroup_size(256)
fn fill(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) t: u32) {
    let i = (wid.x + nwg.x * (wid.y + nwg.y * wid.z)) * 256u + t;
    if (i >= p.n) {
        return;
    }
    dst[p.dst_off + i] = p.value;
}

// A 16x16 tile, padded to 17 columns so the transposed reads hit different banks.
var<workgroup> tile: array<array<u32, 17>, 16>;

@compute @workgroup_size(16, 16)
fn transpose(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_id) lid: vec3<u32>) {
    let tiles_x = (p.len + 15u) / 16u;
    let wg = wid.x + nwg.x * (wid.y + nwg.y * wid.z);
    // Workgroups past the last tile (the grid split rounds up) read and write nothing; no early
    // return, so the barrier stays in uniform control flow.
    let r0 = (wg / tiles_x) * 16u;
    let c0 = (wg % tiles_x) * 16u;
    let r = r0 + lid.y;
    let c = c0 + lid.x;
    if (r < p.n && c < p.len) {
        tile[lid.y][lid.x] = src[p.src_off + r * p.src_stride + c];
    }
    workgroupBarrier();
    let dr = c0 + lid.y;
    let dc = r0 + lid.x;
    if (dr < p.len && dc < p.n) {
        dst[p.dst_off + dr * p.dst_stride + dc] = tile[lid.x][lid.y];
    }
}
