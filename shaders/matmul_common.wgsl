// The contract between a matrix-product core (matmul_subgroup.wgsl, matmul_tiled.wgsl) and an operator's
// operand part (gemm.wgsl, conv2d.wgsl, conv_transpose2d.wgsl). For each group g the core computes
// C[g] (M x N) = A[g] (M x K) * B[g] (K x N); the operand part defines
//   mm_dims() -> vec4(M, N, K, G)
//   load_a(g, m, k) -> f32          A[m, k], 0 outside
//   load_a4(g, m, k) -> vec4<f32>   A[m, k..k+4], 0 outside; used only when A_VEC4 (k a multiple of 4)
//   load_b4(g, k, n) -> vec4<f32>   B[k, n..n+4], 0 outside
//   store(g, m, n, value)           where C[m, n] goes (usually through epilogue_store)
//   mm_k_next(g, m0, rows, k) -> u32 the first k step start >= k for the tile of rows m0..m0+rows, or >= K
//                                   when none is left; a part may skip k where A[m0..m0+rows, k..] is all
//                                   zero (exact: the skipped products are zeros). Most parts take
//                                   matmul_k_dense.wgsl (every step).

// floor(n / d) for d > 0, by a float division and a correction each way: llvmpipe has no vector integer
// division and runs u32 `/` as 8 scalar divisions per subgroup, in every conv and deconv load and store (its
// gain was measured only together with the branch-free loads, CHANGELOG.md, "Dense kernels"). Exact while n < 2^22: f32(n), f32(d) are exact and WGSL's 2.5-ulp
// division is then within 1 of n / d. The host sets EXACT_DIV (plain `/`) when an operand's indices reach
// 2^22 (`matmul::exact_div`).
override EXACT_DIV: bool = false;

fn div_small(n: u32, d: u32) -> u32 {
    if (EXACT_DIV) {
        return n / d;
    }
    var q = u32(max(f32(n) / f32(d), 0.0));
    q = select(q, q - 1u, q * d > n);
    return select(q, q + 1u, (q + 1u) * d <= n);
}

// Stores columns col..col+4 of one output row through the op part's store(), skipping what lies outside.
fn store4(g: u32, row: u32, col: u32, v: vec4<f32>) {
    let d = mm_dims();
    if (row >= d.x) {
        return;
    }
    if (col < d.y) { store(g, row, col, v.x); }
    if (col + 1u < d.y) { store(g, row, col + 1u, v.y); }
    if (col + 2u < d.y) { store(g, row, col + 2u, v.z); }
    if (col + 3u < d.y) { store(g, row, col + 3u, v.w); }
}

// Set by the host when A's rows are contiguous along k and 16-byte aligned, with K padded to a multiple of 4.
override A_VEC4: bool = false;
