// Neighbour maps of sparse 3-D convolutions (spconv 2.x semantics), batch 1. Sites are rows of
// coords [cap, 4] i32 = (b, z, y, x) with b = 0; a site's key is the linearised z*H*W + y*W + x of
// its grid (a site outside its grid, or with b != 0, gets the key EMPTY and takes part in nothing).
// Output site o and kernel tap t = (tz*kh + ty)*kw + tx read input position o*stride - pad + (tz, ty, tx)
// (a submanifold convolution is stride 1, pad = kernel/2, output sites = input sites).
//   keys:       for i < n_in:        in_keys[i] = key of input site i (input grid), in_vals[i] = i.
//   candidates: for i < n_in * m:    cand[i] = key (output grid) of the j-th output whose window holds
//               input site s (i = s*m + j; j = (jz*my + jy)*mx + jx, m = mz*my*mx, m_a = ceil(k_a/s_a)
//               the most outputs one input reaches along axis a), or EMPTY where that output is none.
//   unique_flags: for i < n_in * m:    flags[i] = 1 where the sorted cand[i] != EMPTY and differs from cand[i-1].
//   count_sites (one invocation): mode 2: counts[3] = n_in * m (the candidates); mode 0 (submanifold) /
//               1 (strided): counts[0] = n_out (n_in / min(kept, cap_out)), counts[1] = n_out * kvol,
//               counts[2] = the outputs dropped past cap_out, counts[8 + c] = n_out - min(n_out, c * chunk_rows)
//               for the n_chunks row chunks c (the rows of chunk c and after, see sparse_conv.wgsl).
//   decode:     for o < n_out:       out_coords[o] = (0, z, y, x) of uniq[o].
//   taps:       for i < n_out*kvol:  queries[i] = key (input grid) that output o = i / kvol reads at tap
//               t = i % kvol, or EMPTY outside the input grid (the hash lookup then maps keys to rows).
//   tap_masks:  for o < n_out:       row_masks[o] = bit t set where nbr[o, t] is not EMPTY (kvol <= 32), row_ids[o] = o,
//               counts[4] += the set bits (the map's non-empty (output, tap) pairs; count_sites zeroes it);
//               with n_chunks > 1 the key's bits from kvol up hold the row's chunk o / chunk_rows.
//   (the rows are then sorted by key, stably: row_ids becomes the tap-sorted order, each chunk's rows
//   staying in the chunk's own row range, see sparse_conv.wgsl)
//   sorted_rows: for i < n_out*kvol: plan[i] = nbr[row_ids[r], t] (r = i / kvol, t = i % kvol) and
//               plan[perm_off + r] = row_ids[r]: the neighbours in tap-sorted order and each sorted row's site.
//   tile_masks: for j < ceil(n_out / 64): plan[masks_off + j] = OR of row_masks[64j .. 64j + 64] (sorted, < n_out)
//               without the chunk bits.
// n_in = min(count[count_off], cap_in), kept = uniq_count[0]. One invocation per element, 256 per workgroup,
// the grid split over x, y, z (linear index = x + nx * 256 * (y + ny * z)).

const EMPTY: u32 = 0xFFFFFFFFu;

struct MapParams {
    count_off: u32, cap_in: u32, cap_out: u32, kvol: u32,
    in_d: u32, in_h: u32, in_w: u32, coords_off: u32,
    out_d: u32, out_h: u32, out_w: u32, mode: u32,
    kd: u32, kh: u32, kw: u32, m: u32,
    sd: u32, sh: u32, sw: u32, my: u32,
    pd: u32, ph: u32, pw: u32, mx: u32,
    perm_off: u32, masks_off: u32, chunk_rows: u32, n_chunks: u32,
}

