// SVDB dilation (docs/model.md §4.4): every BEV cell whose foreground probability passes the threshold
// and holds no voxel yet becomes a new voxel (0, 0, y, x) with the learned feature add[C], appended after
// the n0 = min(count[count_off], cap) existing voxels in raster order (y * X + x, as the original's
// torch.nonzero). Kernels, in order (src/ops/svdb_dilate.rs):
//   clear:   occ[cell] = 0 for cell < Y*X; stats = 0 (thread 0).
//   mark:    existing voxel r < n0: occ[y*X + x] = 1 (every writer stores the same value); voxels off the
//            (b = 0, z = 0, in-grid) plane count in stats[4].
//   flags:   cell < Y*X: fg = logit >= bound, where the host found bound as the least f32 whose f32
//            sigmoid 1 / (1 + exp(-x)) (correctly rounded exp) exceeds float32(fg_thr): the same decision
//            as PyTorch's sigmoid-then-compare on every device, whatever its exp (NaN: not foreground);
//            fg_mask[cell] = fg; flags[cell] = fg and not occupied; fg cells count in stats[2].
//   (compaction of the flags: new_cells[j] = j-th flagged cell, stats[1] = their number)
//   append:  thread (j, c), j < added, c < C: row n0 + j < cap gets coords (0, 0, y, x) (at c = 0) and
//            features[row * C + c] = add[c]; rows past cap are not written.
//   finish:  thread 0: stats[0] = min(n0 + added, cap) (the new count), stats[3] = the new voxels that did
//            not fit.
// 256 threads per workgroup; the grid may be split over x, y, z (linear index = x + nx * (y + ny * z)).

const WG: u32 = 256u;

struct Params {
    count_off: u32,
    cap: u32,
    channels: u32,
    ny: u32,
    nx: u32,
    coords_off: u32,
    feat_off: u32,
    bound: f32,
    logits_off: u32,
    add_off: u32,
    _p0: u32,
    _p1: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read_write> stats: array<atomic<u32>>;
@group(0) @binding(2) var<storage, read_write> occ: array<u32>;
// mark.
@group(0) @binding(3) var<storage, read> count: array<u32>;
@group(0) @binding(4) var<storage, read> coords_in: array<i32>;
// flags.
@group(0) @binding(3) var<storage, read> logits: array<f32>;
@group(0) @binding(4) var<storage, read_write> fg_mask: array<u32>;
@group(0) @binding(5) var<storage, read_write> flags: array<u32>;
// append (binding 2 is the new cells there).
@group(0) @binding(2) var<storage, read> new_cells: array<u32>;
@group(0) @binding(3) var<storage, read> append_count: array<u32>;
@group(0) @binding(4) var<storage, read> add: array<f32>;
@group(0) @binding(5) var<storage, read_write> coords: array<i32>;
@group(0) @binding(6) var<storage, read_write> features: array<f32>;
// finish.
@group(0) @binding(2) var<storage, read> finish_count: array<u32>;

fn linear_id(wid: vec3<u32>, nwg: vec3<u32>, t: u32) -> u32 {
    return (wid.x + nwg.x * (wid.y + nwg.y * wid.z)) * WG + t;
}

@compute @workgroup_size(WG)
fn clear(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
         @builtin(local_invocation_index) t: u32) {
    let i = linear_id(wid, nwg, t);
    if (i < p.ny * p.nx) {
        occ[i] = 0u;
    }
    if (i < 5u) {
        atomicStore(&stats[i], 0u);
    }
}

@compute @workgroup_size(WG)
fn mark(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) t: u32) {
    let r = linear_id(wid, nwg, t);
    if (r >= min(count[p.count_off], p.cap)) {
        return;
    }
    let a = p.coords_off + 4u * r;
    let b = coords_in[a];
    let z = coords_in[a + 1u];
    let y = coords_in[a + 2u];
    let x = coords_in[a + 3u];
    if (b != 0 || z != 0 || y < 0 || x < 0 || u32(y) >= p.ny || u32(x) >= p.nx) {
        atomicAdd(&stats[4], 1u);
        return;
    }
    occ[u32(y) * p.nx + u32(x)] = 1u;
}

@compute @workgroup_size(WG)
fn flags_main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
              @builtin(local_invocation_index) t: u32) {
    let cell = linear_id(wid, nwg, t);
    if (cell >= p.ny * p.nx) {
        return;
    }
    let fg = logits[p.logits_off + cell] >= p.bound;
    if (fg) {
        atomicAdd(&stats[2], 1u);
    }
    fg_mask[cell] = select(0u, 1u, fg);
    flags[cell] = select(0u, 1u, fg && occ[cell] == 0u);
}

@compute @workgroup_size(WG)
fn append(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) t: u32) {
    let i = linear_id(wid, nwg, t);
    let j = i / p.channels;
    let c = i % p.channels;
    if (j >= atomicLoad(&stats[1])) {
        return;
    }
    let row = min(append_count[p.count_off], p.cap) + j;
    if (row >= p.cap) {
        return;
    }
    let cell = new_cells[j];
    if (c == 0u) {
        let a = p.coords_off + 4u * row;
        coords[a] = 0;
        coords[a + 1u] = 0;
        coords[a + 2u] = i32(cell / p.nx);
        coords[a + 3u] = i32(cell % p.nx);
    }
    features[p.feat_off + row * p.channels + c] = add[p.add_off + c];
}

@compute @workgroup_size(WG)
fn finish(@builtin(local_invocation_index) t: u32) {
    if (t != 0u) {
        return;
    }
    let n0 = min(finish_count[p.count_off], p.cap);
    let total = n0 + atomicLoad(&stats[1]);
    let kept = min(total, p.cap);
    atomicStore(&stats[0], kept);
    atomicStore(&stats[3], total - kept);
}
