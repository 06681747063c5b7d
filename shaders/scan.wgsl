// Exclusive prefix sum of u32 (wrapping modulo 2^32) by multi-level reduce-then-scan (compact.wgsl
// appends the compaction's down-sweep). No workgroup ever waits for another (no look-back, no spin locks): each
// level is its own dispatch, so it needs no forward-progress guarantee.
// Layout: flat u32 arrays addressed from element offsets. A level of `len` elements is cut into
// blocks of B = WG * ITEMS; invocation t of block b owns the contiguous elements b*B + t*ITEMS ..+ITEMS.
//   reduce:       dst[dst_off + b] = sum of block b of src (FLAGS: the count of its nonzero elements)
//   top:          one workgroup, len <= B: dst[dst_off + i] = exclusive scan of src; aux[aux_off] = total
//   down:         dst[dst_off + i] = exclusive scan of src within its block + aux[aux_off + b]
// The length is read on the GPU: len = ceil(ceil(min(count[count_off], cap) / n_div) * n_mul / level_div), so
// the same kernels serve host-known and GPU-produced counts; workgroups past the end return at once.
// The workgroup grid may be split over x, y, z (linear index = x + nx * (y + ny * z)).

const WG: u32 = 256u;
const ITEMS: u32 = 16u;
const B: u32 = WG * ITEMS;

// reduce: count nonzero elements instead of summing them (level 0 of a compaction).
override FLAGS: bool = false;

struct Params {
    count_off: u32,
    n_div: u32,
    n_mul: u32,
    level_div: u32,
    src_off: u32,
    dst_off: u32,
    aux_off: u32,
    val_off: u32,
    has_vals: u32,
    // The count is clamped to this (the prepared capacity), so a runaway counter cannot write out of range.
    cap: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> count: array<u32>;
@group(0) @binding(2) var<storage, read> src: array<u32>;
@group(0) @binding(3) var<storage, read_write> dst: array<u32>;
@group(0) @binding(4) var<storage, read_write> aux: array<u32>;

fn ceil_div(a: u32, b: u32) -> u32 {
    return a / b + select(0u, 1u, a % b != 0u);
}

fn level_len() -> u32 {
    return ceil_div(ceil_div(min(count[p.count_off], p.cap), p.n_div) * p.n_mul, p.level_div);
}

fn block_index(wid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return wid.x + nwg.x * (wid.y + nwg.y * wid.z);
}

@compute @workgroup_size(WG)
fn reduce(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) t: u32) {
    let len = level_len();
    let b = block_index(wid, nwg);
    if (b >= ceil_div(len, B)) {
        return;
    }
    let base = b * B + t * ITEMS;
    var s = 0u;
    for (var j = 0u; j < ITEMS; j++) {
        let i = base + j;
        if (i < len) {
            let v = src[p.src_off + i];
            s += select(v, select(0u, 1u, v != 0u), FLAGS);
        }
    }
    let r = wg_scan(s, t);
    if (t == 0u) {
        dst[p.dst_off + b] = r.y;
    }
}

@compute @workgroup_size(WG)
fn top(@builtin(local_invocation_index) t: u32) {
    let len = level_len();
    let base = t * ITEMS;
    var v: array<u32, ITEMS>;
    var s = 0u;
    for (var j = 0u; j < ITEMS; j++) {
        let i = base + j;
        var x = 0u;
        if (i < len) {
            x = src[p.src_off + i];
        }
        v[j] = s;
        s += x;
    }
    let r = wg_scan(s, t);
    for (var j = 0u; j < ITEMS; j++) {
        let i = base + j;
        if (i < len) {
            dst[p.dst_off + i] = r.x + v[j];
        }
    }
    if (t == 0u) {
        aux[p.aux_off] = r.y;
    }
}

@compute @workgroup_size(WG)
fn down(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) t: u32) {
    let len = level_len();
    let b = block_index(wid, nwg);
    if (b >= ceil_div(len, B)) {
        return;
    }
    let base = b * B + t * ITEMS;
    var v: array<u32, ITEMS>;
    var s = 0u;
    for (var j = 0u; j < ITEMS; j++) {
        let i = base + j;
        var x = 0u;
        if (i < len) {
            x = src[p.src_off + i];
        }
        v[j] = s;
        s += x;
    }
    let r = wg_scan(s, t);
    let off = aux[p.aux_off + b] + r.x;
    for (var j = 0u; j < ITEMS; j++) {
        let i = base + j;
        if (i < len) {
            dst[p.dst_off + i] = off + v[j];
        }
    }
}
