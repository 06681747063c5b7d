//! CPU twin of the GEMM: a triple loop with f64 accumulation, and the matmul epilogue.

/// `op(a) [m, k] * op(b) [k, n]`, row-major; `a` is `[k, m]` when `trans_a`, `b` is `[n, k]` when `trans_b`.
pub fn matmul(a: &[f32], b: &[f32], m: usize, n: usize, k: usize, trans_a: bool, trans_b: bool) -> Vec<f32> {
    let mut out = vec![0.0; m * n];
    for i in 0..m {
        for j in 0..n {
            let mut s = 0.0f64;
            for p in 0..k {
                let x = if trans_a { a[p * m + i] } else { a[i * k + p] };
                let y = if trans_b { b[j * k + p] } else { b[p * n + j] };
                s += x as f64 * y as f64;
            }
            out[i * n + j] = s as f32;
        }
    }
    out
}
