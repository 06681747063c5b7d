// Sparse 3-D convolution operands for the matmul cores (output-stationary implicit GEMM, no atomics):
// out[o, co] = sum over taps t and input channels ci of w[co, t, ci] * x[nbr[o, t], ci] (nothing where
// nbr[o, t] is EMPTY), then the fused epilogue with channel co.
// GEMM view: rows m = output site o (M = min(count[count_off], cap_out), read on the GPU), columns
// n = co, k = t * cin + ci. x [cap_in, cin] at x_off (rows of the input sites), nbr [cap_out, kvol] u32
// (the neighbour map: the input row each output reads at each tap), the weight stored transposed as
// wt [kvol * cin, coutp] (coutp = cout rounded up to 4, zero padded) so B rows are contiguous vec4s;
// out [cap_out, cout] at out_off. With A_VEC4 (cin a multiple of 4, x_off too) A is read as vec4s.
// With SKIP_TAPS the GEMM rows are the map's tap-sorted rows (sites ordered by their set of non-empty
// taps, so the 64 rows of a tile share most of theirs) and nbr is the map's plan: [cap_out, kvol] the
// neighbours of sorted row m, then at perm_off [cap_out] the site of sorted row m (where its result is
// stored), then at masks_off one u32 per 64 sorted rows, the union of their tap masks. A tile then runs
// only the K steps of its taps (mm_k_next): the skipped products are all zero, so the sums over k keep
// their order and their value bit for bit.
// Row split (tensors larger than one storage binding): with X_SPLIT, input rows j < x_split are
// read from x (at x_off), the rest from x_hi (row j at x_hi_off + (j - x_split) * cin). One dispatch
// writes one chunk of the map's rows: GEMM rows m are the (sorted) rows row0 + m, M =
// min(count[count_off], rows) (the map's count of rows from row0 on), and out / res are bound as the
// chunk's window, its row row0 + r at out_off + r * cout (the map keeps a chunk's sorted rows within
// the chunk's sites).

const EMPTY: u32 = 0xFFFFFFFFu;

struct Params {
    cin: u32, cout: u32, coutp: u32, kvol: u32,
    cap_in: u32, cap_out: u32, count_off: u32, x_off: u32,
    out_off: u32, res_off: u32, perm_off: u32, masks_off: u32,
    x_split: u32, x_hi_off: u32, row0: u32, rows: u32,
}

override SKIP_TAPS: bool = false;
// The weight is f32 words, or packed halves when WT_F16 (packed_weights.wgsl).
override WT_F16: bool = false;
// Whether x_hi holds rows (else every row is in x: the kernel reads x alone, as before the split).
override X_SPLIT: bool = false;

@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read> x: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> wt: array<vec4<u32>>;
@group(0) @binding(8) var<storage, read> nbr: array<u32>;
@group(0) @binding(9) var<storage, read> count: array<u32>;
@group(0) @binding(10) var<storage, read> x_hi: array<vec4<f32>>;

fn mm_dims() -> vec4<u32> {
    return vec4<u32>(min(count[p.count_off], p.rows), p.cout, p.kvol * p.cin, 1u);
}

// The input row GEMM row m reads at tap t, or EMPTY. Rows past the count hold stale (but in-range or
// EMPTY) entries; their results are never stored.
fn neighbour(m: u32, t: u32) -> u32 {
    let i = min(min(p.row0 + m, p.cap_out - 1u) * p.kvol + t, p.cap_out * p.kvol - 1u);
    return nbr[min(i, arrayLength(&nbr) - 1u)];
}

// The first K step start >= k that holds a tap of the tile's rows m0..m0+rows (or K).
fn mm_k_next(g: u32, m0: u32, rows: u32, k: u32) -> u32 {
    let kk = p.kvol * p.cin;
    if (!SKIP_TAPS || k >= kk) {
        return k;
    }
    var mask = 0u;
    let end = min((p.row0 + m0 + rows + 63u) / 64u, (p.cap_out + 63u) / 64u);
    for (var j = (p.row0 + m0) / 64u; j < end; j++) {
        mask |= nbr[p.masks_off + j];
    }
    let t = k / p.cin;
    let rest = mask >> t;
    if (rest == 0u) {
        return kk;
    }
    return max(k, (t + countTrailingZeros(rest)) * p.cin);
}

// The vec4 holding element e of input row j (x or x_hi by row).
// Absent rows (EMPTY) take the x path too: their value is discarded, and with no split every lane agrees.
fn x_lo(j: u32) -> bool {
    return !X_SPLIT || j < p.x_split || j >= p.cap_in;
}

fn x_at(j: u32, e: u32) -> vec4<f32> {
    if (x_lo(j)) {
        return x[min((p.x_off + j * p.cin + e) >> 2u, arrayLength(&x) - 1u)];
    }
    return x_hi[min((p.x_hi_off + (j - p.x_split) * p.cin + e) >> 2u, arrayLength(&x_hi) - 1u)];
}

fn load_a(g: u32, m: u32, k: u32) -> f32 {
    let t = min(k / p.cin, p.kvol - 1u);
    let j = neighbour(m, t);
    let e = k - t * p.cin;
    let base = select(p.x_hi_off + (j - p.x_split) * p.cin, p.x_off + j * p.cin, x_lo(j));
    let v = x_at(j, e)[(base + e) & 3u];
    return select(0.0, v, j < p.cap_in && k < p.kvol * p.cin);
}

fn load_a4(g: u32, m: u32, k: u32) -> vec4<f32> {
    let t = min(k / p.cin, p.kvol - 1u);
    let j = neighbour(m, t);
    let v = x_at(j, k - t * p.cin);
    return select(vec4<f32>(0.0), v, j < p.cap_in && k < p.kvol * p.cin);
}

fn load_b4(g: u32, k: u32, n: u32) -> vec4<f32> {
    let i = k * p.coutp + n;
    let v = packed_value4(wt[min(packed_vec(i, WT_F16), arrayLength(&wt) - 1u)], i, WT_F16);
    return select(vec4<f32>(0.0), v, k < p.kvol * p.cin && n < p.coutp);
}

fn store(g: u32, m: u32, n: u32, v: f32) {
    var row = p.row0 + m;
    if (SKIP_TAPS) {
        row = nbr[p.perm_off + min(row, p.cap_out - 1u)];
    }
    epilogue_store((row - p.row0) * p.cout + n, n, v);
}
