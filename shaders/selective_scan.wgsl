// Selective scan (Mamba's S6 recurrence; mamba-ssm 1.1.2 selective_scan_fn, batch 1), as a chunked
// parallel scan. For every channel d < D and state n < N (N <= 16):
//   dt_t = delta[t,d] (+ bias[d] if HAS_BIAS; then softplus, threshold 20, if SOFTPLUS)
//   h_t[d,n] = exp(dt_t * A[d,n]) * h_{t-1}[d,n] + dt_t * B[t,n] * x[t,d],   h_{-1} = 0
//   y[t,d]   = sum_n C[t,n] * h_t[d,n] + Dskip[d] * x[t,d],   then y *= silu(z[t,d]) if GATE.
// Layout: channels-last. x, delta, z, y are [L, D] and B, C are [L, N], each a row-major matrix with
// its own start element (*_off) and row stride (*_ld) so that they can be column ranges of wider
// tensors; A is [D, N] and Dskip, bias are [D], contiguous. L = min(len[len_off], l_max) is read at
// run time so that a prepared scan serves any length up to its capacity l_max.
// Three passes over chunks of CHUNK steps (chunk k covers t in [k*CHUNK, (k+1)*CHUNK)):
//   chunk_state: per (chunk, d), run the chunk from h = 0 and store its end state hs[k, n, d] and its
//                delta sum sd[k, d] (the chunk's decay is exp(A[d,n] * sd[k,d]), a product of exponentials
//                taken in log space: it cannot overflow as A <= 0, and underflow to 0 is exact enough);
//   chunk_carry: per (n, d), walk the chunks in order: hs[k] = exp(A * sd[k]) * hs[k-1] + hs[k], so that
//                hs[k] becomes the true state at the end of chunk k;
//   chunk_output: per (chunk, d), re-run the chunk from hs[k-1] and write y.
// The last chunk needs no end state, so for L <= CHUNK only chunk_output does work. Scratch `state`
// holds hs ([nchunk_max, N, D], d fastest) followed by sd ([nchunk_max, D]) from element sd_off.
// Threads: 64 per workgroup along d for chunk_state/chunk_output (workgroup index = chunk * dblocks +
// d block), one thread owning all N states of its channel in registers (h0..h3 are 4 vec4s; the sum
// over n is a register reduction). Every thread needs the same B and C rows at each step; how they
// are shared is the variant prepended to this file: selective_scan_subgroup.wgsl (loads by 8 lanes,
// subgroupBroadcast to all) or selective_scan_workgroup.wgsl (STAGE rows at a time staged in
// workgroup memory). Each variant defines STAGED, stage_b, stage_bc, row_b, row_c and the entry points.
// chunk_carry: 64 threads along n*D + d. Grids may be split over x, y, z (linear index =
// x + nx * (y + ny * z)); workgroups past the end return. Invocations stay well under 65535 loop
// iterations in all (lavapipe cuts loops short past that): the launcher bounds CHUNK and the chunk count.

override CHUNK: u32 = 128u;
override STAGE: u32 = 32u;
override NS: u32 = 16u;
override NV: u32 = (NS + 3u) / 4u;
override HAS_BIAS: bool = false;
override SOFTPLUS: bool = false;
override GATE: bool = false;

const WG: u32 = 64u;
const LOG2E: f32 = 1.4426950408889634;

struct Params {
    l_max: u32, d: u32, len_off: u32, sd_off: u32,
    x_off: u32, x_ld: u32, dt_off: u32, dt_ld: u32,
    b_off: u32, b_ld: u32, c_off: u32, c_ld: u32,
    z_off: u32, z_ld: u32, y_off: u32, y_ld: u32,
    a_off: u32, dskip_off: u32, bias_off: u32,
}

// Bindings are ordered so that each entry point uses a prefix of them.
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> len_buf: array<u32>;
@group(0) @binding(2) var<storage, read_write> state: array<f32>;
@group(0) @binding(3) var<storage, read> a_mat: array<f32>;
@group(0) @binding(4) var<storage, read> x: array<f32>;
@group(0) @binding(5) var<storage, read> delta: array<f32>;
@group(0) @binding(6) var<storage, read> b_mat: array<f32>;
@group(0) @binding(7) var<storage, read> bias: array<f32>;
@group(0) @binding(8) var<storage, read> c_mat: array<f32>;
@group(0) @binding(9) var<storage, read> dskip: array<f32>;
@group(0) @binding(10) var<storage, read> z: array<f32>;
@group(0) @binding(11) var<storage, read_write> y: array<f32>;

