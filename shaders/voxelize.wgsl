// Hard voxelization with the mean VFE (docs/model.md §3.1-3.2), the kernels around two radix sorts
// and a compaction (src/ops/voxelize.rs runs them in this order):
//   clear:   stats[0..STATS] = 0.
//   keys:    point i < n (points [cap, F] f32 from pts_off, x y z first): key[i] = linear voxel key
//            (z * gy + y) * gx + x, or invalid_key (= gx*gy*gz, sorts last) when any of its F features
//            is not finite (stats[2]; a NaN intensity would poison its voxel's mean), outside the open range min < p < max, or floor((p - min) / size) is outside
//            the grid (both stats[3]); kept points count in stats[1]. idx[i] = i.
//   (stable radix sort of (key, idx): points grouped by voxel, in input order within a voxel)
//   heads:   flag[j] = 1 where sorted key j starts a voxel (valid and differs from key j - 1).
//   (compaction: seg_start[s] = position of voxel s's first sorted point; stats[7] = distinct voxels M)
//   firsts:  s < M: first[s] = idx[seg_start[s]] (its first point in input order); seg[s] = s.
//   (stable radix sort of (first, seg): voxels in order of first appearance)
//   voxels:  v < M, voxel seg[v] with points idx[start .. end) (end: the next voxel's start, or the kept
//            point count): v < max_voxels writes coords[v] = (0, z, y, x) i32, num[v] = min(size, max_points)
//            and features[v] = f32 mean of its first max_points points' F features (summed in input
//            order), and counts size - max_points in stats[6] when positive; v >= max_voxels adds its
//            size to stats[5].
//   finish:  v < max_voxels: stats[0] = min(M, max_voxels), stats[4] = M - stats[0] (thread 0), and rows
//            v >= stats[0] are zeroed.
// Counts are read on the GPU (count[count_off] clamped to cap); grids past the end return at once.
// 256 threads per workgroup; the grid may be split over x, y, z (linear index = x + nx * (y + ny * z)).

const WG: u32 = 256u;
const STATS: u32 = 8u;
// Features per point (the launcher sets it; p.features holds the same value).
override F: u32 = 5u;

struct Params {
    count_off: u32,
    cap: u32,
    features: u32,
    max_points: u32,
    max_voxels: u32,
    gx: u32,
    gy: u32,
    gz: u32,
    invalid_key: u32,
    pts_off: u32,
    _p0: u32,
    _p1: u32,
    range_min: vec4<f32>,
    range_max: vec4<f32>,
    voxel_size: vec4<f32>,
}

@group(0) @binding(0) var<uniform> p: Params;
// clear, keys, voxels, finish: the counters.
@group(0) @binding(1) var<storage, read_write> stats: array<atomic<u32>>;
// keys.
@group(0) @binding(2) var<storage, read> count: array<u32>;
@group(0) @binding(3) var<storage, read> points: array<f32>;
@group(0) @binding(4) var<storage, read_write> key_out: array<u32>;
@group(0) @binding(5) var<storage, read_write> idx_out: array<u32>;
// heads (binding 1 is the count there).
@group(0) @binding(1) var<storage, read> head_count: array<u32>;
@group(0) @binding(2) var<storage, read> sorted_keys: array<u32>;
@group(0) @binding(3) var<storage, read_write> flags: array<u32>;
// firsts (binding 1: M, the distinct voxels).
@group(0) @binding(1) var<storage, read> seg_count: array<u32>;
@group(0) @binding(2) var<storage, read> seg_start: array<u32>;
@group(0) @binding(3) var<storage, read> sorted_idx: array<u32>;
@group(0) @binding(4) var<storage, read_write> first_out: array<u32>;
@group(0) @binding(5) var<storage, read_write> seg_out: array<u32>;
// voxels (binding 1: stats, read for M and the kept points; 2, 3 as firsts; 4: the voxel order; 9: the sorted keys).
@group(0) @binding(4) var<storage, read> order: array<u32>;
@group(0) @binding(5) var<storage, read> vox_points: array<f32>;
@group(0) @binding(6) var<storage, read_write> coords: array<i32>;
@group(0) @binding(7) var<storage, read_write> features: array<f32>;
@group(0) @binding(8) var<storage, read_write> num_points: array<u32>;
@group(0) @binding(9) var<storage, read> vox_keys: array<u32>;
// finish: zeroes the padding rows (bindings 2..4).
@group(0) @binding(2) var<storage, read_write> pad_coords: array<i32>;
@group(0) @binding(3) var<storage, read_write> pad_features: array<f32>;
@group(0) @binding(4) var<storage, read_write> pad_num: array<u32>;

