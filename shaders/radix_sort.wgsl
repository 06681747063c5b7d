// One pass of a stable LSD radix sort of u32 keys with u32 values, by reduce-then-scan: per-tile digit
// histograms, an exclusive scan over them in [digit][tile] order (scan.wgsl, a separate dispatch), then
// a stable scatter. No workgroup waits for another. Digit of a key: (key >> shift) & mask.
// Layout: flat u32 arrays addressed from element offsets; hist and offsets are [RADIX][n_tiles] with
// n_tiles = ceil(n / TILE) and n = min(count[count_off], cap) read on the GPU, so the same kernels serve
// host-known and GPU-produced counts (surplus workgroups return at once). A tile is WG invocations
// times a run of contiguous keys each, so invocation order is key order, which makes the ranking
// stable. Keys and values are loaded as vec4s (through the vec4 views when ALIGNED: all offsets are
// multiples of 4), all loads before any store (llvmpipe runs loads after stores much slower).
//   hist4 / scatter4:  4-bit digits, TILE4 = 4096 (16 keys per invocation). Each invocation counts its
//                      keys' digits in 16 counters of 16 bits packed in two vec4s; a workgroup scan of
//                      those gives every key its rank among the tile's keys of the same digit.
//   hist8 / scatter8:  8-bit digits, TILE8 = 2048 (8 keys per invocation). hist8 counts with workgroup
//                      atomics; scatter8 sorts the tile locally by the low then the high nibble (two
//                      stable 4-bit splits, the first moving (key, value) pairs through 16 KiB of
//                      workgroup memory), then writes each key to its global position.
//   copy:              copy_dst[dst_off + i] = src_keys[src_off + i] for i < n (one array per dispatch).
// The workgroup grid may be split over x, y, z (linear index = x + nx * (y + ny * z)).

const WG: u32 = 256u;
const TILE4: u32 = 4096u;
const TILE8: u32 = 2048u;

override ALIGNED: bool = false;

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
@group(0) @binding(3) var<storage, read> src_keys4: array<vec4<u32>>;
// hist4, hist8: the per-tile digit counts written.
@group(0) @binding(4) var<storage, read_write> hist_out: array<u32>;
// scatter4, scatter8: the scanned counts (global position of each digit's first key of each tile).
@group(0) @binding(4) var<storage, read> offsets: array<u32>;
@group(0) @binding(5) var<storage, read> src_vals: array<u32>;
@group(0) @binding(6) var<storage, read> src_vals4: array<vec4<u32>>;
@group(0) @binding(7) var<storage, read_write> dst_keys: array<u32>;
@group(0) @binding(8) var<storage, read_write> dst_vals: array<u32>;
// copy.
@group(0) @binding(4) var<storage, read_write> copy_dst: array<u32>;
@group(0) @binding(5) var<storage, read_write> copy_dst4: array<vec4<u32>>;

fn ceil_div(a: u32, b: u32) -> u32 {
    return a / b + select(0u, 1u, a % b != 0u);
}

fn key_count() -> u32 {
    return min(count[p.count_off], p.cap);
}

fn tile_index(wid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return wid.x + nwg.x * (wid.y + nwg.y * wid.z);
}

// Keys i..i+3 (i a multiple of 4); lanes past the end are garbage, mask them with valid4.
fn load_keys4(i: u32) -> vec4<u32> {
    let a = p.src_off + i;
    if (ALIGNED) {
        return src_keys4[a / 4u];
    }
    return vec4<u32>(src_keys[a], src_keys[a + 1u], src_keys[a + 2u], src_keys[a + 3u]);
}

fn load_vals4(i: u32) -> vec4<u32> {
    let a = p.src_val_off + i;
    if (ALIGNED) {
        return src_vals4[a / 4u];
    }
    return vec4<u32>(src_vals[a], src_vals[a + 1u], src_vals[a + 2u], src_vals[a + 3u]);
}

fn valid4(i: u32, n: u32) -> vec4<bool> {
    return vec4<u32>(i) + vec4<u32>(0u, 1u, 2u, 3u) < vec4<u32>(n);
}

fn digit(k: u32) -> u32 {
    return (k >> p.shift) & p.mask;
}

