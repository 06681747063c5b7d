//! One module per operator: a typed launcher that validates shapes and prepares a [`Kernel`] for
//! its WGSL shader. Each has a CPU twin under [`crate::reference`] with the same name.

pub mod elementwise;

use crate::error::{shape_err, Result};
use crate::gpu::{DType, Shader, Tensor};

/// Every shader the crate compiles (validated with naga in the tests).
pub fn shaders() -> Vec<Shader> {
    vec![elementwise::SHADER]
}

pub(crate) fn check_f32(op: &'static str, ts: &[&Tensor]) -> Result<()> {
    for t in ts {
        if t.dtype() != DType::F32 {
            return shape_err(op, format!("expects f32 tensors, got {:?} of shape {:?}", t.dtype(), t.shape()));
        }
    }
    Ok(())
}

/// Dense operators reject empty tensors with a clear error rather than dispatching nothing.
pub(crate) fn check_nonempty(op: &'static str, ts: &[&Tensor]) -> Result<()> {
    for t in ts {
        if t.numel() == 0 {
            return shape_err(op, format!("empty tensor of shape {:?}", t.shape()));
        }
    }
    Ok(())
}
