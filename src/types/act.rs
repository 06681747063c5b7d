//! Activations and binary operators: what an epilogue or an element-wise kernel applies (the codes the
//! shaders' override constants take).

/// Activation codes shared by every shader with an activation epilogue (`shaders/activation.wgsl`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Act {
    None = 0,
    Relu = 1,
    /// Exact (erf) GELU.
    Gelu = 2,
    Silu = 3,
    Sigmoid = 4,
    /// PyTorch's softplus (linear above 20).
    Softplus = 5,
    Exp = 6,
}

impl Act {
    pub const ALL: [Act; 7] = [Act::None, Act::Relu, Act::Gelu, Act::Silu, Act::Sigmoid, Act::Softplus, Act::Exp];
    /// The override constant value.
    pub fn code(self) -> f64 {
        self as u32 as f64
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BinaryOp {
    /// `a` alone (a unary map).
    Left = 0,
    Add = 1,
    Mul = 2,
}
