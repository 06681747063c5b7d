// Sparse -> dense BEV scatter (docs/model.md §4.1, §4.6): rows [cap, C] f32 at coords [cap, 4] i32
// (b, z, y, x) -> dense [C, Y, X] f32, zero where no row lands. n = min(count[count_off], cap) rows.
//   clear:   dense[dense_off + i] = 0 for i < C*Y*X; occ[y*X + x] = 0xFFFFFFFF; stats = 0 (thread 0).
//   occupy:  row r < n at a valid coord (b = 0, z = 0, 0 <= y < Y, 0 <= x < X): occ[cell] = atomicMin(r),
//            so the lowest row wins a cell; rows with invalid coords count in stats[0] and write nothing.
//   scatter: thread (r, c), r < n, c < C: the cell's winning row writes dense[c*Y*X + cell] = rows[r*C + c];
//            the losers (duplicate coords) count in stats[1] (once per row, at c = 0).
// The result is deterministic whatever the invocation order. 256 threads per workgroup; the grid may be
// split over x, y, z (linear index = x + nx * (y + ny * z)).

const WG: u32 = 256u;
const EMPTY: u32 = 0xFFFFFFFFu;

struct Params {
    count_off: u32,
    cap: u32,
    channels: u32,
    ny: u32,
    nx: u32,
    rows_off: u32,
    coords_off: u32,
    dense_off: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read_write> occ: array<atomic<u32>>;
@group(0) @binding(2) var<storage, read_write> stats: array<atomic<u32>>;
// clear.
@group(0) @binding(3) var<storage, read_write> dense_out: array<f32>;
// occupy, scatter.
@group(0) @binding(3) var<storage, read> count: array<u32>;
@group(0) @binding(4) var<storage, read> coords: array<i32>;
// scatter.
@group(0) @binding(5) var<storage, read> rows: array<f32>;
@group(0) @binding(6) var<storage, read_write> dense: array<f32>;

fn linear_id(wid: vec3<u32>, nwg: vec3<u32>, t: u32) -> u32 {
    return (wid.x + nwg.x * (wid.y + nwg.y * wid.z)) * WG + t;
}

// The cell of row r, or EMPTY for coordinates off the (b = 0, z = 0) plane.
fn cell_of(r: u32) -> u32 {
    let a = p.coords_off + 4u * r;
    let b = coords[a];
    let z = coords[a + 1u];
    let y = coords[a + 2u];
    let x = coords[a + 3u];
    if (b != 0 || z != 0 || y < 0 || x < 0 || u32(y) >= p.ny || u32(x) >= p.nx) {
        return EMPTY;
    }
    return u32(y) * p.nx + u32(x);
}

@compute @workgroup_size(WG)
fn clear(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
         @builtin(local_invocation_index) t: u32) {
    let i = linear_id(wid, nwg, t);
    let plane = p.ny * p.nx;
    if (i < p.channels * plane) {
        dense_out[p.dense_off + i] = 0.0;
    }
    if (i < plane) {
        atomicStore(&occ[i], EMPTY);
    }
    if (i < 2u) {
        atomicStore(&stats[i], 0u);
    }
}

@compute @workgroup_size(WG)
fn occupy(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) t: u32) {
    let r = linear_id(wid, nwg, t);
    if (r >= min(count[p.count_off], p.cap)) {
        return;
    }
    let cell = cell_of(r);
    if (cell == EMPTY) {
        atomicAdd(&stats[0], 1u);
    } else {
        atomicMin(&occ[cell], r);
    }
}

@compute @workgroup_size(WG)
fn scatter(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_index) t: u32) {
    let i = linear_id(wid, nwg, t);
    let r = i / p.channels;
    let c = i % p.channels;
    if (r >= min(count[p.count_off], p.cap)) {
        return;
    }
    let cell = cell_of(r);
    if (cell == EMPTY) {
        return;
    }
    if (atomicLoad(&occ[cell]) != r) {
        if (c == 0u) {
            atomicAdd(&stats[1], 1u);
        }
        return;
    }
    dense[p.dense_off + c * p.ny * p.nx + cell] = rows[p.rows_off + r * p.channels + c];
}