var<workgroup> wg_counts: array<atomic<u32>, 3>;

fn linear_id(wid: vec3<u32>, nwg: vec3<u32>, t: u32) -> u32 {
    return (wid.x + nwg.x * (wid.y + nwg.y * wid.z)) * WG + t;
}

// Feature f of the point at a, or 0 past F (F is a pipeline constant: the branch folds away).
fn feature(a: u32, f: u32) -> f32 {
    if (f < F) {
        return vox_points[a + f];
    }
    return 0.0;
}

fn finite(v: f32) -> bool {
    // A bit test: comparisons of NaN may be folded away by the compiler.
    return (bitcast<u32>(v) & 0x7f800000u) != 0x7f800000u;
}

@compute @workgroup_size(WG)
fn clear(@builtin(local_invocation_index) t: u32) {
    // (reads p so that the auto layout has the uniform at binding 0, like every entry point)
    if (t < STATS + 0u * p.cap) {
        atomicStore(&stats[t], 0u);
    }
}

@compute @workgroup_size(WG)
fn keys(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) t: u32) {
    if (t < 3u) {
        atomicStore(&wg_counts[t], 0u);
    }
    workgroupBarrier();
    let i = linear_id(wid, nwg, t);
    let n = min(count[p.count_off], p.cap);
    if (i < n) {
        let a = p.pts_off + i * p.features;
        let q = vec3<f32>(points[a], points[a + 1u], points[a + 2u]);
        var all_finite = true;
        for (var f = 0u; f < F; f++) {
            all_finite = all_finite && finite(points[a + f]);
        }
        var key = p.invalid_key;
        if (!all_finite) {
            atomicAdd(&wg_counts[1], 1u);
        } else {
            let inside = all(q > p.range_min.xyz) && all(q < p.range_max.xyz);
            let c = floor((q - p.range_min.xyz) / p.voxel_size.xyz);
            let g = vec3<f32>(f32(p.gx), f32(p.gy), f32(p.gz));
            if (inside && all(c >= vec3<f32>(0.0)) && all(c < g)) {
                let v = vec3<u32>(c);
                key = (v.z * p.gy + v.y) * p.gx + v.x;
                atomicAdd(&wg_counts[0], 1u);
            } else {
                atomicAdd(&wg_counts[2], 1u);
            }
        }
        key_out[i] = key;
        idx_out[i] = i;
    }
    workgroupBarrier();
    if (t < 3u) {
        let c = atomicLoad(&wg_counts[t]);
        if (c != 0u) {
            atomicAdd(&stats[1u + t], c);
        }
    }
}

@compute @workgroup_size(WG)
fn heads(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
         @builtin(local_invocation_index) t: u32) {
    let j = linear_id(wid, nwg, t);
    let n = min(head_count[p.count_off], p.cap);
    if (j >= n) {
        return;
    }
    let k = sorted_keys[j];
    var head = k != p.invalid_key;
    if (j > 0u) {
        head = head && sorted_keys[j - 1u] != k;
    }
    flags[j] = select(0u, 1u, head);
}

@compute @workgroup_size(WG)
fn firsts(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) t: u32) {
    let s = linear_id(wid, nwg, t);
    if (s >= min(seg_count[7], p.cap)) {
        return;
    }
    first_out[s] = sorted_idx[seg_start[s]];
    seg_out[s] = s;
}

var<workgroup> wg_m: u32;
var<workgroup> wg_end: u32;

