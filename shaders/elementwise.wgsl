// Element-wise map: out[i] = act(a[i] OP b[(i / b_inner) % b_len]) for i < n.
// Layout: flat f32 arrays addressed from element offsets. OP: 0 = a alone, 1 = add, 2 = multiply;
// b broadcasts by (b_inner, b_len): 1 and n for same shape, H*W and C for a per-channel NCHW vector.
// ACT is an activation code of activation.wgsl. 256 threads per workgroup, one element each;
// the workgroup grid may be split over x, y, z (linear index = x + nx * (y + ny * z)).

override OP: u32 = 0u;
override ACT: u32 = 0u;

struct Params { n: u32, a_off: u32, b_off: u32, out_off: u32, b_inner: u32, b_len: u32 }

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> a: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) t: u32) {
    let i = (wid.x + nwg.x * (wid.y + nwg.y * wid.z)) * 256u + t;
    if (i >= p.n) {
        return;
    }
    var v = a[p.a_off + i];
    if (OP != 0u) {
        let w = b[p.b_off + (i / p.b_inner) % p.b_len];
        v = select(v * w, v + w, OP == 1u);
    }
    out[p.out_off + i] = activate(v, ACT);
}