@group(0) @binding(0) var<uniform> p: MapParams;
@group(0) @binding(1) var<storage, read> count: array<u32>;
// keys, candidates, queries.
@group(0) @binding(2) var<storage, read> coords: array<i32>;
// keys.
@group(0) @binding(3) var<storage, read_write> in_keys: array<u32>;
@group(0) @binding(4) var<storage, read_write> in_vals: array<u32>;
// candidates.
@group(0) @binding(3) var<storage, read_write> cand: array<u32>;
// flags.
@group(0) @binding(2) var<storage, read> sorted: array<u32>;
@group(0) @binding(3) var<storage, read_write> flags: array<u32>;
// counts.
@group(0) @binding(2) var<storage, read> uniq_count: array<u32>;
@group(0) @binding(3) var<storage, read_write> counts: array<u32>;
// decode (count = counts).
@group(0) @binding(2) var<storage, read> uniq: array<u32>;
@group(0) @binding(3) var<storage, read_write> out_coords: array<i32>;
// taps (count = counts).
@group(0) @binding(3) var<storage, read_write> queries: array<u32>;
// tap_masks (its counts the map's whole counts, read and added to), sorted_rows (count = counts).
@group(0) @binding(1) var<storage, read_write> map_counts: array<atomic<u32>>;
@group(0) @binding(2) var<storage, read> nbr: array<u32>;
@group(0) @binding(3) var<storage, read_write> row_masks: array<u32>;
@group(0) @binding(4) var<storage, read_write> row_ids: array<u32>;
@group(0) @binding(3) var<storage, read_write> plan: array<u32>;
@group(0) @binding(4) var<storage, read> sorted_ids: array<u32>;
// tile_masks.
@group(0) @binding(2) var<storage, read> sorted_masks: array<u32>;

var<workgroup> wg_pairs: atomic<u32>;

fn index(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + nwg.x * 256u * (gid.y + nwg.y * gid.z);
}

fn n_in() -> u32 {
    return min(count[p.count_off], p.cap_in);
}

// (z, y, x) of site i, or x = -1 when it lies outside the grid (d, h, w) or in another batch.
fn site(i: u32, d: u32, h: u32, w: u32) -> vec3<i32> {
    let c = p.coords_off + 4u * i;
    let b = coords[c];
    let v = vec3<i32>(coords[c + 1u], coords[c + 2u], coords[c + 3u]);
    let inside = b == 0 && all(v >= vec3<i32>(0)) && all(vec3<u32>(v) < vec3<u32>(d, h, w));
    return select(vec3<i32>(0, 0, -1), v, inside);
}

@compute @workgroup_size(256)
fn keys(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = index(gid, nwg);
    if (i >= n_in()) {
        return;
    }
    let v = site(i, p.in_d, p.in_h, p.in_w);
    in_keys[i] = select((u32(v.x) * p.in_h + u32(v.y)) * p.in_w + u32(v.z), EMPTY, v.z < 0);
    in_vals[i] = i;
}

@compute @workgroup_size(256)
fn candidates(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = index(gid, nwg);
    if (i >= n_in() * p.m) {
        return;
    }
    let s = i / p.m;
    let j = i - s * p.m;
    let jv = vec3<u32>(j / (p.my * p.mx), (j / p.mx) % p.my, j % p.mx);
    let v = site(s, p.in_d, p.in_h, p.in_w);
    // Along each axis the outputs reaching c are o = (c + pad - k) / stride for taps k that divide
    // evenly: counting down from the largest, o = floor((c + pad) / stride) - j, tap (c + pad) - o*stride.
    let c = vec3<u32>(max(v, vec3<i32>(0))) + vec3<u32>(p.pd, p.ph, p.pw);
    let st = vec3<u32>(p.sd, p.sh, p.sw);
    let top = c / st;
    let o = top - jv;
    let tap = c - o * st;
    let ok = v.z >= 0 && all(jv <= top) && all(tap < vec3<u32>(p.kd, p.kh, p.kw))
        && all(o < vec3<u32>(p.out_d, p.out_h, p.out_w));
    cand[i] = select(EMPTY, (o.x * p.out_h + o.y) * p.out_w + o.z, ok);
}

@compute @workgroup_size(256)
fn unique_flags(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = index(gid, nwg);
    if (i >= n_in() * p.m) {
        return;
    }
    let k = sorted[i];
    var first = k != EMPTY;
    if (i > 0u) {
        first = first && sorted[i - 1u] != k;
    }
    flags[i] = u32(first);
}