// Reads the distinct voxels M and the kept points into workgroup memory (one atomic load each per
// workgroup: llvmpipe runs every atomic as a loop over the lanes) and clears the workgroup counters.
fn load_counts(t: u32) {
    if (t == 0u) {
        wg_m = min(atomicLoad(&stats[7]), p.cap);
        wg_end = atomicLoad(&stats[1]);
    }
    if (t < 3u) {
        atomicStore(&wg_counts[t], 0u);
    }
    workgroupBarrier();
}

@compute @workgroup_size(WG)
fn voxels(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) t: u32) {
    load_counts(t);
    let v = linear_id(wid, nwg, t);
    let m = wg_m;
    if (v < m) {
        let c = voxel(v, m, wg_end);
        if (c.x != 0u) {
            atomicAdd(&wg_counts[0], c.x);
        }
        if (c.y != 0u) {
            atomicAdd(&wg_counts[1], c.y);
        }
    }
    workgroupBarrier();
    if (t < 2u) {
        let c = atomicLoad(&wg_counts[t]);
        if (c != 0u) {
            atomicAdd(&stats[5u + t], c);
        }
    }
}

// Writes voxel v < m (points up to `end_all` for the last); returns (points dropped with the voxel,
// points beyond max_points).
fn voxel(v: u32, m: u32, end_all: u32) -> vec2<u32> {
    let s = order[v];
    let start = seg_start[s];
    var end = end_all;
    if (s + 1u < m) {
        end = seg_start[s + 1u];
    }
    let size = end - start;
    if (v >= p.max_voxels) {
        return vec2<u32>(size, 0u);
    }
    let np = min(size, p.max_points);
    // The voxel's coordinates from its key.
    let key = vox_keys[start];
    let c = vec3<i32>(vec3<u32>(key % p.gx, (key / p.gx) % p.gy, key / (p.gx * p.gy)));
    coords[4u * v] = 0;
    coords[4u * v + 1u] = c.z;
    coords[4u * v + 2u] = c.y;
    coords[4u * v + 3u] = c.x;
    num_points[v] = np;
    let inv = f32(np);
    if (F <= 8u) {
        // Up to 8 features: accumulate in two vec4s (one pass over the points, no private array).
        var s0 = vec4<f32>(0.0);
        var s1 = vec4<f32>(0.0);
        for (var k = 0u; k < np; k++) {
            let a = p.pts_off + sorted_idx[start + k] * F;
            s0 += vec4<f32>(vox_points[a], vox_points[a + 1u], vox_points[a + 2u], feature(a, 3u));
            s1 += vec4<f32>(feature(a, 4u), feature(a, 5u), feature(a, 6u), feature(a, 7u));
        }
        // Constant component indices (a dynamically indexed vector spills on llvmpipe).
        let o = v * F;
        let m0 = s0 / inv;
        let m1 = s1 / inv;
        features[o] = m0.x;
        features[o + 1u] = m0.y;
        features[o + 2u] = m0.z;
        if (F > 3u) {
            features[o + 3u] = m0.w;
        }
        if (F > 4u) {
            features[o + 4u] = m1.x;
        }
        if (F > 5u) {
            features[o + 5u] = m1.y;
        }
        if (F > 6u) {
            features[o + 6u] = m1.z;
        }
        if (F > 7u) {
            features[o + 7u] = m1.w;
        }
    } else {
        for (var f = 0u; f < F; f++) {
            var sum = 0.0;
            for (var k = 0u; k < np; k++) {
                sum += vox_points[p.pts_off + sorted_idx[start + k] * F + f];
            }
            features[v * F + f] = sum / inv;
        }
    }
    return vec2<u32>(0u, size - np);
}

@compute @workgroup_size(WG)
fn finish(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) t: u32) {
    load_counts(t);
    let v = linear_id(wid, nwg, t);
    let m = wg_m;
    let kept = min(m, p.max_voxels);
    if (v == 0u) {
        atomicStore(&stats[0], kept);
        atomicStore(&stats[4], m - kept);
    }
    if (v < kept || v >= p.max_voxels) {
        return;
    }
    for (var c = 0u; c < 4u; c++) {
        pad_coords[4u * v + c] = 0;
    }
    for (var f = 0u; f < p.features; f++) {
        pad_features[v * p.features + f] = 0.0;
    }
    pad_num[v] = 0u;
}