fn seq_len() -> u32 {
    return min(len_buf[p.len_off], p.l_max);
}

fn n_chunks(l: u32) -> u32 {
    return (l + CHUNK - 1u) / CHUNK;
}

fn wg_index(wid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return wid.x + nwg.x * (wid.y + nwg.y * wid.z);
}

// The step size of (t, d), with the optional bias and softplus.
fn step_dt(t: u32, d: u32) -> f32 {
    var v = delta[p.dt_off + t * p.dt_ld + d];
    if (HAS_BIAS) {
        v += bias[p.bias_off + d];
    }
    if (SOFTPLUS) {
        v = activate(v, 5u);
    }
    return v;
}

// A[d, 4v..4v+3], zero past N (a zero A keeps a zero padded state at zero: its B is zero too).
fn a4(d: u32, v: u32) -> vec4<f32> {
    var r = vec4<f32>(0.0);
    for (var j = 0u; j < 4u; j++) {
        let n = 4u * v + j;
        if (n < NS) {
            r[j] = a_mat[p.a_off + d * NS + n];
        }
    }
    return r;
}

// exp(x) - 1 without cancellation for small |x|: Taylor to degree 9 below 0.5 (truncation < 1e-9
// relative), exp(x) - 1 above (|result| > 0.39 there, so its rounding stays within 2e-7 relative).
fn expm1_approx(x: f32) -> f32 {
    if (abs(x) >= 0.5) {
        return exp(x) - 1.0;
    }
    return x * (1.0 + x / 2.0 * (1.0 + x / 3.0 * (1.0 + x / 4.0 * (1.0 + x / 5.0 * (1.0 + x / 6.0 *
        (1.0 + x / 7.0 * (1.0 + x / 8.0 * (1.0 + x / 9.0))))))));
}

// hs[k, n, d].
fn hs_index(k: u32, n: u32, d: u32) -> u32 {
    return (k * NS + n) * p.d + d;
}

fn load_hs(k: u32, v: u32, d: u32) -> vec4<f32> {
    var r = vec4<f32>(0.0);
    for (var j = 0u; j < 4u; j++) {
        let n = 4u * v + j;
        if (n < NS) {
            r[j] = state[hs_index(k, n, d)];
        }
    }
    return r;
}

fn store_hs(k: u32, v: u32, d: u32, h: vec4<f32>) {
    for (var j = 0u; j < 4u; j++) {
        let n = 4u * v + j;
        if (n < NS) {
            state[hs_index(k, n, d)] = h[j];
        }
    }
}

// Pass 1 for workgroup w, thread li (subgroup lane `lane`).
fn state_body(w: u32, li: u32, lane: u32) {
    let l = seq_len();
    let dblocks = (p.d + WG - 1u) / WG;
    let k = w / dblocks;
    let t0 = k * CHUNK;
    // The last chunk's end state is never needed (this also skips workgroups past the end).
    if (t0 + CHUNK >= l) {
        return;
    }
    let t1 = t0 + CHUNK;
    let d = (w % dblocks) * WG + li;
    let live = d < p.d;
    let dc = min(d, p.d - 1u);
    // exp(dt * A) as exp2(dt * A * log2(e)), the scale taken out of the loop.
    let a0 = a4(dc, 0u) * LOG2E;
    let a1 = a4(dc, 1u) * LOG2E;
    let a2 = a4(dc, 2u) * LOG2E;
    let a3 = a4(dc, 3u) * LOG2E;
    var h0 = vec4<f32>(0.0);
    var h1 = vec4<f32>(0.0);
    var h2 = vec4<f32>(0.0);
    var h3 = vec4<f32>(0.0);
    var dsum = 0.0;
    // Every lane steps (the subgroup variant needs all of them); only live ones store.
    for (var s = t0; s < t1; s += STAGE) {
        let s1 = min(s + STAGE, t1);
        if (STAGED) {
            workgroupBarrier();
            stage_b(s, s1, li);
            workgroupBarrier();
        }
        for (var t = s; t < s1; t++) {
            let b = row_b(t, t - s, lane);
            let dt = step_dt(t, dc);
            let dx = dt * x[p.x_off + t * p.x_ld + dc];
            dsum += dt;
            h0 = exp2(dt * a0) * h0 + dx * b[0];
            if (NV > 1u) {
                h1 = exp2(dt * a1) * h1 + dx * b[1];
            }
            if (NV > 2u) {
                h2 = exp2(dt * a2) * h2 + dx * b[2];
            }
            if (NV > 3u) {
                h3 = exp2(dt * a3) * h3 + dx * b[3];
            }
        }
    }
    if (live) {
        store_hs(k, 0u, d, h0);
        if (NV > 1u) {
            store_hs(k, 1u, d, h1);
        }
        if (NV > 2u) {
            store_hs(k, 2u, d, h2);
        }
        if (NV > 3u) {
            store_hs(k, 3u, d, h3);
        }
        state[p.sd_off + k * p.d + d] = dsum;
    }
}

