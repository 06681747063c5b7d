//! Sequence plumbing shared by the Mamba operators ([`super::causal_conv1d`], [`super::selective_scan`]):
//! strided matrix views and the sequence length that may live on the GPU.

use crate::error::{shape_err, Error, Result};
use crate::gpu::{DType, Gpu, Tensor};

/// A `[rows, cols]` row-major matrix inside a tensor with a row stride: element `(r, c)` is element
/// `col + r * stride + c` of the tensor (counted from the tensor's own offset). It lets an operator read
/// a column range of a wider producer's output without a copy: x and z are the two halves of Mamba's
/// `in_proj` output `[L, 2*d_inner]`, dt, B and C three column ranges of `x_proj`'s `[L, dt_rank + 2N]`.
#[derive(Clone, Copy, Debug)]
pub struct MatView<'a> {
    pub tensor: &'a Tensor,
    pub rows: usize,
    pub cols: usize,
    /// First column within a row of the underlying tensor.
    pub col: usize,
    /// Elements from one row to the next.
    pub stride: usize,
}

impl<'a> MatView<'a> {
    /// A whole 2-D tensor `[rows, cols]`.
    pub fn of(t: &'a Tensor) -> Result<MatView<'a>> {
        match *t.shape() {
            [rows, cols] => Ok(MatView { tensor: t, rows, cols, col: 0, stride: cols }),
            _ => Err(Error::Invalid(format!("a matrix view needs a 2-D tensor, got shape {:?}", t.shape()))),
        }
    }

    /// Columns `col..col + cols` of a 2-D tensor `[rows, width]`.
    pub fn columns(t: &'a Tensor, col: usize, cols: usize) -> Result<MatView<'a>> {
        let m = MatView::of(t)?;
        if col + cols > m.cols {
            return Err(Error::Invalid(format!("columns {col}..{} of a tensor of shape {:?}", col + cols, t.shape())));
        }
        Ok(MatView { col, cols, ..m })
    }

    /// Element index of `(0, 0)` in the underlying buffer.
    pub fn start(&self) -> usize {
        self.tensor.offset() + self.col
    }

    /// Checks that the view is f32, has `cols` columns and at least `rows` rows that lie inside its tensor.
    pub(crate) fn check(&self, op: &'static str, what: &str, rows: usize, cols: usize) -> Result<()> {
        if self.tensor.dtype() != DType::F32 {
            return shape_err(op, format!("{what} must be f32, got {:?}", self.tensor.dtype()));
        }
        if self.cols != cols || self.rows < rows {
            return shape_err(
                op,
                format!("{what} is [{}, {}], expected [{rows}, {cols}] (rows may be more)", self.rows, self.cols),
            );
        }
        if self.col + self.cols > self.stride {
            return shape_err(
                op,
                format!("{what}: columns {}..{} exceed the row stride {}", self.col, self.col + self.cols, self.stride),
            );
        }
        let end = if self.rows == 0 { 0 } else { self.col + (self.rows - 1) * self.stride + self.cols };
        if end > self.tensor.numel() {
            return shape_err(
                op,
                format!(
                    "{what}: a [{}, {}] view with stride {} does not fit in {:?}",
                    self.rows,
                    self.cols,
                    self.stride,
                    self.tensor.shape()
                ),
            );
        }
        Ok(())
    }
}

/// How an operator learns the sequence length `L` (at most the capacity it was prepared for).
#[derive(Clone, Copy, Debug)]
pub enum SeqLen<'a> {
    /// Known on the host. The launcher keeps it in a small buffer of its own that `set_len` rewrites
    /// between frames without re-preparing anything.
    Fixed(usize),
    /// Read when the kernels run from the first element of a u32 tensor written by earlier GPU work
    /// (a voxel counter, say); values above the capacity are clamped to it.
    Device(&'a Tensor),
}

/// The length buffer an operator binds, and whether the host may rewrite it.
#[derive(Clone, Debug)]
pub(crate) struct LenBuffer {
    pub tensor: Tensor,
    owned: bool,
    capacity: usize,
}

impl LenBuffer {
    pub fn new(gpu: &Gpu, op: &'static str, len: SeqLen, capacity: usize) -> Result<LenBuffer> {
        match len {
            SeqLen::Fixed(l) => {
                if l > capacity {
                    return shape_err(op, format!("sequence length {l} exceeds the capacity {capacity}"));
                }
                Ok(LenBuffer { tensor: gpu.upload(&[l as u32], &[1])?, owned: true, capacity })
            }
            SeqLen::Device(t) => {
                if t.dtype() != DType::U32 || t.numel() < 1 {
                    return shape_err(
                        op,
                        format!("the length tensor must be u32 with an element, got {:?} {:?}", t.dtype(), t.shape()),
                    );
                }
                Ok(LenBuffer { tensor: t.clone(), owned: false, capacity })
            }
        }
    }

    pub fn set(&self, gpu: &Gpu, op: &'static str, l: usize) -> Result<()> {
        if !self.owned {
            return Err(Error::Invalid(format!(
                "{op}: the sequence length is read from a GPU tensor, not set by the host"
            )));
        }
        if l > self.capacity {
            return shape_err(op, format!("sequence length {l} exceeds the capacity {}", self.capacity));
        }
        gpu.write(&self.tensor, &[l as u32])
    }
}