// 16 counters of 16 bits: counter d is the half (d & 1) of word (d >> 1), words 0-3 in lo, 4-7 in hi.
struct Packed {
    lo: vec4<u32>,
    hi: vec4<u32>,
}

fn onehot_if(d: u32, ok: bool) -> Packed {
    let w = d >> 1u;
    let inc = vec4<u32>(select(0u, 1u << ((d & 1u) * 16u), ok));
    let zero = vec4<u32>(0u);
    return Packed(select(zero, inc, vec4<u32>(w) == vec4<u32>(0u, 1u, 2u, 3u)),
                  select(zero, inc, vec4<u32>(w) == vec4<u32>(4u, 5u, 6u, 7u)));
}

fn add(a: Packed, b: Packed) -> Packed {
    return Packed(a.lo + b.lo, a.hi + b.hi);
}

fn field(c: Packed, d: u32) -> u32 {
    // Selects, not a dynamically indexed vector (which llvmpipe spills to memory).
    let w = d >> 1u;
    let q = select(c.lo, c.hi, w >= 4u);
    let odd = (w & 1u) != 0u;
    let v = select(select(q.x, q.y, odd), select(q.z, q.w, odd), (w & 2u) != 0u);
    return (v >> ((d & 1u) * 16u)) & 0xFFFFu;
}

// Counts the 4-bit digits d (of the valid lanes) into c.
fn count4(c: Packed, d: vec4<u32>, ok: vec4<bool>) -> Packed {
    let r = add(add(c, onehot_if(d.x, ok.x)), onehot_if(d.y, ok.y));
    return add(add(r, onehot_if(d.z, ok.z)), onehot_if(d.w, ok.w));
}

fn digits4(k: vec4<u32>) -> vec4<u32> {
    return (k >> vec4<u32>(p.shift)) & vec4<u32>(p.mask);
}

// Workgroup exclusive scan of the packed counters: (prefix over invocations < t, workgroup total).
fn scan_packed(c: Packed, t: u32) -> array<Packed, 2> {
    let s = wg_scan8(c.lo, c.hi, t);
    return array<Packed, 2>(Packed(s.prefix_a, s.prefix_b), Packed(s.total_a, s.total_b));
}

// Exclusive scan over the 16 digits of a packed total: the start of each digit (fits 16 bits), packed
// the same way. Word w holds digits 2w (low half) and 2w + 1 (high half).
fn digit_starts(total: Packed) -> Packed {
    let mask = vec4<u32>(0xFFFFu);
    let pair_lo = (total.lo & mask) + (total.lo >> vec4<u32>(16u));
    let pair_hi = (total.hi & mask) + (total.hi >> vec4<u32>(16u));
    // Start of digit 2w: the sum of the pairs before word w.
    let s_lo = vec4<u32>(0u, pair_lo.x, pair_lo.x + pair_lo.y, pair_lo.x + pair_lo.y + pair_lo.z);
    let h = pair_lo.x + pair_lo.y + pair_lo.z + pair_lo.w;
    let s_hi = vec4<u32>(h) + vec4<u32>(0u, pair_hi.x, pair_hi.x + pair_hi.y, pair_hi.x + pair_hi.y + pair_hi.z);
    // Start of digit 2w + 1: that plus digit 2w's count.
    return Packed(s_lo | ((s_lo + (total.lo & mask)) << vec4<u32>(16u)),
                  s_hi | ((s_hi + (total.hi & mask)) << vec4<u32>(16u)));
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
    let base = tile * TILE4 + t * 16u;
    let k0 = load_keys4(base);
    let k1 = load_keys4(base + 4u);
    let k2 = load_keys4(base + 8u);
    let k3 = load_keys4(base + 12u);
    var c = count4(Packed(vec4<u32>(0u), vec4<u32>(0u)), digits4(k0), valid4(base, n));
    c = count4(c, digits4(k1), valid4(base + 4u, n));
    c = count4(c, digits4(k2), valid4(base + 8u, n));
    c = count4(c, digits4(k3), valid4(base + 12u, n));
    let s = scan_packed(c, t);
    if (t < 16u) {
        hist_out[t * n_tiles + tile] = field(s[1], t);
    }
}