// Pass 2 for thread i = workgroup * 64 + local index.
fn carry_body(i: u32) {
    if (i >= NS * p.d) {
        return;
    }
    let n = i / p.d;
    let d = i % p.d;
    let a = a_mat[p.a_off + d * NS + n];
    let nc = n_chunks(seq_len());
    var carry = 0.0;
    // Chunks 0..nc-2 have end states; hs[0] is already true. The decay is applied as
    // carry + carry * expm1(a * sd): a decay just below 1 would lose its distance from 1 to rounding
    // (relative 3e-8 per chunk, accumulating over the chunks), its expm1 does not.
    for (var k = 0u; k + 1u < nc; k++) {
        let at = hs_index(k, n, d);
        carry += carry * expm1_approx(a * state[p.sd_off + k * p.d + d]) + state[at];
        state[at] = carry;
    }
}

// Pass 3 for workgroup w, thread li (subgroup lane `lane`).
fn output_body(w: u32, li: u32, lane: u32) {
    let l = seq_len();
    let dblocks = (p.d + WG - 1u) / WG;
    let k = w / dblocks;
    let t0 = k * CHUNK;
    if (t0 >= l) {
        return;
    }
    let t1 = min(t0 + CHUNK, l);
    let d = (w % dblocks) * WG + li;
    let live = d < p.d;
    let dc = min(d, p.d - 1u);
    // exp(dt * A) as exp2(dt * A * log2(e)), the scale taken out of the loop.
    let a0 = a4(dc, 0u) * LOG2E;
    let a1 = a4(dc, 1u) * LOG2E;
    let a2 = a4(dc, 2u) * LOG2E;
    let a3 = a4(dc, 3u) * LOG2E;
    var h0 = vec4<f32>(0.0);
    var h1 = vec4<f32>(0.0);
    var h2 = vec4<f32>(0.0);
    var h3 = vec4<f32>(0.0);
    if (k > 0u) {
        h0 = load_hs(k - 1u, 0u, dc);
        if (NV > 1u) {
            h1 = load_hs(k - 1u, 1u, dc);
        }
        if (NV > 2u) {
            h2 = load_hs(k - 1u, 2u, dc);
        }
        if (NV > 3u) {
            h3 = load_hs(k - 1u, 3u, dc);
        }
    }
    let dsk = dskip[p.dskip_off + dc];
    for (var s = t0; s < t1; s += STAGE) {
        let s1 = min(s + STAGE, t1);
        if (STAGED) {
            workgroupBarrier();
            stage_bc(s, s1, li);
            workgroupBarrier();
        }
        for (var t = s; t < s1; t++) {
            let b = row_b(t, t - s, lane);
            let c = row_c(t, t - s, lane);
            let dt = step_dt(t, dc);
            let xv = x[p.x_off + t * p.x_ld + dc];
            let dx = dt * xv;
            h0 = exp2(dt * a0) * h0 + dx * b[0];
            var acc = h0 * c[0];
            if (NV > 1u) {
                h1 = exp2(dt * a1) * h1 + dx * b[1];
                acc += h1 * c[1];
            }
            if (NV > 2u) {
                h2 = exp2(dt * a2) * h2 + dx * b[2];
                acc += h2 * c[2];
            }
            if (NV > 3u) {
                h3 = exp2(dt * a3) * h3 + dx * b[3];
                acc += h3 * c[3];
            }
            var out = (acc.x + acc.y) + (acc.z + acc.w) + dsk * xv;
            if (GATE) {
                out *= activate(z[p.z_off + t * p.z_ld + dc], 3u);
            }
            if (live) {
                y[p.y_off + t * p.y_ld + d] = out;
            }
        }
    }
}