@compute @workgroup_size(1)
fn count_sites() {
    let n = n_in();
    if (p.mode == 2u) {
        counts[3] = n * p.m;
        return;
    }
    var n_out = n;
    var dropped = 0u;
    if (p.mode == 1u) {
        let kept = uniq_count[0];
        n_out = min(kept, p.cap_out);
        dropped = kept - n_out;
    }
    counts[0] = n_out;
    counts[1] = n_out * p.kvol;
    counts[2] = dropped;
    counts[4] = 0u;
    for (var c = 0u; c < p.n_chunks; c++) {
        counts[8u + c] = n_out - min(n_out, c * p.chunk_rows);
    }
}

@compute @workgroup_size(256)
fn decode(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let o = index(gid, nwg);
    if (o >= min(count[p.count_off], p.cap_out)) {
        return;
    }
    let k = uniq[o];
    let hw = p.out_h * p.out_w;
    let z = k / hw;
    let y = (k - z * hw) / p.out_w;
    let c = 4u * o;
    out_coords[c] = 0;
    out_coords[c + 1u] = i32(z);
    out_coords[c + 2u] = i32(y);
    out_coords[c + 3u] = i32(k - z * hw - y * p.out_w);
}

@compute @workgroup_size(256)
fn taps(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = index(gid, nwg);
    if (i >= min(count[p.count_off], p.cap_out) * p.kvol) {
        return;
    }
    let o = i / p.kvol;
    let t = i - o * p.kvol;
    let tv = vec3<i32>(vec3<u32>(t / (p.kh * p.kw), (t / p.kw) % p.kh, t % p.kw));
    let v = site(o, p.out_d, p.out_h, p.out_w);
    let q = v * vec3<i32>(vec3<u32>(p.sd, p.sh, p.sw)) - vec3<i32>(vec3<u32>(p.pd, p.ph, p.pw)) + tv;
    let inside = v.z >= 0 && all(q >= vec3<i32>(0)) && all(vec3<u32>(q) < vec3<u32>(p.in_d, p.in_h, p.in_w));
    queries[i] = select(EMPTY, (u32(q.x) * p.in_h + u32(q.y)) * p.in_w + u32(q.z), inside);
}

fn n_out() -> u32 {
    return min(count[p.count_off], p.cap_out);
}

@compute @workgroup_size(256)
fn tap_masks(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
             @builtin(local_invocation_index) l: u32) {
    let o = index(gid, nwg);
    if (l == 0u) {
        atomicStore(&wg_pairs, 0u);
    }
    workgroupBarrier();
    if (o < min(atomicLoad(&map_counts[0]), p.cap_out)) {
        var mask = 0u;
        for (var t = 0u; t < p.kvol; t++) {
            mask |= select(0u, 1u << t, nbr[o * p.kvol + t] != EMPTY);
        }
        atomicAdd(&wg_pairs, countOneBits(mask));
        if (p.n_chunks > 1u) {
            mask |= (o / p.chunk_rows) << p.kvol;
        }
        row_masks[o] = mask;
        row_ids[o] = o;
    }
    workgroupBarrier();
    if (l == 0u) {
        atomicAdd(&map_counts[4], atomicLoad(&wg_pairs));
    }
}

@compute @workgroup_size(256)
fn sorted_rows(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = index(gid, nwg);
    if (i >= n_out() * p.kvol) {
        return;
    }
    let r = i / p.kvol;
    let t = i - r * p.kvol;
    let o = sorted_ids[r];
    plan[i] = nbr[o * p.kvol + t];
    if (t == 0u) {
        plan[p.perm_off + r] = o;
    }
}

@compute @workgroup_size(256)
fn tile_masks(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let j = index(gid, nwg);
    let n = n_out();
    if (j >= (n + 63u) / 64u) {
        return;
    }
    var mask = 0u;
    for (var r = 64u * j; r < min(64u * j + 64u, n); r++) {
        mask |= sorted_masks[r];
    }
    if (p.kvol < 32u) {
        mask &= (1u << p.kvol) - 1u;
    }
    plan[p.masks_off + j] = mask;
}
