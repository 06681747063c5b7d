//! The geometry of a 2-D convolution.

use crate::error::{shape_err, Result};

/// The geometry of a convolution (PyTorch's `Conv2d` arguments; `[height, width]` pairs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv2dDesc {
    pub cin: usize,
    pub cout: usize,
    pub kernel: [usize; 2],
    pub stride: [usize; 2],
    pub padding: [usize; 2],
    pub dilation: [usize; 2],
    pub groups: usize,
}

impl Conv2dDesc {
    /// A `k x k` convolution with stride `s`, padding `pad`, no dilation, one group.
    pub fn square(cin: usize, cout: usize, k: usize, s: usize, pad: usize) -> Conv2dDesc {
        Conv2dDesc { cin, cout, kernel: [k, k], stride: [s, s], padding: [pad, pad], dilation: [1, 1], groups: 1 }
    }

    /// Output `(height, width)` for an input of `(h, w)`, as PyTorch computes it.
    pub fn out_size(&self, h: usize, w: usize) -> Result<(usize, usize)> {
        let o = |i: usize, a: usize| -> Option<usize> {
            let span = self.dilation[a] * (self.kernel[a] - 1) + 1;
            (i + 2 * self.padding[a]).checked_sub(span).map(|r| r / self.stride[a] + 1)
        };
        match (o(h, 0), o(w, 1)) {
            (Some(ho), Some(wo)) if ho > 0 && wo > 0 => Ok((ho, wo)),
            _ => shape_err("conv2d", format!("input {h}x{w} is smaller than the kernel window of {self:?}")),
        }
    }

    /// Kernel 3 wide, stride 1, padding 1, dilation 1 along x: what `conv2d_row3.wgsl` computes.
    pub(crate) fn is_row3(&self) -> bool {
        self.kernel[1] == 3 && self.stride[1] == 1 && self.padding[1] == 1 && self.dilation[1] == 1
    }

    /// 1x1, stride 1, no padding, one group, input channels a multiple of 4: a plain GEMM
    /// `out [cout, h*w] = w [cout, cin] * x [cin, h*w]` on the implicit GEMM's weight layout (kp = cin).
    pub(crate) fn is_pointwise(&self) -> bool {
        self.kernel == [1, 1]
            && self.stride == [1, 1]
            && self.padding == [0, 0]
            && self.groups == 1
            && self.cin.is_multiple_of(4)
    }

    pub(crate) fn validate(&self) -> Result<()> {
        let ok = self.groups > 0
            && self.cin.is_multiple_of(self.groups)
            && self.cout.is_multiple_of(self.groups)
            && self.cin > 0
            && self.cout > 0
            && self.kernel.iter().chain(&self.stride).chain(&self.dilation).all(|&v| v > 0);
        if !ok {
            return shape_err("conv2d", format!("invalid geometry {self:?}"));
        }
        Ok(())
    }
}
