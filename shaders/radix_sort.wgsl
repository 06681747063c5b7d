// One pass of a stable LSD radix sort of u32 keys with u32 values, by reduce-then-scan: per-tile digit
// histograms, an exclusive scan over them in [digit][tile] order (scan.wgsl, a separate dispatch), then
// a stable scatter. No workgroup waits for another. Digit of a key: (key >> shift) & mask.
// Layout: flat u32 arrays addressed from element offsets; hist and offsets are [RADIX][n_tiles] with
// n_tiles = ceil(n / TILE) and n = min(count[count_off], cap) read on the GPU, so the same kernels serve
// host-known and GPU-produced counts (surplus workgroups return at once). A tile is WG invocations
// times ITEMS contiguous keys each, so invocation order is key order, which makes the ranking stable.
//   hist4 / scatter4:  4-bit digits, TILE4 = 4096. Each invocation counts its keys' digits in 16
//                      counters of 16 bits packed in registers; a workgroup scan of those gives every
//                      key its rank among the tile's keys of the same digit.
//   hist8 / scatter8:  8-bit digits, TILE8 = 2048. hist8 counts with workgroup atomics; scatter8 sorts
//                      the tile locally by the low then the high nibble (two stable 4-bit splits, the
//                      first through workgroup memory), then writes each key to its global rank.
//   copy:              dst = src for i < n (keys and values; after an odd number of passes).
// The workgroup grid may be split over x, y, z (linear index = x + nx * (y + ny * z)).

const WG: u32 = 256u;
const ITEMS4: u32 = 16u;
const TILE4: u32 = WG * ITEMS4;
const ITEMS8: u32 = 8u;
const TILE8: u32 = WG * ITEMS8;

