// DCNv3 grouped deformable sampling core (InternImage's dcnv3_im2col_gpu_kernel, forward only):
//   out[ho,wo,g*Cg+c] = sum_{i<K, j<K} m[ho,wo,g,p] * bilinear(v[:,:,g*Cg+c], y = Y0 + (j*dil + off_y)*s,
//                                                                            x = X0 + (i*dil + off_x)*s)
//   with p = i*K + j (x index i outer, "x-major"), half = (dil*(K-1)) >> 1, s = offset_scale,
//   X0 = wo*stride + half - pad - half*s (likewise Y0): for s = 1, x = wo*stride - pad + i*dil + off_x in
//   un-padded input pixels (the CUDA kernel's formula; the PyTorch twin pads the input instead).
// Bilinear as dcnv3_im2col_bilinear: a point contributes only when -1 < y < H_in and -1 < x < W_in; then
// each of the 4 corners counts only when it lies inside the map, and val = w1*v1 + w2*v2 + w3*v3 + w4*v4.
// Layout (channels-last, row-major, element offsets into the bound buffers):
//   v      [H_in, W_in, G*Cg]                  (read as T: f32, or vec4<f32> = 4 channels when Cg % 4 == 0)
//   off    pixel (ho,wo) at off_off + (ho*W_out + wo)*off_stride; (x, y) of point p of group g at 2*(g*K*K + p)
//   mask   pixel (ho,wo) at mask_off + (ho*W_out + wo)*mask_stride; point p of group g at g*K*K + p;
//          normalised weights, or logits softmax-ed over each group's K*K values in here when SOFTMAX
//   out    [H_out, W_out, G*Cg]                (T elements, like v)
// The prelude defines `alias T` (f32 or vec4<f32>). v_off, out_off and group_elems count T elements.
// Thread mapping: one thread per (output pixel, group, chunk of EPT consecutive T elements of the group),
// chunk fastest, so a pixel's groups are neighbours: each thread reads its group's offsets and masks once,
// computes the 4 corner weights once per point and applies them to all its channels (contiguous loads).
// Accumulators are EPT named variables rather than an array, and corner loads are unconditional (a corner
// outside the map reads a valid address and is dropped by select): both measured faster on lavapipe.
// 64 threads per workgroup; the workgroup grid may be split over x, y, z (linear index = x + nx*(y + ny*z)).

override EPT: u32 = 4u;         // T elements per thread, 1..4
override SOFTMAX: bool = false;  // mask holds logits
const WG: u32 = 64u;

