// Causal depthwise conv1d with an optional fused SiLU (mamba-ssm 1.1.2 causal_conv1d_fn, batch 1):
//   out[t,d] = act(bias[d] + sum_{j<K} w[d,j] * x[t-K+1+j, d]), with x = 0 at negative times, for t < L.
// Layout: channels-last. x and out are [L, D] row-major matrices, each with its own start element
// (*_off) and row stride (*_ld), so x may be a column range of a wider tensor (Mamba's in_proj output);
// w is PyTorch's Conv1d weight [D, 1, K], bias [D]. L = min(len[len_off], l_max) is read at run time.
// K <= 8; ACT is an activation code of activation.wgsl (3 = SiLU, 0 = none).
// Threads: 64 per workgroup along d; each computes TB consecutive steps of one channel, sliding a
// window of K inputs in registers (K - 1 + TB loads for TB outputs). Workgroup index = step block *
// dblocks + channel block, split over x, y, z (linear = x + nx * (y + ny * z)); those past the end return.

override K: u32 = 4u;
override TB: u32 = 16u;
override ACT: u32 = 3u;

const WG: u32 = 64u;

struct Params { l_max: u32, d: u32, len_off: u32, x_off: u32, x_ld: u32, w_off: u32, bias_off: u32, out_off: u32, out_ld: u32 }

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> len_buf: array<u32>;
@group(0) @binding(2) var<storage, read> x: array<f32>;
@group(0) @binding(3) var<storage, read> w: array<f32>;
@group(0) @binding(4) var<storage, read> bias: array<f32>;
@group(0) @binding(5) var<storage, read_write> out: array<f32>;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) li: u32) {
    let l = min(len_buf[p.len_off], p.l_max);
    let dblocks = (p.d + WG - 1u) / WG;
    let g = wid.x + nwg.x * (wid.y + nwg.y * wid.z);
    let t0 = (g / dblocks) * TB;
    let d = (g % dblocks) * WG + li;
    if (t0 >= l || d >= p.d) {
        return;
    }
    let t1 = min(t0 + TB, l);
    // Everything lives in named registers: llvmpipe keeps a dynamically indexed private array in
    // memory and reaches it lane by lane. e_i holds x[t - i] for the step t being computed and v_i
    // is its tap weight w[d, K-1-i] (zero for i >= K, and those terms fold away as K is constant).
    var v0 = 0.0; var v1 = 0.0; var v2 = 0.0; var v3 = 0.0;
    var v4 = 0.0; var v5 = 0.0; var v6 = 0.0; var v7 = 0.0;
    let wb = p.w_off + d * K + K - 1u;
    v0 = w[wb];
    if (K > 1u) { v1 = w[wb - 1u]; }
    if (K > 2u) { v2 = w[wb - 2u]; }
    if (K > 3u) { v3 = w[wb - 3u]; }
    if (K > 4u) { v4 = w[wb - 4u]; }
    if (K > 5u) { v5 = w[wb - 5u]; }
    if (K > 6u) { v6 = w[wb - 6u]; }
    if (K > 7u) { v7 = w[wb - 7u]; }
    // The inputs before t0 (zero before the sequence start); e0 is loaded in the loop.
    var e0 = 0.0; var e1 = 0.0; var e2 = 0.0; var e3 = 0.0;
    var e4 = 0.0; var e5 = 0.0; var e6 = 0.0; var e7 = 0.0;
    if (K > 1u && t0 >= 1u) { e1 = x[p.x_off + (t0 - 1u) * p.x_ld + d]; }
    if (K > 2u && t0 >= 2u) { e2 = x[p.x_off + (t0 - 2u) * p.x_ld + d]; }
    if (K > 3u && t0 >= 3u) { e3 = x[p.x_off + (t0 - 3u) * p.x_ld + d]; }
    if (K > 4u && t0 >= 4u) { e4 = x[p.x_off + (t0 - 4u) * p.x_ld + d]; }
    if (K > 5u && t0 >= 5u) { e5 = x[p.x_off + (t0 - 5u) * p.x_ld + d]; }
    if (K > 6u && t0 >= 6u) { e6 = x[p.x_off + (t0 - 6u) * p.x_ld + d]; }
    if (K > 7u && t0 >= 7u) { e7 = x[p.x_off + (t0 - 7u) * p.x_ld + d]; }
    let b = bias[p.bias_off + d];
    for (var t = t0; t < t1; t++) {
        e0 = x[p.x_off + t * p.x_ld + d];
        // Oldest tap first, as the direct sum over j runs.
        var acc = b;
        if (K > 7u) { acc += v7 * e7; }
        if (K > 6u) { acc += v6 * e6; }
        if (K > 5u) { acc += v5 * e5; }
        if (K > 4u) { acc += v4 * e4; }
        if (K > 3u) { acc += v3 * e3; }
        if (K > 2u) { acc += v2 * e2; }
        if (K > 1u) { acc += v1 * e1; }
        acc += v0 * e0;
        out[p.out_off + t * p.out_ld + d] = activate(acc, ACT);
        e7 = e6; e6 = e5; e5 = e4; e4 = e3; e3 = e2; e2 = e1; e1 = e0;
    }
}
