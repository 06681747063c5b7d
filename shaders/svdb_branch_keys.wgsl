// Sort keys of the SVDB's two Mamba branches from the voxels' Hilbert keys, so that both branch
// sequences can run at capacity with the valid voxels first (no host count): for i < cap,
//   fwd[i] = i < n ? key[i] & m : 1 << bits,   bwd[i] = i < n ? m - (key[i] & m) : 1 << bits,
// with m = 2^bits - 1 (bits = 2 * rank) and n = min(count[count_off], cap) read on the GPU. Sorting
// (bits + 1)-bit keys ascending and stably puts the n voxels first, in Hilbert order (fwd) or reversed
// Hilbert order (bwd, the backward branch's reversed sequence), and the padding rows last.
// Layout: keys, fwd, bwd are [cap] u32 from elements keys_off, 0, 0; count is a u32 buffer.
// 256 threads per workgroup, one row each; the grid may be split over x, y, z.

struct KeysParams { cap: u32, count_off: u32, keys_off: u32, bits: u32 }

@group(0) @binding(0) var<uniform> p: KeysParams;
@group(0) @binding(1) var<storage, read> count: array<u32>;
@group(0) @binding(2) var<storage, read> keys: array<u32>;
@group(0) @binding(3) var<storage, read_write> fwd: array<u32>;
@group(0) @binding(4) var<storage, read_write> bwd: array<u32>;

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) t: u32) {
    let i = (wid.x + nwg.x * (wid.y + nwg.y * wid.z)) * 256u + t;
    if (i >= p.cap) {
        return;
    }
    let n = min(count[p.count_off], p.cap);
    let m = (1u << p.bits) - 1u;
    let pad = 1u << p.bits;
    if (i < n) {
        let k = keys[p.keys_off + i] & m;
        fwd[i] = k;
        bwd[i] = m - k;
    } else {
        fwd[i] = pad;
        bwd[i] = pad;
    }
}
