// Top-k of f32 scores (docs/model.md §6.2) by select-then-sort around a compaction and a stable radix
// sort (src/ops/top_k.rs runs them in this order). Every score has a descending order-preserving key:
// NaN first (as torch.topk ranks NaN above every number), then +inf .. -inf; -0.0 and +0.0 share one
// key, as do all NaNs, so they tie (ties go by index). The bin of a key is its top 12 bits.
//   clear:   hist[0..4096] = 0.
//   hist:    tiles of 4096 of the n = min(count[count_off], cap) scores: per-bin counts in workgroup
//            memory, added to hist (nonzero bins only).
//   select:  one workgroup: sel[0] = T, the first bin at which the running count from bin 0 reaches k
//            (4095 when fewer than k scores).
//   flags:   i < n: flags[i] = bin(key(scores[i])) <= T: every member of the top k is a candidate.
//   (compaction: cand[j] = the candidates' indices in increasing order, sel[1] = their number)
//   cands:   j < sel[1]: key_out[j] = key(scores[cand[j]]), idx_out[j] = cand[j].
//   (stable radix sort of (key, idx) on 32 bits: descending scores, ties in index order)
//   gather:  j < k: indices[j] = idx[j], values[j] = scores[idx[j]] for j < sel[1]; past it (a device
//            count below k) indices[j] = 0xFFFFFFFF and values[j] = -inf.
// 256 threads per workgroup; the grid may be split over x, y, z (linear index = x + nx * (y + ny * z)).

const WG: u32 = 256u;

struct Params {
    count_off: u32,
    cap: u32,
    k: u32,
    scores_off: u32,
    indices_off: u32,
    values_off: u32,
    _p0: u32,
    _p1: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
const BINS: u32 = 4096u;
const TILE: u32 = 4096u;

@group(0) @binding(1) var<storage, read> count: array<u32>;
@group(0) @binding(2) var<storage, read> scores: array<f32>;
// clear, hist (bindings 1, 2 as above there).
@group(0) @binding(1) var<storage, read_write> clear_hist: array<u32>;
@group(0) @binding(3) var<storage, read_write> hist: array<atomic<u32>>;
// select.
@group(0) @binding(1) var<storage, read> hist_in: array<u32>;
@group(0) @binding(2) var<storage, read_write> sel_out: array<u32>;
// flags.
@group(0) @binding(3) var<storage, read> sel: array<u32>;
@group(0) @binding(4) var<storage, read_write> flags: array<u32>;
// cands (binding 1 is sel there).
@group(0) @binding(1) var<storage, read> cand_sel: array<u32>;
@group(0) @binding(3) var<storage, read> cand: array<u32>;
@group(0) @binding(4) var<storage, read_write> key_out: array<u32>;
@group(0) @binding(5) var<storage, read_write> idx_out: array<u32>;
// gather (binding 1 is sel there).
@group(0) @binding(3) var<storage, read> sorted_idx: array<u32>;
@group(0) @binding(4) var<storage, read_write> indices: array<u32>;
@group(0) @binding(5) var<storage, read_write> values: array<f32>;

var<workgroup> wg_hist: array<atomic<u32>, 4096>;
var<workgroup> wg_sums: array<u32, 256>;

fn linear_id(wid: vec3<u32>, nwg: vec3<u32>, t: u32) -> u32 {
    return (wid.x + nwg.x * (wid.y + nwg.y * wid.z)) * WG + t;
}

fn desc_key(x: f32) -> u32 {
    var b = bitcast<u32>(x);
    if ((b & 0x7fffffffu) > 0x7f800000u) {
        return 0u;
    }
    if (b == 0x80000000u) {
        b = 0u;
    }
    // Ascending: flip negatives entirely, set the sign of positives; descending is its complement.
    return ~select(b | 0x80000000u, ~b, (b & 0x80000000u) != 0u);
}

fn bin_of(x: f32) -> u32 {
    return desc_key(x) >> 20u;
}

@compute @workgroup_size(WG)
fn clear(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
         @builtin(local_invocation_index) t: u32) {
    let i = linear_id(wid, nwg, t);
    if (i < BINS + 0u * p.k) {
        clear_hist[i] = 0u;
    }
}

@compute @workgroup_size(WG)
fn hist_main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) t: u32) {
    for (var b = t; b < BINS; b += WG) {
        atomicStore(&wg_hist[b], 0u);
    }
    workgroupBarrier();
    let n = min(count[p.count_off], p.cap);
    let base = (wid.x + nwg.x * (wid.y + nwg.y * wid.z)) * TILE;
    for (var e = t; e < TILE; e += WG) {
        if (base + e < n) {
            atomicAdd(&wg_hist[bin_of(scores[p.scores_off + base + e])], 1u);
        }
    }
    workgroupBarrier();
    for (var b = t; b < BINS; b += WG) {
        let c = atomicLoad(&wg_hist[b]);
        if (c != 0u) {
            atomicAdd(&hist[b], c);
        }
    }
}

@compute @workgroup_size(WG)
fn select_main(@builtin(local_invocation_index) t: u32) {
    // Thread t owns bins 16t .. 16t + 15.
    var own = 0u;
    for (var b = 0u; b < 16u; b++) {
        own += hist_in[16u * t + b];
    }
    wg_sums[t] = own;
    workgroupBarrier();
    // Inclusive Hillis-Steele scan of the 256 sums.
    for (var d = 1u; d < WG; d *= 2u) {
        var add = 0u;
        if (t >= d) {
            add = wg_sums[t - d];
        }
        workgroupBarrier();
        wg_sums[t] += add;
        workgroupBarrier();
    }
    let incl = wg_sums[t];
    let excl = incl - own;
    if (t == WG - 1u && incl < p.k) {
        sel_out[0] = BINS - 1u;
    }
    if (excl < p.k && incl >= p.k) {
        var run = excl;
        var bin = 16u * t;
        for (var b = 0u; b < 16u; b++) {
            run += hist_in[16u * t + b];
            if (run >= p.k) {
                bin = 16u * t + b;
                break;
            }
        }
        sel_out[0] = bin;
    }
}

@compute @workgroup_size(WG)
fn flags_main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
              @builtin(local_invocation_index) t: u32) {
    let i = linear_id(wid, nwg, t);
    if (i >= min(count[p.count_off], p.cap)) {
        return;
    }
    flags[i] = select(0u, 1u, bin_of(scores[p.scores_off + i]) <= sel[0]);
}

@compute @workgroup_size(WG)
fn cands(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
         @builtin(local_invocation_index) t: u32) {
    let j = linear_id(wid, nwg, t);
    if (j >= min(cand_sel[1], p.cap)) {
        return;
    }
    let i = cand[j];
    key_out[j] = desc_key(scores[p.scores_off + i]);
    idx_out[j] = i;
}

@compute @workgroup_size(WG)
fn gather(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) t: u32) {
    let j = linear_id(wid, nwg, t);
    if (j >= p.k) {
        return;
    }
    var i = 0xFFFFFFFFu;
    var v = bitcast<f32>(0xff800000u);
    if (j < min(cand_sel[1], p.cap)) {
        i = sorted_idx[j];
        v = scores[p.scores_off + i];
    }
    indices[p.indices_off + j] = i;
    values[p.values_off + j] = v;
}
