//! CPU twin of `shaders/elementwise.wgsl` and of the activation epilogue (f64 math, libm's erf).

use crate::types::act::{Act, BinaryOp};

/// The activation in f64; GELU uses the exact erf, softplus PyTorch's threshold of 20.
pub fn activate(x: f32, act: Act) -> f32 {
    let x = x as f64;
    let y = match act {
        Act::None => x,
        Act::Relu => x.max(0.0),
        Act::Gelu => 0.5 * x * (1.0 + libm::erf(x / std::f64::consts::SQRT_2)),
        Act::Silu => x / (1.0 + (-x).exp()),
        Act::Sigmoid => 1.0 / (1.0 + (-x).exp()),
        Act::Softplus => {
            if x > 20.0 {
                x
            } else {
                x.exp().ln_1p()
            }
        }
        Act::Exp => x.exp(),
    };
    y as f32
}

/// `out[i] = act(a[i] op b[(i / b_inner) % b.len()])`.
pub fn elementwise(op: BinaryOp, act: Act, a: &[f32], b: &[f32], b_inner: usize) -> Vec<f32> {
    a.iter()
        .enumerate()
        .map(|(i, &x)| {
            let v = match op {
                BinaryOp::Left => x,
                BinaryOp::Add => x + b[(i / b_inner) % b.len()],
                BinaryOp::Mul => x * b[(i / b_inner) % b.len()],
            };
            activate(v, act)
        })
        .collect()
}
