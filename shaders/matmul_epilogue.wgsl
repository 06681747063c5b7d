// Fused epilogue of the matrix-product kernels (gemm, conv2d, conv_transpose2d):
// out[i] = post(act(acc + bias[ch] (+ res[i] if RES == 1)) (+ res[i] if RES == 2)), where
// post(v) = v * post_scale[ch] + post_shift[ch] when HAS_POST (a BatchNorm after an add or a ReLU).
// `i` is the element index relative to the output's offset, `ch` the channel that owns it.
// The op part supplies `p.out_off` and `p.res_off` (element offsets of the output and residual windows).

override ACT: u32 = 0u;
override HAS_BIAS: bool = false;
override RES: u32 = 0u;
override HAS_POST: bool = false;

@group(0) @binding(3) var<storage, read_write> out: array<f32>;
@group(0) @binding(4) var<storage, read> bias: array<f32>;
@group(0) @binding(5) var<storage, read> res: array<f32>;
@group(0) @binding(6) var<storage, read> post_scale: array<f32>;
@group(0) @binding(7) var<storage, read> post_shift: array<f32>;

fn epilogue_store(i: u32, ch: u32, acc: f32) {
    var v = acc;
    if (HAS_BIAS) {
        v += bias[ch];
    }
    if (RES == 1u) {
        v += res[p.res_off + i];
    }
    v = activate(v, ACT);
    if (RES == 2u) {
        v += res[p.res_off + i];
    }
    if (HAS_POST) {
        v = v * post_scale[ch] + post_shift[ch];
    }
    out[p.out_off + i] = v;
}

