// Hilbert index of voxels: key[i] = d(y_i, x_i), the position of BEV cell (y, x) along the 2D Hilbert curve
// of rank r (a 2^r x 2^r grid, r <= 16, so d < 4^r fits a u32), for i < n.
// The curve is Skilling's "transpose" algorithm with the axes ordered (y, x): undo the excess work on
// (X0, X1) = (y, x), interleave the bits with y the more significant of each pair, then Gray-decode
// (prefix XOR over all 2r bits). This is the official template's curve (see hilbert-reference.json).
// Layout: coords is [capacity, 4] int32 rows (b, z, y, x) starting at element coords_off (b and z are
// ignored); keys is [capacity] u32 from element keys_off. A cell outside the grid (y or x negative or
// >= 2^r) gets 0xFFFFFFFF, which sorts after every cell when r < 16.
// 256 threads per workgroup, one voxel each; the grid may be split over x, y, z (linear index = x + nx * (y + ny * z)).

struct Params { n: u32, coords_off: u32, keys_off: u32, rank: u32 }

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> coords: array<i32>;
@group(0) @binding(2) var<storage, read_write> keys: array<u32>;

// Moves bit k of the low 16 bits of v to bit 2k.
fn spread_bits(v: u32) -> u32 {
    var s = v & 0xFFFFu;
    s = (s | (s << 8u)) & 0x00FF00FFu;
    s = (s | (s << 4u)) & 0x0F0F0F0Fu;
    s = (s | (s << 2u)) & 0x33333333u;
    s = (s | (s << 1u)) & 0x55555555u;
    return s;
}

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) t: u32) {
    let i = (wid.x + nwg.x * (wid.y + nwg.y * wid.z)) * 256u + t;
    if (i >= p.n) {
        return;
    }
    let row = p.coords_off + 4u * i;
    // Negative coordinates wrap to huge u32 values and fail the same bound.
    var a = bitcast<u32>(coords[row + 2u]);
    var b = bitcast<u32>(coords[row + 3u]);
    let side = 1u << p.rank;
    if (a >= side || b >= side) {
        keys[p.keys_off + i] = 0xFFFFFFFFu;
        return;
    }
    // Inverse undo, from the top bit down to bit 1: where a bit of an axis is set, invert the low bits
    // of X0; where it is clear, exchange the low bits of X0 and that axis (a no-op for X0 itself).
    var q = side >> 1u;
    loop {
        if (q <= 1u) {
            break;
        }
        let low = q - 1u;
        if ((a & q) != 0u) {
            a ^= low;
        }
        if ((b & q) != 0u) {
            a ^= low;
        } else {
            let swap = (a ^ b) & low;
            a ^= swap;
            b ^= swap;
        }
        q >>= 1u;
    }
    // Interleave (y bit above x bit at every level), then Gray-decode: d = g ^ (g >> 1) ^ (g >> 2) ^ ...
    var g = (spread_bits(a) << 1u) | spread_bits(b);
    g ^= g >> 16u;
    g ^= g >> 8u;
    g ^= g >> 4u;
    g ^= g >> 2u;
    g ^= g >> 1u;
    keys[p.keys_off + i] = g;
}
