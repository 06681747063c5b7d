// SVDB position-embedding input (docs/model.md §4.5): for voxel i < n with coordinates (b, z, y, x),
// pos[i, :] = (y / P, x / P, y % P, x % P, (y + P/2) / P, (x + P/2) / P, (y + P/2) % P, (x + P/2) % P)
// as f32, with P = pos_embed_period, integer floor division (coordinates are non-negative on the grid).
// Layout: coords is [capacity, 4] int32 rows from element coords_off; pos is [capacity, 8] f32 from
// element pos_off. 256 threads per workgroup, one voxel each; the grid may be split over x, y, z.

struct PosParams { n: u32, coords_off: u32, pos_off: u32, period: u32 }

@group(0) @binding(0) var<uniform> p: PosParams;
@group(0) @binding(1) var<storage, read> coords: array<i32>;
@group(0) @binding(2) var<storage, read_write> pos: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) t: u32) {
    let i = (wid.x + nwg.x * (wid.y + nwg.y * wid.z)) * 256u + t;
    if (i >= p.n) {
        return;
    }
    let row = p.coords_off + 4u * i;
    let period = i32(p.period);
    let half = period / 2;
    let y = coords[row + 2u];
    let x = coords[row + 3u];
    let o = p.pos_off + 8u * i;
    pos[o] = f32(y / period);
    pos[o + 1u] = f32(x / period);
    pos[o + 2u] = f32(y % period);
    pos[o + 3u] = f32(x % period);
    pos[o + 4u] = f32((y + half) / period);
    pos[o + 5u] = f32((x + half) / period);
    pos[o + 6u] = f32((y + half) % period);
    pos[o + 7u] = f32((x + half) % period);
}
