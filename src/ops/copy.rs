//! Strided block copies (concatenation, writing into a channel range) and fills (`shaders/copy.wgsl`).
//!
//! Producers mostly write straight into views of a concatenation ([`Tensor::view`]); these kernels
//! are the fallback. Elements move as 4-byte words: f32, u32 and i32 tensors alike (not f16).

use super::check_nonempty;
use crate::error::{shape_err, Result};
use crate::gpu::{shader_params, Element, Gpu, Kernel, Shader, Tensor};

pub const SHADER: Shader = Shader { name: "copy", parts: &[include_str!("../../shaders/copy.wgsl")] };

const OP: &str = "copy";

shader_params! {
    /// `copy.wgsl`'s uniform: `n` words as rows of `len`, each side's offset and row stride, and the fill
    /// value's bits.
    pub struct Params {
        pub n: u32,
        pub len: u32,
        pub src_off: u32,
        pub src_stride: u32,
        pub dst_off: u32,
        pub dst_stride: u32,
        pub value: u32,
    }
}

fn check_words(ts: &[&Tensor]) -> Result<()> {
    for t in ts {
        if t.dtype().size() != 4 || t.dtype() != ts[0].dtype() {
            return shape_err(OP, format!("expects 4-byte tensors of one type, got {:?} {:?}", t.dtype(), t.shape()));
        }
    }
    Ok(())
}

/// `dst = src` element for element (same element count and type, shapes may differ).
pub fn copy(gpu: &Gpu, src: &Tensor, dst: &Tensor) -> Result<Kernel> {
    if src.numel() != dst.numel() {
        return shape_err(OP, format!("source {:?} and destination {:?} differ in size", src.shape(), dst.shape()));
    }
    let n = src.numel();
    launch(gpu, src, dst, 1, n, n, 0, n)
}

/// Writes `src` into `dst` at index `start` of `axis`: the shapes agree except `dst[axis] >=
/// start + src[axis]`. A `[C,H,W]` tensor into channels `[c0, c0 + C)` of `[C_total,H,W]` is
/// `copy_into(src, dst, 0, c0)`.
pub fn copy_into(gpu: &Gpu, src: &Tensor, dst: &Tensor, axis: usize, start: usize) -> Result<Kernel> {
    let (s, d) = (src.shape(), dst.shape());
    let fits = s.len() == d.len()
        && axis < s.len()
        && s.iter().zip(d).enumerate().all(|(i, (a, b))| if i == axis { start + a <= *b } else { a == b });
    if !fits {
        return shape_err(OP, format!("{s:?} does not fit into {d:?} at index {start} of axis {axis}"));
    }
    let outer: usize = s[..axis].iter().product();
    let inner: usize = s[axis + 1..].iter().product();
    let len = s[axis] * inner;
    launch(gpu, src, dst, outer, len, len, start * inner, d[axis] * inner)
}

/// Concatenates `srcs` along `axis` into `dst`: one copy kernel per source.
pub fn concat(gpu: &Gpu, srcs: &[&Tensor], dst: &Tensor, axis: usize) -> Result<Vec<Kernel>> {
    let total: usize = srcs.iter().map(|t| t.shape().get(axis).copied().unwrap_or(0)).sum();
    if dst.shape().get(axis) != Some(&total) {
        return shape_err(OP, format!("concatenating {total} along axis {axis} into {:?}", dst.shape()));
    }
    let mut at = 0;
    let mut kernels = Vec::with_capacity(srcs.len());
    for src in srcs {
        kernels.push(copy_into(gpu, src, dst, axis, at)?);
        at += src.shape()[axis];
    }
    Ok(kernels)
}

#[allow(clippy::too_many_arguments)]
fn launch(
    gpu: &Gpu,
    src: &Tensor,
    dst: &Tensor,
    rows: usize,
    len: usize,
    src_stride: usize,
    dst_start: usize,
    dst_stride: usize,
) -> Result<Kernel> {
    check_words(&[src, dst])?;
    check_nonempty(OP, &[src, dst])?;
    if src.buffer() == dst.buffer() {
        return shape_err(OP, "source and destination must be different buffers");
    }
    let n = rows * len;
    let params = Params {
        n: n as u32,
        len: len as u32,
        src_off: src.offset() as u32,
        src_stride: src_stride as u32,
        dst_off: (dst.offset() + dst_start) as u32,
        dst_stride: dst_stride as u32,
        value: 0,
    };
    let pipeline = gpu.pipeline(&SHADER, "copy_rows", &[])?;
    gpu.kernel(format!("{OP}[{rows}x{len}]"), pipeline, &params, &[dst, src], gpu.grid(n.div_ceil(256) as u64)?)
}

/// `dst [cols, rows] = srcᵀ` for `src` read as row-major `[rows, cols]` (shapes may differ, element
/// counts must be `rows * cols`): NCHW `[C, H*W]` to channels-last `[H*W, C]` and back.
pub fn transpose(gpu: &Gpu, src: &Tensor, dst: &Tensor, rows: usize, cols: usize) -> Result<Kernel> {
    check_words(&[src, dst])?;
    check_nonempty(OP, &[src, dst])?;
    if src.numel() != rows * cols || dst.numel() != rows * cols {
        return shape_err(
            OP,
            format!("transpose of [{rows}, {cols}]: source {:?} / destination {:?}", src.shape(), dst.shape()),
        );
    }
    if src.buffer() == dst.buffer() {
        return shape_err(OP, "source and destination must be different buffers");
    }
    // The transpose reads n as the rows and len as the columns.
    let params = Params {
        n: rows as u32,
        len: cols as u32,
        src_off: src.offset() as u32,
        src_stride: cols as u32,
        dst_off: dst.offset() as u32,
        dst_stride: rows as u32,
        value: 0,
    };
    let tiles = rows.div_ceil(16) * cols.div_ceil(16);
    let pipeline = gpu.pipeline(&SHADER, "transpose", &[])?;
    gpu.kernel(format!("transpose[{rows}x{cols}]"), pipeline, &params, &[dst, src], gpu.grid(tiles as u64)?)
}

/// `dst[..] = value` (the value's type must be `dst`'s, a 4-byte one).
pub fn fill<T: Element>(gpu: &Gpu, dst: &Tensor, value: T) -> Result<Kernel> {
    if T::DTYPE != dst.dtype() || T::DTYPE.size() != 4 {
        return shape_err("fill", format!("a {:?} value into a {:?} tensor", T::DTYPE, dst.dtype()));
    }
    check_nonempty("fill", &[dst])?;
    let bits: u32 = bytemuck::cast_slice::<T, u32>(std::slice::from_ref(&value))[0];
    let n = dst.numel();
    let params = Params { n: n as u32, dst_off: dst.offset() as u32, value: bits, ..bytemuck::Zeroable::zeroed() };
    let pipeline = gpu.pipeline(&SHADER, "fill", &[])?;
    gpu.kernel("fill", pipeline, &params, &[dst], gpu.grid(n.div_ceil(256) as u64)?)
}
