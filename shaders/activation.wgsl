// Activation functions and the fused epilogue shared by every shader that ends in one.
// Activation codes (the ACT override): 0 identity, 1 ReLU, 2 GELU (exact erf form), 3 SiLU,
// 4 sigmoid, 5 softplus (PyTorch: threshold 20), 6 exp.

// erfc(x) by the Chebyshev fit of Numerical Recipes (erfcc): relative error < 1.2e-7 everywhere.
fn erfc_approx(x: f32) -> f32 {
    let z = abs(x);
    let t = 1.0 / (1.0 + 0.5 * z);
    let r = t * exp(-z * z - 1.26551223 + t * (1.00002368 + t * (0.37409196 + t * (0.09678418 +
        t * (-0.18628806 + t * (0.27886807 + t * (-1.13520398 + t * (1.48851587 +
        t * (-0.82215223 + t * 0.17087277)))))))));
    return select(2.0 - r, r, x >= 0.0);
}

// log(1 + y) without losing small y (Goldberg's correction; WGSL has no log1p).
fn log1p_approx(y: f32) -> f32 {
    let u = 1.0 + y;
    if (u == 1.0) {
        return y;
    }
    return log(u) * (y / (u - 1.0));
}

fn activate(x: f32, act: u32) -> f32 {
    switch act {
        case 1u: { return max(x, 0.0); }
        case 2u: { return 0.5 * x * erfc_approx(-x * 0.70710678118654752); }
        case 3u: { return x / (1.0 + exp(-x)); }
        case 4u: { return 1.0 / (1.0 + exp(-x)); }
        case 5u: { return select(log1p_approx(exp(x)), x, x > 20.0); }
        case 6u: { return exp(x); }
        default: { return x; }
    }
}
