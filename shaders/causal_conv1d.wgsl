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
const KMAX: u32 = 8u;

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
    var wt: array<f32, KMAX>;
    // win[j] holds x[t - K + 1 + j] for the step t being computed.
    var win: array<f32, KMAX>;
    for (var j = 0u; j < K; j++) {
        wt[j] = w[p.w_off + d * K + j];
    }
    for (var j = 0u; j + 1u < K; j++) {
        win[j] = 0.0;
        if (t0 + j + 1u >= K) {
            win[j] = x[p.x_off + (t0 + j + 1u - K) * p.x_ld + d];
        }
    }
    let b = bias[p.bias_off + d];
    for (var t = t0; t < t1; t++) {
        win[K - 1u] = x[p.x_off + t * p.x_ld + d];
        var acc = b;
        for (var j = 0u; j < K; j++) {
            acc += wt[j] * win[j];
        }
        out[p.out_off + t * p.out_ld + d] = activate(acc, ACT);
        for (var j = 0u; j + 1u < K; j++) {
            win[j] = win[j + 1u];
        }
    }
}
