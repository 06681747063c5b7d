// Row permutations of a [capacity, C] matrix of 32-bit values (f32, i32 or u32, moved bit for bit), for the
// first n rows; rows n.. of the output are left untouched. With j(i) = perm[r(i)] where r(i) = n - 1 - i
// when REVERSE is set and i otherwise:
//   gather:  out[i, :] = src[j(i), :]      (a row j(i) >= n gives a zero row)
//   scatter: out[j(i), :] = src[i, :]      (a row j(i) >= n is dropped)
//   reverse: out[i, :] = src[n - 1 - i, :] (no perm)
//   invert:  out[src[i]] = i               (the inverse permutation; src is the perm, C = 1; entries >= n dropped)
// The launcher prepends `alias word = u32;` or, for rows of a multiple of 4 values at offsets that are
// multiples of 4, `alias word = vec4<u32>;` (invert only runs with u32 words). Layout: row-major with row
// stride c words (C or C/4), each tensor from its own word offset; perm is always u32 elements.
// gather/scatter/reverse run one thread per word (n * c threads), invert one per row; 256 threads per
// workgroup, the grid may be split over x, y, z (linear index = x + nx * (y + ny * z)).

override REVERSE: bool = false;

struct Params { n: u32, c: u32, src_off: u32, out_off: u32, perm_off: u32 }

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> src: array<word>;
@group(0) @binding(2) var<storage, read_write> out: array<word>;
@group(0) @binding(3) var<storage, read> perm: array<u32>;

fn thread_index(wid: vec3<u32>, nwg: vec3<u32>, t: u32) -> u32 {
    return (wid.x + nwg.x * (wid.y + nwg.y * wid.z)) * 256u + t;
}

fn permuted_row(i: u32) -> u32 {
    return perm[p.perm_off + select(i, p.n - 1u - i, REVERSE)];
}

@compute @workgroup_size(256)
fn gather(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) t: u32) {
    let e = thread_index(wid, nwg, t);
    if (e >= p.n * p.c) {
        return;
    }
    let i = e / p.c;
    let k = e - i * p.c;
    let j = permuted_row(i);
    var v = word();
    if (j < p.n) {
        v = src[p.src_off + j * p.c + k];
    }
    out[p.out_off + e] = v;
}

@compute @workgroup_size(256)
fn scatter(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_index) t: u32) {
    let e = thread_index(wid, nwg, t);
    if (e >= p.n * p.c) {
        return;
    }
    let i = e / p.c;
    let k = e - i * p.c;
    let j = permuted_row(i);
    if (j < p.n) {
        out[p.out_off + j * p.c + k] = src[p.src_off + e];
    }
}

@compute @workgroup_size(256)
fn reverse(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
           @builtin(local_invocation_index) t: u32) {
    let e = thread_index(wid, nwg, t);
    if (e >= p.n * p.c) {
        return;
    }
    let i = e / p.c;
    let k = e - i * p.c;
    out[p.out_off + e] = src[p.src_off + (p.n - 1u - i) * p.c + k];
}

@compute @workgroup_size(256)
fn invert(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
          @builtin(local_invocation_index) t: u32) {
    let i = thread_index(wid, nwg, t);
    if (i >= p.n) {
        return;
    }
    // The value itself (vec4<u32>(x) splats a u32, so this also compiles where word is a vec4).
    let j = vec4<u32>(src[p.src_off + i]).x;
    if (j < p.n) {
        out[p.out_off + j] = word(i);
    }
}
