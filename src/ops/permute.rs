//! Row permutations of `[N, C]` matrices (`shaders/permute.wgsl`): gather and scatter by a
//! permutation (optionally read back to front), reversal, and the inverse permutation. They order
//! the Mamba module's voxels along the Hilbert curve and back (see [`super::hilbert`]).
//!
//! Every launcher takes a `count` of rows to process (at most the tensors' row capacity); rows at
//! and after `count` of the output are left untouched, and `count = 0` gives a kernel that does
//! nothing. Data moves as 32-bit words, so f32, i32 and u32 tensors are all permuted bit for bit;
//! rows of a multiple of 4 words at offsets that are multiples of 4 move as vec4s (a quarter of the
//! loads and stores, which is what costs on lavapipe).

use super::matmul::idx;
use crate::error::{shape_err, Result};
use crate::gpu::{shader_params, DType, Gpu, Kernel, Shader, Tensor};

const SOURCE: &str = include_str!("../../shaders/permute.wgsl");

/// Moves one 32-bit word per thread (any row width).
pub const SHADER: Shader = Shader { name: "permute", parts: &["alias word = u32;\n", SOURCE] };

/// Moves four words per thread: rows of a multiple of 4 words at offsets that are multiples of 4.
pub const VEC4_SHADER: Shader = Shader { name: "permute_vec4", parts: &["alias word = vec4<u32>;\n", SOURCE] };

const OP: &str = "permute";

shader_params! {
    /// `permute.wgsl`'s uniform: `n` rows of `c` words (`word`s: u32 or vec4), the offsets in words.
    pub struct Params { pub n: u32, pub c: u32, pub src_off: u32, pub out_off: u32, pub perm_off: u32 }
}

/// Rows and row width of a `[N]` (one column) or `[N, C]` tensor of a 4-byte type.
fn rows(t: &Tensor, what: &str) -> Result<(usize, usize)> {
    if t.dtype().size() != 4 {
        return shape_err(OP, format!("{what} must hold 32-bit elements, got {:?}", t.dtype()));
    }
    match *t.shape() {
        [n] => Ok((n, 1)),
        [n, c] if c > 0 => Ok((n, c)),
        ref s => shape_err(OP, format!("{what} must be [N] or [N, C] with C > 0, got {s:?}")),
    }
}

fn distinct(a: &Tensor, b: &Tensor, what: &str) -> Result<()> {
    if a.buffer() == b.buffer() {
        return shape_err(OP, format!("{what} must not share a buffer (the permutation is not in place)"));
    }
    Ok(())
}

fn check_count(count: usize, ts: &[(&Tensor, usize)]) -> Result<()> {
    for (t, n) in ts {
        if count > *n {
            return shape_err(OP, format!("count {count} exceeds the {n} rows of a tensor of shape {:?}", t.shape()));
        }
    }
    Ok(())
}

fn check_perm(perm: &Tensor, what: &str) -> Result<usize> {
    if perm.dtype() != DType::U32 || perm.shape().len() != 1 {
        return shape_err(OP, format!("{what} must be a [N] u32 tensor, got {:?} {:?}", perm.dtype(), perm.shape()));
    }
    idx(OP, perm.offset() + perm.numel())?;
    Ok(perm.numel())
}

/// Validates a source/output pair and returns the row width.
fn pair(src: &Tensor, out: &Tensor, count: usize) -> Result<usize> {
    let (sn, c) = rows(src, "src")?;
    let (on, oc) = rows(out, "out")?;
    if src.dtype() != out.dtype() || c != oc {
        return shape_err(
            OP,
            format!("src {:?} {:?} and out {:?} {:?} differ", src.dtype(), src.shape(), out.dtype(), out.shape()),
        );
    }
    distinct(src, out, "src and out")?;
    check_count(count, &[(src, sn), (out, on)])?;
    idx(OP, src.offset() + sn * c)?;
    idx(OP, out.offset() + on * c)?;
    Ok(c)
}

fn launch(
    gpu: &Gpu,
    entry: &str,
    reverse: bool,
    count: usize,
    c: usize,
    tensors: &[&Tensor],
    perm_off: usize,
) -> Result<Kernel> {
    // Rows of a multiple of 4 words at 4-word offsets move as vec4s: a quarter of the loads and stores.
    let vec4 = entry != "invert" && c.is_multiple_of(4) && tensors[..2].iter().all(|t| t.offset().is_multiple_of(4));
    let w = if vec4 { 4 } else { 1 };
    let threads = if entry == "invert" { count } else { count * c / w };
    let params = Params {
        n: idx(OP, count)?,
        c: idx(OP, c / w)?,
        src_off: idx(OP, tensors[0].offset() / w)?,
        out_off: idx(OP, tensors[1].offset() / w)?,
        perm_off: idx(OP, perm_off)?,
    };
    idx(OP, threads)?;
    let shader = if vec4 { &VEC4_SHADER } else { &SHADER };
    let pipeline = gpu.pipeline(shader, entry, &[("REVERSE", reverse as u32 as f64)])?;
    let label = format!("{OP}.{entry}{}{}", if reverse { ".reversed" } else { "" }, if vec4 { ".vec4" } else { "" });
    gpu.kernel(label, pipeline, &params, tensors, gpu.grid(threads.div_ceil(256) as u64)?)
}

/// `out[i, :] = src[perm[i], :]` for `i < count` (with `reverse`, `out[i, :] = src[perm[count-1-i], :]`).
/// A `perm` entry `>= count` gives a zero row.
pub fn gather(gpu: &Gpu, src: &Tensor, perm: &Tensor, count: usize, reverse: bool, out: &Tensor) -> Result<Kernel> {
    let c = pair(src, out, count)?;
    check_count(count, &[(perm, check_perm(perm, "perm")?)])?;
    distinct(perm, out, "perm and out")?;
    launch(gpu, "gather", reverse, count, c, &[src, out, perm], perm.offset())
}

/// `out[perm[i], :] = src[i, :]` for `i < count` (with `reverse`, `out[perm[count-1-i], :] = src[i, :]`), the
/// inverse of [`gather`] with the same arguments. A `perm` entry `>= count` drops its row; when `perm` is
/// not a permutation of `0..count` some rows of `out` are not written, and rows written twice get either value.
pub fn scatter(gpu: &Gpu, src: &Tensor, perm: &Tensor, count: usize, reverse: bool, out: &Tensor) -> Result<Kernel> {
    let c = pair(src, out, count)?;
    check_count(count, &[(perm, check_perm(perm, "perm")?)])?;
    distinct(perm, out, "perm and out")?;
    launch(gpu, "scatter", reverse, count, c, &[src, out, perm], perm.offset())
}

/// `out[i, :] = src[count-1-i, :]` for `i < count`: the first `count` rows back to front.
pub fn reverse(gpu: &Gpu, src: &Tensor, count: usize, out: &Tensor) -> Result<Kernel> {
    let c = pair(src, out, count)?;
    launch(gpu, "reverse", false, count, c, &[src, out], 0)
}

/// `inv[perm[i]] = i` for `i < count`: the inverse of a permutation of `0..count` (entries `>= count` are
/// dropped, and then some entries of `inv` are not written).
pub fn invert(gpu: &Gpu, perm: &Tensor, count: usize, inv: &Tensor) -> Result<Kernel> {
    let n = check_perm(perm, "perm")?;
    let m = check_perm(inv, "inv")?;
    distinct(perm, inv, "perm and inv")?;
    check_count(count, &[(perm, n), (inv, m)])?;
    launch(gpu, "invert", false, count, 1, &[perm, inv], 0)
}
