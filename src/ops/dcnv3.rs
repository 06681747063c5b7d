//! DCNv3 grouped deformable sampling core (`shaders/dcnv3.wgsl`): InternImage's `DCNv3Function`
//! forward, the part of MM-DCN between `input_proj` and `output_proj` (docs/model.md §5.4).
//!
//! Everything is channels-last and chains without copies: `v = input_proj(x)` is a Linear's
//! `[H*W, C]` output reshaped to `[H, W, C]`; the offsets `[Ho, Wo, G*K*K*2]` and masks
//! `[Ho, Wo, G*K*K]` are the `offset`/`mask` Linears' outputs, or one Linear with both weight
//! matrices stacked (offset rows first) whose `[Ho, Wo, G*K*K*3]` output goes to [`dcnv3_packed`];
//! `out [Ho, Wo, C]` reshaped to `[Ho*Wo, C]` feeds `output_proj`.
//!
//! Sampling position of kernel point `p = i*K + j` (x index `i` outer) of group `g` at output pixel
//! `(ho, wo)`, in un-padded input pixels (pixel centres at integers):
//! `x = wo*stride - pad + half*(1 - s) + (i*dilation + off_x)*s`, `half = dilation*(K-1)/2` (integer
//! division), `s = offset_scale` (likewise `y` with `ho`, `j`, `off_y`). For the model (K 3, stride 1,
//! pad 1, dilation 1, s 1): `x = wo + (i-1) + off_x`. This is the CUDA kernel's formula; the PyTorch
//! version pads the input by `pad` zeros and uses `align_corners=False` grid sampling at reference
//! point `half + 0.5 + wo*stride` (normalised by the padded width), which is the same position
//! shifted by `pad`, and zero padding makes both read the same values.

use super::{check_f32, check_nonempty};
use crate::error::{shape_err, Error, Result};
use crate::gpu::{shader_params, Flops, Gpu, Kernel, Shader, Tensor};
pub use crate::types::dcnv3::Dcnv3;

const SRC: &str = include_str!("../../shaders/dcnv3.wgsl");
/// One channel per element: any channels per group.
pub const SHADER: Shader = Shader { name: "dcnv3", parts: &["alias T = f32;\n", SRC] };
/// Four channels per element: channels per group a multiple of 4, v and out windows 16-byte aligned.
pub const SHADER_VEC4: Shader = Shader { name: "dcnv3_vec4", parts: &["alias T = vec4<f32>;\n", SRC] };

/// The shader's bound on elements per thread (its accumulators `acc0..acc3`).
const MAX_ELEMS_PER_THREAD: usize = 4;

shader_params! {
    /// `dcnv3.wgsl`'s uniform (offsets and the channel sizes in units of `T`).
    pub struct Params {
        pub h_in: u32,
        pub w_in: u32,
        pub h_out: u32,
        pub w_out: u32,
        pub groups: u32,
        pub group_elems: u32,
        pub chunks: u32,
        pub k: u32,
        pub stride: u32,
        pub pad: u32,
        pub dilation: u32,
        pub offset_scale: f32,
        pub v_off: u32,
        pub off_off: u32,
        pub mask_off: u32,
        pub out_off: u32,
        pub off_stride: u32,
        pub mask_stride: u32,
        pub n: u32,
    }
}

/// `out = dcnv3(v, offset, mask)` with `v [H, W, C]`, `offset [Ho, Wo, G*K*K*2]` (x, y interleaved),
/// `mask [Ho, Wo, G*K*K]`, `out [Ho, Wo, C]`. `out` must not share a buffer with the inputs.
pub fn dcnv3(gpu: &Gpu, cfg: &Dcnv3, v: &Tensor, offset: &Tensor, mask: &Tensor, out: &Tensor) -> Result<Kernel> {
    let (ho, wo, gp) = geometry(cfg, v)?;
    expect_shape("offset", offset, &[ho, wo, 2 * gp])?;
    expect_shape("mask", mask, &[ho, wo, gp])?;
    let off = (offset.offset(), 2 * gp);
    let msk = (mask.offset(), gp);
    launch(gpu, cfg, v, offset, off, mask, msk, out)
}

/// As [`dcnv3`] with offsets and masks in one tensor `[Ho, Wo, G*K*K*3]`: per pixel the `G*K*K*2`
/// interleaved offsets, then the `G*K*K` masks (one Linear with the offset and mask weights stacked).
pub fn dcnv3_packed(gpu: &Gpu, cfg: &Dcnv3, v: &Tensor, offset_mask: &Tensor, out: &Tensor) -> Result<Kernel> {
    let (ho, wo, gp) = geometry(cfg, v)?;
    expect_shape("offset_mask", offset_mask, &[ho, wo, 3 * gp])?;
    let off = (offset_mask.offset(), 3 * gp);
    let msk = (offset_mask.offset() + 2 * gp, 3 * gp);
    launch(gpu, cfg, v, offset_mask, off, offset_mask, msk, out)
}

const OP: &str = "dcnv3";

fn expect_shape(what: &str, t: &Tensor, want: &[usize]) -> Result<()> {
    if t.shape() != want {
        return shape_err(OP, format!("{what} has shape {:?}, expected {want:?}", t.shape()));
    }
    Ok(())
}

