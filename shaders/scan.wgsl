// Exclusive prefix sum of u32 (wrapping modulo 2^32) by multi-level reduce-then-scan (compact.wgsl
// appends the compaction's down-sweep). No workgroup ever waits for another (no look-back, no spin
// locks): each level is its own dispatch, so it needs no forward-progress guarantee.
// Layout: flat u32 arrays addressed from element offsets. A level of `len` elements is cut into
// blocks of B = WG * ITEMS; invocation t of block b owns the contiguous elements b*B + t*ITEMS ..+ITEMS,
// which it moves as four vec4s (through the vec4 views src4 / dst4 of the same buffers when ALIGNED,
// i.e. when the offsets are multiples of 4; else element by element). Loads come before stores.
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
// Every offset of the dispatch is a multiple of 4: move vec4s through the vec4 views.
override ALIGNED: bool = false;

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
@group(0) @binding(3) var<storage, read> src4: array<vec4<u32>>;
@group(0) @binding(4) var<storage, read_write> dst: array<u32>;
@group(0) @binding(5) var<storage, read_write> dst4: array<vec4<u32>>;
@group(0) @binding(6) var<storage, read_write> aux: array<u32>;

fn ceil_div(a: u32, b: u32) -> u32 {
    return a / b + select(0u, 1u, a % b != 0u);
}

fn level_len() -> u32 {
    return ceil_div(ceil_div(min(count[p.count_off], p.cap), p.n_div) * p.n_mul, p.level_div);
}

fn block_index(wid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return wid.x + nwg.x * (wid.y + nwg.y * wid.z);
}

// Elements i..i+3 of src (i a multiple of 4), zero at and past len.
fn load4(i: u32, len: u32) -> vec4<u32> {
    let a = p.src_off + i;
    var v: vec4<u32>;
    if (ALIGNED) {
        v = src4[a / 4u];
    } else {
        v = vec4<u32>(src[a], src[a + 1u], src[a + 2u], src[a + 3u]);
    }
    return select(vec4<u32>(0u), v, vec4<u32>(i) + vec4<u32>(0u, 1u, 2u, 3u) < vec4<u32>(len));
}

// Elements i..i+3 of dst (i a multiple of 4) = v, those below len only.
fn store4(i: u32, v: vec4<u32>, len: u32) {
    let a = p.dst_off + i;
    if (i + 4u <= len) {
        if (ALIGNED) {
            dst4[a / 4u] = v;
        } else {
            dst[a] = v.x;
            dst[a + 1u] = v.y;
            dst[a + 2u] = v.z;
            dst[a + 3u] = v.w;
        }
    } else {
        if (i < len) {
            dst[a] = v.x;
        }
        if (i + 1u < len) {
            dst[a + 1u] = v.y;
        }
        if (i + 2u < len) {
            dst[a + 2u] = v.z;
        }
    }
}

fn excl4(x: vec4<u32>) -> vec4<u32> {
    return vec4<u32>(0u, x.x, x.x + x.y, x.x + x.y + x.z);
}

fn total4(x: vec4<u32>) -> u32 {
    return x.x + x.y + x.z + x.w;
}

fn nonzero4(x: vec4<u32>) -> vec4<u32> {
    return select(vec4<u32>(0u), vec4<u32>(1u), x != vec4<u32>(0u));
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
    let y0 = load4(base, len);
    let y1 = load4(base + 4u, len);
    let y2 = load4(base + 8u, len);
    let y3 = load4(base + 12u, len);
    var x = y0 + y1 + y2 + y3;
    if (FLAGS) {
        x = nonzero4(y0) + nonzero4(y1) + nonzero4(y2) + nonzero4(y3);
    }
    let r = wg_scan(total4(x), t);
    if (t == 0u) {
        dst[p.dst_off + b] = r.y;
    }
}

@compute @workgroup_size(WG)
fn top(@builtin(local_invocation_index) t: u32) {
    let len = level_len();
    let base = t * ITEMS;
    let x0 = load4(base, len);
    let x1 = load4(base + 4u, len);
    let x2 = load4(base + 8u, len);
    let x3 = load4(base + 12u, len);
    let e0 = excl4(x0);
    let e1 = total4(x0) + excl4(x1);
    let e2 = e1.w + x1.w + excl4(x2);
    let e3 = e2.w + x2.w + excl4(x3);
    let r = wg_scan(e3.w + x3.w, t);
    let off = vec4<u32>(r.x);
    store4(base, off + e0, len);
    store4(base + 4u, off + e1, len);
    store4(base + 8u, off + e2, len);
    store4(base + 12u, off + e3, len);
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
    let x0 = load4(base, len);
    let x1 = load4(base + 4u, len);
    let x2 = load4(base + 8u, len);
    let x3 = load4(base + 12u, len);
    let e0 = excl4(x0);
    let e1 = total4(x0) + excl4(x1);
    let e2 = e1.w + x1.w + excl4(x2);
    let e3 = e2.w + x2.w + excl4(x3);
    let r = wg_scan(e3.w + x3.w, t);
    let off = vec4<u32>(aux[p.aux_off + b] + r.x);
    store4(base, off + e0, len);
    store4(base + 4u, off + e1, len);
    store4(base + 8u, off + e2, len);
    store4(base + 12u, off + e3, len);
}

// dispatch_args: indirect dispatch arguments computed from the count, for kernels whose count is
// produced on the GPU. Entry j (n_div, n_mul, per_wg) gets w = ceil(ceil(min(count, cap) / n_div) *
// n_mul / per_wg) workgroups as args[4j..4j+3] = (x, y, 1, 0), split over y past max_dim like
// Gpu::grid (the kernels skip the surplus of x * y over w).
struct ArgsParams {
    count_off: u32,
    cap: u32,
    n_entries: u32,
    max_dim: u32,
    entries: array<vec4<u32>, 32>,
}

@group(0) @binding(0) var<uniform> ap: ArgsParams;
@group(0) @binding(2) var<storage, read_write> args: array<u32>;

@compute @workgroup_size(32)
fn dispatch_args(@builtin(local_invocation_index) j: u32) {
    if (j >= ap.n_entries) {
        return;
    }
    let e = ap.entries[j];
    let w = ceil_div(ceil_div(min(count[ap.count_off], ap.cap), e.x) * e.y, e.z);
    var x = w;
    var y = 1u;
    if (w > ap.max_dim) {
        y = ceil_div(w, ap.max_dim);
        x = ceil_div(w, y);
    }
    args[4u * j] = x;
    args[4u * j + 1u] = y;
    args[4u * j + 2u] = 1u;
    args[4u * j + 3u] = 0u;
}