struct Params {
    h_in: u32, w_in: u32, h_out: u32, w_out: u32,
    groups: u32, group_elems: u32, chunks: u32, k: u32,
    stride: u32, pad: u32, dilation: u32, offset_scale: f32,
    v_off: u32, off_off: u32, mask_off: u32, out_off: u32,
    off_stride: u32, mask_stride: u32, n: u32,
}

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> v: array<T>;
@group(0) @binding(2) var<storage, read> off: array<f32>;
@group(0) @binding(3) var<storage, read> mask: array<f32>;
@group(0) @binding(4) var<storage, read_write> out: array<T>;

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>,
        @builtin(local_invocation_index) lid: u32) {
    let t = (wid.x + nwg.x * (wid.y + nwg.y * wid.z)) * WG + lid;
    if (t >= p.n) {
        return;
    }
    let chunk = t % p.chunks;
    let pg = t / p.chunks;
    let g = pg % p.groups;
    let pix = pg / p.groups;
    let wo = pix % p.w_out;
    let ho = pix / p.w_out;
    let e0 = chunk * EPT;
    let ne = min(EPT, p.group_elems - e0);
    let kk = p.k * p.k;
    let row = p.groups * p.group_elems;  // T elements per input pixel

    let s = p.offset_scale;
    let half = i32((p.dilation * (p.k - 1u)) >> 1u);
    let x0 = f32(i32(wo * p.stride) + half - i32(p.pad)) - f32(half) * s;
    let y0 = f32(i32(ho * p.stride) + half - i32(p.pad)) - f32(half) * s;
    let ob = p.off_off + pix * p.off_stride + 2u * g * kk;
    let mb = p.mask_off + pix * p.mask_stride + g * kk;

    var mmax = 0.0;
    var msum = 1.0;
    if (SOFTMAX) {
        mmax = mask[mb];
        for (var q = 1u; q < kk; q++) {
            mmax = max(mmax, mask[mb + q]);
        }
        msum = 0.0;
        for (var q = 0u; q < kk; q++) {
            msum += exp(mask[mb + q] - mmax);
        }
    }

    let hi = i32(p.h_in);
    let wi = i32(p.w_in);
    let cb = i32(p.v_off + g * p.group_elems + e0);
    var acc0 = T(0.0);
    var acc1 = T(0.0);
    var acc2 = T(0.0);
    var acc3 = T(0.0);
    var q = 0u;
    for (var i = 0u; i < p.k; i++) {
        for (var j = 0u; j < p.k; j++) {
            let dx = off[ob + 2u * q];
            let dy = off[ob + 2u * q + 1u];
            var m = mask[mb + q];
            if (SOFTMAX) {
                m = exp(m - mmax) / msum;
            }
            q++;
            let lx = x0 + (f32(i * p.dilation) + dx) * s;
            let ly = y0 + (f32(j * p.dilation) + dy) * s;
            let inside = ly > -1.0 && lx > -1.0 && ly < f32(hi) && lx < f32(wi);
            let yl = i32(floor(ly));
            let xl = i32(floor(lx));
            let fy = ly - f32(yl);
            let fx = lx - f32(xl);
            let gy = 1.0 - fy;
            let gx = 1.0 - fx;
            let w1 = gy * gx;
            let w2 = gy * fx;
            let w3 = fy * gx;
            let w4 = fy * fx;
            let ok1 = inside && yl >= 0 && xl >= 0;
            let ok2 = inside && yl >= 0 && xl + 1 <= wi - 1;
            let ok3 = inside && yl + 1 <= hi - 1 && xl >= 0;
            let ok4 = inside && yl + 1 <= hi - 1 && xl + 1 <= wi - 1;
            // Corner indices; a corner outside the map reads this thread's first element instead (always
            // valid) and the select drops the value, so the loads need no branch.
            let i1 = (yl * wi + xl) * i32(row) + cb;
            let i2 = i1 + i32(row);
            let i3 = i1 + wi * i32(row);
            let i4 = i3 + i32(row);
            let j1 = u32(select(cb, i1, ok1));
            let j2 = u32(select(cb, i2, ok2));
            let j3 = u32(select(cb, i3, ok3));
            let j4 = u32(select(cb, i4, ok4));
            let zero = T(0.0);
            acc0 += (w1 * select(zero, v[j1], ok1) + w2 * select(zero, v[j2], ok2)
                   + w3 * select(zero, v[j3], ok3) + w4 * select(zero, v[j4], ok4)) * m;
            if (EPT > 1u && ne > 1u) {
                acc1 += (w1 * select(zero, v[j1 + 1u], ok1) + w2 * select(zero, v[j2 + 1u], ok2)
                       + w3 * select(zero, v[j3 + 1u], ok3) + w4 * select(zero, v[j4 + 1u], ok4)) * m;
            }
            if (EPT > 2u && ne > 2u) {
                acc2 += (w1 * select(zero, v[j1 + 2u], ok1) + w2 * select(zero, v[j2 + 2u], ok2)
                       + w3 * select(zero, v[j3 + 2u], ok3) + w4 * select(zero, v[j4 + 2u], ok4)) * m;
            }
            if (EPT > 3u && ne > 3u) {
                acc3 += (w1 * select(zero, v[j1 + 3u], ok1) + w2 * select(zero, v[j2 + 3u], ok2)
                       + w3 * select(zero, v[j3 + 3u], ok3) + w4 * select(zero, v[j4 + 3u], ok4)) * m;
            }
        }
    }

    let o = p.out_off + pix * row + g * p.group_elems + e0;
    out[o] = acc0;
    if (EPT > 1u && ne > 1u) { out[o + 1u] = acc1; }
    if (EPT > 2u && ne > 2u) { out[o + 2u] = acc2; }
    if (EPT > 3u && ne > 3u) { out[o + 3u] = acc3; }
}