/// Validates the configuration and `v`; returns `(H_out, W_out, G*K*K)`.
fn geometry(cfg: &Dcnv3, v: &Tensor) -> Result<(usize, usize, usize)> {
    let &[h, w, c] = v.shape() else {
        return shape_err(OP, format!("v must be [H, W, C] (channels-last), got {:?}", v.shape()));
    };
    if cfg.kernel == 0 || cfg.stride == 0 || cfg.dilation == 0 || cfg.groups == 0 {
        return shape_err(OP, format!("kernel, stride, dilation and groups must be positive: {cfg:?}"));
    }
    if !cfg.offset_scale.is_finite() {
        return shape_err(OP, format!("offset_scale must be finite, got {}", cfg.offset_scale));
    }
    if c % cfg.groups != 0 {
        return shape_err(OP, format!("{c} channels do not split into {} groups", cfg.groups));
    }
    if let Some(e) = cfg.elems_per_thread {
        if e == 0 || e > MAX_ELEMS_PER_THREAD {
            return shape_err(OP, format!("elems_per_thread must be 1..={MAX_ELEMS_PER_THREAD}, got {e}"));
        }
    }
    let (ho, wo) = cfg.out_size(h, w).ok_or_else(|| Error::Shape {
        op: OP,
        msg: format!(
            "a {0}x{0} kernel with dilation {1} and pad {2} does not fit a {h}x{w} map",
            cfg.kernel, cfg.dilation, cfg.pad
        ),
    })?;
    Ok((ho, wo, cfg.groups * cfg.points()))
}

#[allow(clippy::too_many_arguments)]
fn launch(
    gpu: &Gpu,
    cfg: &Dcnv3,
    v: &Tensor,
    offset: &Tensor,
    (off_off, off_stride): (usize, usize),
    mask: &Tensor,
    (mask_off, mask_stride): (usize, usize),
    out: &Tensor,
) -> Result<Kernel> {
    check_f32(OP, &[v, offset, mask, out])?;
    check_nonempty(OP, &[v, offset, mask, out])?;
    let (h, w, c) = (v.shape()[0], v.shape()[1], v.shape()[2]);
    let (ho, wo) = cfg.out_size(h, w).expect("validated by geometry");
    expect_shape("out", out, &[ho, wo, c])?;
    for (name, t) in [("v", v), ("offset", offset), ("mask", mask)] {
        if t.buffer() == out.buffer() {
            return Err(Error::Invalid(format!("{OP}: out shares its buffer with {name}")));
        }
    }
    let cg = c / cfg.groups;
    let lanes =
        if cg.is_multiple_of(4) && v.offset().is_multiple_of(4) && out.offset().is_multiple_of(4) { 4 } else { 1 };
    let group_elems = cg / lanes;
    let max_e = cfg.elems_per_thread.unwrap_or(4);
    let chunks = group_elems.div_ceil(max_e);
    let ept = group_elems.div_ceil(chunks);
    let n = (ho * wo * cfg.groups * chunks) as u64;
    let largest = [v, offset, mask, out].iter().map(|t| t.capacity()).max().unwrap_or(0);
    if n > u32::MAX as u64 || largest > i32::MAX as usize {
        return shape_err(OP, format!("{n} threads over a buffer of {largest} elements is too large"));
    }
    let shader = if lanes == 4 { &SHADER_VEC4 } else { &SHADER };
    let pipeline =
        gpu.pipeline(shader, "main", &[("EPT", ept as f64), ("SOFTMAX", if cfg.softmax_mask { 1.0 } else { 0.0 })])?;
    let u = |x: usize| x as u32;
    let params = Params {
        h_in: u(h),
        w_in: u(w),
        h_out: u(ho),
        w_out: u(wo),
        groups: u(cfg.groups),
        group_elems: u(group_elems),
        chunks: u(chunks),
        k: u(cfg.kernel),
        stride: u(cfg.stride),
        pad: u(cfg.pad),
        dilation: u(cfg.dilation),
        offset_scale: cfg.offset_scale,
        v_off: u(v.offset() / lanes),
        off_off: u(off_off),
        mask_off: u(mask_off),
        out_off: u(out.offset() / lanes),
        off_stride: u(off_stride),
        mask_stride: u(mask_stride),
        n: n as u32,
    };
    let label = format!("{OP}.k{}g{}cg{cg}x{lanes}e{ept}", cfg.kernel, cfg.groups);
    // Per output value and sampling point: 4 bilinear taps weighted and summed, times the mask
    // (5 multiply-adds).
    let flops = 10 * (ho * wo * c * cfg.points()) as u64;
    Ok(gpu
        .kernel(label, pipeline, &params, &[v, offset, mask, out], gpu.grid(n.div_ceil(64))?)?
        .with_flops(Flops::Fixed(flops)))
}

/// Bytes an ideal kernel moves: v, offsets and masks read once, out written once.
pub fn bytes_moved(cfg: &Dcnv3, h: usize, w: usize, c: usize) -> u64 {
    let (ho, wo) = cfg.out_size(h, w).unwrap_or((0, 0));
    let gp = cfg.groups * cfg.points();
    ((h * w * c + ho * wo * (3 * gp + c)) * 4) as u64
}