struct Params {
    count_off: u32,
    cap: u32,
    shift: u32,
    mask: u32,
    src_off: u32,
    src_val_off: u32,
    dst_off: u32,
    dst_val_off: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> count: array<u32>;
@group(0) @binding(2) var<storage, read> src_keys: array<u32>;
// hist4, hist8: the per-tile digit counts written.
@group(0) @binding(3) var<storage, read_write> hist_out: array<u32>;
// scatter4, scatter8: the scanned counts (global offset of each digit's first key of each tile).
@group(0) @binding(3) var<storage, read> offsets: array<u32>;
@group(0) @binding(4) var<storage, read> src_vals: array<u32>;
@group(0) @binding(5) var<storage, read_write> dst_keys: array<u32>;
@group(0) @binding(6) var<storage, read_write> dst_vals: array<u32>;
// scatter8: the raw per-tile digit counts (for the tile-local digit starts).
@group(0) @binding(7) var<storage, read> hist_in: array<u32>;
// copy.
@group(0) @binding(3) var<storage, read> copy_src_vals: array<u32>;
@group(0) @binding(4) var<storage, read_write> copy_dst_keys: array<u32>;
@group(0) @binding(5) var<storage, read_write> copy_dst_vals: array<u32>;

fn ceil_div(a: u32, b: u32) -> u32 {
    return a / b + select(0u, 1u, a % b != 0u);
}

fn key_count() -> u32 {
    return min(count[p.count_off], p.cap);
}

fn tile_index(wid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return wid.x + nwg.x * (wid.y + nwg.y * wid.z);
}

// 16 counters of 16 bits: counter d is the half (d & 1) of word (d >> 1), words 0-3 in lo, 4-7 in hi.
struct Packed {
    lo: vec4<u32>,
    hi: vec4<u32>,
}

fn onehot(d: u32) -> Packed {
    let w = d >> 1u;
    let inc = vec4<u32>(1u << ((d & 1u) * 16u));
    let zero = vec4<u32>(0u);
    return Packed(select(zero, inc, vec4<u32>(w) == vec4<u32>(0u, 1u, 2u, 3u)),
                  select(zero, inc, vec4<u32>(w) == vec4<u32>(4u, 5u, 6u, 7u)));
}

fn add(a: Packed, b: Packed) -> Packed {
    return Packed(a.lo + b.lo, a.hi + b.hi);
}

fn field(c: Packed, d: u32) -> u32 {
    let w = d >> 1u;
    let v = select(c.lo, c.hi, w >= 4u)[w & 3u];
    return (v >> ((d & 1u) * 16u)) & 0xFFFFu;
}

// Workgroup exclusive scan of the packed counters: (prefix over invocations < t, workgroup total).
fn scan_packed(c: Packed, t: u32) -> array<Packed, 2> {
    let lo = wg_scan4(c.lo, t);
    let hi = wg_scan4(c.hi, t);
    return array<Packed, 2>(Packed(lo.prefix, hi.prefix), Packed(lo.total, hi.total));
}

// Exclusive scan over the 16 digits of a packed total: starts[d] = total of digits < d (fits 16 bits).
fn digit_starts(total: Packed) -> Packed {
    var s = Packed(vec4<u32>(0u), vec4<u32>(0u));
    var run = 0u;
    for (var d = 0u; d < 16u; d++) {
        let o = onehot(d);
        s = add(s, Packed(o.lo * run, o.hi * run));
        run += field(total, d);
    }
    return s;
}

var<workgroup> sh_off: array<u32, 256>;

@compute @workgroup_size(WG)
fn hist4(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
         @builtin(local_invocation_index) t: u32) {
    let n = key_count();
    let tile = tile_index(wid, nwg);
    let n_tiles = ceil_div(n, TILE4);
    if (tile >= n_tiles) {
        return;
    }
    let base = tile * TILE4 + t * ITEMS4;
    var c = Packed(vec4<u32>(0u), vec4<u32>(0u));
    for (var j = 0u; j < ITEMS4; j++) {
        let i = base + j;
        if (i < n) {
            c = add(c, onehot((src_keys[p.src_off + i] >> p.shift) & p.mask));
        }
    }
    let s = scan_packed(c, t);
    if (t < 16u) {
        hist_out[t * n_tiles + tile] = field(s[1], t);
    }
}

@compute @workgroup_size(WG)
fn scatter4(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
            @builtin(local_invocation_index) t: u32) {
    let n = key_count();
    let tile = tile_index(wid, nwg);
    let n_tiles = ceil_div(n, TILE4);
    if (tile >= n_tiles) {
        return;
    }
    if (t < 16u) {
        sh_off[t] = offsets[t * n_tiles + tile];
    }
    let base = tile * TILE4 + t * ITEMS4;
    var keys: array<u32, ITEMS4>;
    var c = Packed(vec4<u32>(0u), vec4<u32>(0u));
    for (var j = 0u; j < ITEMS4; j++) {
        let i = base + j;
        var k = 0u;
        if (i < n) {
            k = src_keys[p.src_off + i];
            c = add(c, onehot((k >> p.shift) & p.mask));
        }
        keys[j] = k;
    }
    // (The scan's barriers also publish sh_off.)
    var run = scan_packed(c, t)[0];
    for (var j = 0u; j < ITEMS4; j++) {
        let i = base + j;
        if (i < n) {
            let d = (keys[j] >> p.shift) & p.mask;
            let pos = sh_off[d] + field(run, d);
            run = add(run, onehot(d));
            dst_keys[p.dst_off + pos] = keys[j];
            dst_vals[p.dst_val_off + pos] = src_vals[p.src_val_off + i];
        }
    }
}

var<workgroup> sh_hist: array<atomic<u32>, 256>;

@compute @workgroup_size(WG)
fn hist8(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
         @builtin(local_invocation_index) t: u32) {
    let n = key_count();
    let tile = tile_index(wid, nwg);
    let n_tiles = ceil_div(n, TILE8);
    if (tile >= n_tiles) {
        return;
    }
    atomicStore(&sh_hist[t], 0u);
    workgroupBarrier();
    let base = tile * TILE8 + t * ITEMS8;
    for (var j = 0u; j < ITEMS8; j++) {
        let i = base + j;
        if (i < n) {
            atomicAdd(&sh_hist[(src_keys[p.src_off + i] >> p.shift) & p.mask], 1u);
        }
    }
    workgroupBarrier();
    hist_out[t * n_tiles + tile] = atomicLoad(&sh_hist[t]);
}

var<workgroup> sh_swap: array<u32, TILE8>;

@compute @workgroup_size(WG)
fn scatter8(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
            @builtin(local_invocation_index) t: u32) {
    let n = key_count();
    let tile = tile_index(wid, nwg);
    let n_tiles = ceil_div(n, TILE8);
    if (tile >= n_tiles) {
        return;
    }
    // Digit t (WG = 256 digits): global offset of its first key in this tile minus its tile-local start.
    let cnt = hist_in[t * n_tiles + tile];
    let start = wg_scan(cnt, t).x;
    sh_off[t] = offsets[t * n_tiles + tile] - start;
    let m = min(TILE8, n - tile * TILE8);
    let base = t * ITEMS8;
    // Split 1, by the low nibble, into workgroup memory.
    var keys: array<u32, ITEMS8>;
    var c = Packed(vec4<u32>(0u), vec4<u32>(0u));
    for (var j = 0u; j < ITEMS8; j++) {
        let i = base + j;
        var k = 0u;
        if (i < m) {
            k = src_keys[p.src_off + tile * TILE8 + i];
            c = add(c, onehot((k >> p.shift) & p.mask & 15u));
        }
        keys[j] = k;
    }
    var s = scan_packed(c, t);
    var starts = digit_starts(s[1]);
    var run = s[0];
    var pos: array<u32, ITEMS8>;
    for (var j = 0u; j < ITEMS8; j++) {
        if (base + j < m) {
            let d = (keys[j] >> p.shift) & p.mask & 15u;
            pos[j] = field(starts, d) + field(run, d);
            run = add(run, onehot(d));
            sh_swap[pos[j]] = keys[j];
        }
    }
    workgroupBarrier();
    var c2 = Packed(vec4<u32>(0u), vec4<u32>(0u));
    for (var j = 0u; j < ITEMS8; j++) {
        var k = 0u;
        if (base + j < m) {
            k = sh_swap[base + j];
            c2 = add(c2, onehot(((k >> p.shift) & p.mask) >> 4u));
        }
        keys[j] = k;
    }
    workgroupBarrier();
    // The values follow the same permutation through the same memory.
    for (var j = 0u; j < ITEMS8; j++) {
        if (base + j < m) {
            sh_swap[pos[j]] = src_vals[p.src_val_off + tile * TILE8 + base + j];
        }
    }
    workgroupBarrier();
    var vals: array<u32, ITEMS8>;
    for (var j = 0u; j < ITEMS8; j++) {
        if (base + j < m) {
            vals[j] = sh_swap[base + j];
        }
    }
    // Split 2, by the high nibble: the tile-local rank in (high, low) = 8-bit digit order.
    s = scan_packed(c2, t);
    starts = digit_starts(s[1]);
    run = s[0];
    for (var j = 0u; j < ITEMS8; j++) {
        if (base + j < m) {
            let d8 = (keys[j] >> p.shift) & p.mask;
            let d = d8 >> 4u;
            let g = sh_off[d8] + field(starts, d) + field(run, d);
            run = add(run, onehot(d));
            dst_keys[p.dst_off + g] = keys[j];
            dst_vals[p.dst_val_off + g] = vals[j];
        }
    }
}

@compute @workgroup_size(WG)
fn copy(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) t: u32) {
    let n = key_count();
    let base = tile_index(wid, nwg) * TILE4 + t * ITEMS4;
    for (var j = 0u; j < ITEMS4; j++) {
        let i = base + j;
        if (i < n) {
            copy_dst_keys[p.dst_off + i] = src_keys[p.src_off + i];
            copy_dst_vals[p.dst_val_off + i] = copy_src_vals[p.src_val_off + i];
        }
    }
}