// Writes key k and value v (if ok) to the position of the next key of its digit.
fn put(k: u32, v: u32, ok: bool, run: ptr<function, Packed>) {
    if (ok) {
        let d = digit(k);
        let pos = sh_off[d] + field(*run, d);
        *run = add(*run, onehot_if(d, true));
        dst_keys[p.dst_off + pos] = k;
        dst_vals[p.dst_val_off + pos] = v;
    }
}

fn put4(k: vec4<u32>, v: vec4<u32>, ok: vec4<bool>, run: ptr<function, Packed>) {
    put(k.x, v.x, ok.x, run);
    put(k.y, v.y, ok.y, run);
    put(k.z, v.z, ok.z, run);
    put(k.w, v.w, ok.w, run);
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
    let base = tile * TILE4 + t * 16u;
    let k0 = load_keys4(base);
    let k1 = load_keys4(base + 4u);
    let k2 = load_keys4(base + 8u);
    let k3 = load_keys4(base + 12u);
    let v0 = load_vals4(base);
    let v1 = load_vals4(base + 4u);
    let v2 = load_vals4(base + 8u);
    let v3 = load_vals4(base + 12u);
    let ok0 = valid4(base, n);
    let ok1 = valid4(base + 4u, n);
    let ok2 = valid4(base + 8u, n);
    let ok3 = valid4(base + 12u, n);
    var c = count4(Packed(vec4<u32>(0u), vec4<u32>(0u)), digits4(k0), ok0);
    c = count4(c, digits4(k1), ok1);
    c = count4(c, digits4(k2), ok2);
    c = count4(c, digits4(k3), ok3);
    // (The scan's barriers also publish sh_off.)
    var run = scan_packed(c, t)[0];
    put4(k0, v0, ok0, &run);
    put4(k1, v1, ok1, &run);
    put4(k2, v2, ok2, &run);
    put4(k3, v3, ok3, &run);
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
    let base = tile * TILE8 + t * 8u;
    let d0 = digits4(load_keys4(base));
    let d1 = digits4(load_keys4(base + 4u));
    let ok0 = valid4(base, n);
    let ok1 = valid4(base + 4u, n);
    workgroupBarrier();
    for (var j = 0u; j < 4u; j++) {
        if (ok0[j]) {
            atomicAdd(&sh_hist[d0[j]], 1u);
        }
        if (ok1[j]) {
            atomicAdd(&sh_hist[d1[j]], 1u);
        }
    }
    workgroupBarrier();
    hist_out[t * n_tiles + tile] = atomicLoad(&sh_hist[t]);
}

// (key, value) pairs of the tile after split 1.
var<workgroup> sh_swap: array<vec2<u32>, TILE8>;

// Split 1: the position of key k by its low nibble; stores (k, v) there in sh_swap.
fn split1(k: u32, v: u32, ok: bool, starts: Packed, run: ptr<function, Packed>) {
    if (ok) {
        let d = digit(k) & 15u;
        sh_swap[field(starts, d) + field(*run, d)] = vec2<u32>(k, v);
        *run = add(*run, onehot_if(d, true));
    }
}

fn split1_4(k: vec4<u32>, v: vec4<u32>, ok: vec4<bool>, starts: Packed, run: ptr<function, Packed>) {
    split1(k.x, v.x, ok.x, starts, run);
    split1(k.y, v.y, ok.y, starts, run);
    split1(k.z, v.z, ok.z, starts, run);
    split1(k.w, v.w, ok.w, starts, run);
}

// Split 2, by the high nibble, gives the tile-local rank in 8-bit digit order; writes key and value.
fn put8(k: u32, v: u32, ok: bool, starts: Packed, run: ptr<function, Packed>) {
    if (ok) {
        let d8 = digit(k);
        let d = d8 >> 4u;
        let pos = sh_off[d8] + field(starts, d) + field(*run, d);
        *run = add(*run, onehot_if(d, true));
        dst_keys[p.dst_off + pos] = k;
        dst_vals[p.dst_val_off + pos] = v;
    }
}

fn put8_4(k: vec4<u32>, v: vec4<u32>, ok: vec4<bool>, starts: Packed, run: ptr<function, Packed>) {
    put8(k.x, v.x, ok.x, starts, run);
    put8(k.y, v.y, ok.y, starts, run);
    put8(k.z, v.z, ok.z, starts, run);
    put8(k.w, v.w, ok.w, starts, run);
}

