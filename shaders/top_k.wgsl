// Top-k of f32 scores (ARCHITECTURE.md §6.2) around a stable radix sort (src/ops/top_k.rs):
//   keys:    i < n = min(count[count_off], cap): key[i] = descending order-preserving key of scores[i]
//            (NaN first, as torch.topk ranks NaN above every number, then +inf .. -inf; -0.0 and +0.0 and
//            all NaNs each share one key, so they tie), idx[i] = i.
//   (stable radix sort of (key, idx) on 32 bits: descending scores, ties in index order)
//   gather:  j < k: indices[j] = idx[j], values[j] = scores[idx[j]] for j < n; past n (a device count
//            below k) indices[j] = 0xFFFFFFFF and values[j] = -inf.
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
@group(0) @binding(1) var<storage, read> count: array<u32>;
@group(0) @binding(2) var<storage, read> scores: array<f32>;
// keys.
@group(0) @binding(3) var<storage, read_write> key_out: array<u32>;
@group(0) @binding(4) var<storage, read_write> idx_out: array<u32>;
// gather.
@group(0) @binding(3) var<storage, read> sorted_idx: array<u32>;
@group(0) @binding(4) var<storage, read_write> indices: array<u32>;
@group(0) @binding(5) var<storage, read_write> values: array<f32>;

fn linear_id(wid: vec3<u32>, nwg: vec3<u32>, t: u32) -> u32 {
    return (wid.x + nwg.x * (wid.y + nwg.y * wid.z)) * WG + t;
}

@compute @workgroup_size(WG)
fn keys(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) t: u32) {
    let i = linear_id(wid, nwg, t);
    if (i >= min(count[p.count_off], p.cap)) {
        return;
    }
    var b = bitcast<u32>(scores[p.scores_off + i]);
    var key: u32;
    if ((b & 0x7fffffffu) > 0x7f800000u) {
        key = 0u;
    } else {
        if (b == 0x80000000u) {
            b = 0u;
        }
        // Ascending: flip negatives entirely, set the sign of positives; descending is its complement.
        key = ~select(b | 0x80000000u, ~b, (b & 0x80000000u) != 0u);
    }
    key_out[i] = key;
    idx_out[i] = i;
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
    if (j < min(count[p.count_off], p.cap)) {
        i = sorted_idx[j];
        v = scores[p.scores_off + i];
    }
    indices[p.indices_off + j] = i;
    values[p.values_off + j] = v;
}