@compute @workgroup_size(WG)
fn scatter8(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
            @builtin(local_invocation_index) t: u32) {
    let n = key_count();
    let tile = tile_index(wid, nwg);
    let n_tiles = ceil_div(n, TILE8);
    if (tile >= n_tiles) {
        return;
    }
    let first = tile * TILE8;
    let base = t * 8u;
    let k0 = load_keys4(first + base);
    let k1 = load_keys4(first + base + 4u);
    let v0 = load_vals4(first + base);
    let v1 = load_vals4(first + base + 4u);
    // Digit t: its keys in this tile start at the global position offsets[i] and the tile-local one
    // `start`; its count is the next scanned entry minus this one (the last entry's successor is n).
    let i = t * n_tiles + tile;
    let o = offsets[i];
    let next = select(n, offsets[i + 1u], i + 1u < 256u * n_tiles);
    sh_off[t] = o - wg_scan(next - o, t).x;
    let m = min(TILE8, n - first);
    let ok0 = valid4(base, m);
    let ok1 = valid4(base + 4u, m);
    // Split 1, by the low nibble, into workgroup memory (keys, then values by the same positions).
    let c = count4(count4(Packed(vec4<u32>(0u), vec4<u32>(0u)), digits4(k0) & vec4<u32>(15u), ok0),
                   digits4(k1) & vec4<u32>(15u), ok1);
    var s = scan_packed(c, t);
    var run = s[0];
    let starts = digit_starts(s[1]);
    split1_4(k0, v0, ok0, starts, &run);
    split1_4(k1, v1, ok1, starts, &run);
    workgroupBarrier();
    let a0 = sh_swap[base];
    let a1 = sh_swap[base + 1u];
    let a2 = sh_swap[base + 2u];
    let a3 = sh_swap[base + 3u];
    let a4 = sh_swap[base + 4u];
    let a5 = sh_swap[base + 5u];
    let a6 = sh_swap[base + 6u];
    let a7 = sh_swap[base + 7u];
    let kk0 = vec4<u32>(a0.x, a1.x, a2.x, a3.x);
    let kk1 = vec4<u32>(a4.x, a5.x, a6.x, a7.x);
    let vv0 = vec4<u32>(a0.y, a1.y, a2.y, a3.y);
    let vv1 = vec4<u32>(a4.y, a5.y, a6.y, a7.y);
    // Split 2, by the high nibble, straight to the global positions.
    let c2 = count4(count4(Packed(vec4<u32>(0u), vec4<u32>(0u)), digits4(kk0) >> vec4<u32>(4u), ok0),
                    digits4(kk1) >> vec4<u32>(4u), ok1);
    s = scan_packed(c2, t);
    run = s[0];
    let starts2 = digit_starts(s[1]);
    put8_4(kk0, vv0, ok0, starts2, &run);
    put8_4(kk1, vv1, ok1, starts2, &run);
}

// Elements i..i+3 of copy_dst (i a multiple of 4) = v, those below n only.
fn copy_store4(i: u32, v: vec4<u32>, n: u32) {
    let a = p.dst_off + i;
    if (i + 4u <= n) {
        if (ALIGNED) {
            copy_dst4[a / 4u] = v;
        } else {
            copy_dst[a] = v.x;
            copy_dst[a + 1u] = v.y;
            copy_dst[a + 2u] = v.z;
            copy_dst[a + 3u] = v.w;
        }
    } else {
        if (i < n) {
            copy_dst[a] = v.x;
        }
        if (i + 1u < n) {
            copy_dst[a + 1u] = v.y;
        }
        if (i + 2u < n) {
            copy_dst[a + 2u] = v.z;
        }
    }
}

@compute @workgroup_size(WG)
fn copy(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) t: u32) {
    let n = key_count();
    let base = tile_index(wid, nwg) * TILE4 + t * 16u;
    if (base >= n) {
        return;
    }
    let x0 = load_keys4(base);
    let x1 = load_keys4(base + 4u);
    let x2 = load_keys4(base + 8u);
    let x3 = load_keys4(base + 12u);
    copy_store4(base, x0, n);
    copy_store4(base + 4u, x1, n);
    copy_store4(base + 8u, x2, n);
    copy_store4(base + 12u, x3, n);
}
