//! Mamba's selective scan (mamba-ssm 1.1.2 `selective_scan_fn`, batch 1) as a chunked parallel scan
//! (`shaders/selective_scan.wgsl`): chunk end states from zero, a carry pass over the chunks, then
//! every chunk again from its carried-in state, writing y.
//!
//! In a Mamba block it chains as `in_proj → causal_conv1d → x_proj → dt_proj → selective_scan →
//! out_proj`: `x` is the conv1d output, `delta` the dt_proj output before its bias (pass the bias and
//! `delta_softplus` to fuse `softplus(delta + bias)`), `b`/`c` column views of x_proj's output and
//! `z` a column view of in_proj's output (see [`MatView::columns`]).

use super::seq::{LenBuffer, MatView, SeqLen};
use crate::error::{shape_err, Error, Result};
use crate::gpu::{shader_params, DType, Gpu, Kernel, Shader, Tensor, ACTIVATION};

const SCAN: &str = include_str!("../../shaders/selective_scan.wgsl");
/// The portable variant: B and C rows staged in workgroup memory.
pub const SHADER: Shader = Shader {
    name: "selective_scan",
    parts: &[ACTIVATION, SCAN, include_str!("../../shaders/selective_scan_workgroup.wgsl")],
};
/// For subgroups of at least 8 lanes: B and C rows shared by `subgroupBroadcast`.
pub const SHADER_SUBGROUP: Shader = Shader {
    name: "selective_scan.subgroup",
    parts: &[ACTIVATION, SCAN, include_str!("../../shaders/selective_scan_subgroup.wgsl")],
};

const OP: &str = "selective_scan";

shader_params! {
    /// `selective_scan.wgsl`'s uniform: the capacity, channels, the length's and the chunk states' offsets,
    /// and each view's offset and row stride (`_ld`).
    pub struct Params {
        pub l_max: u32,
        pub d: u32,
        pub len_off: u32,
        pub sd_off: u32,
        pub x_off: u32,
        pub x_ld: u32,
        pub dt_off: u32,
        pub dt_ld: u32,
        pub b_off: u32,
        pub b_ld: u32,
        pub c_off: u32,
        pub c_ld: u32,
        pub z_off: u32,
        pub z_ld: u32,
        pub y_off: u32,
        pub y_ld: u32,
        pub a_off: u32,
        pub dskip_off: u32,
        pub bias_off: u32,
    }
}
/// The largest state size N (`d_state`) the shader holds in registers.
pub const MAX_STATE: usize = 16;
/// Steps per chunk, chosen by measurement on lavapipe (`cargo bench --bench selective_scan`).
pub const DEFAULT_CHUNK: usize = 128;
/// Rows of B and C staged in workgroup memory at a time.
pub const DEFAULT_STAGE: usize = 32;
const WG: usize = 64;
/// Upper bounds that keep every invocation under 65535 loop iterations in all: lavapipe (Mesa 22.3)
/// silently cuts every loop short once an invocation has taken that many back-edges in total.
pub const MAX_CHUNK: usize = 8192;
pub const MAX_CHUNKS: usize = 32768;

/// The scan's inputs. `x`, `delta`, `z` are `[L_max, D]`, `b`, `c` `[L_max, N]` (views may have more
/// rows); `a` is `[D, N]` (`-exp(A_log)`, all <= 0), `d_skip` and `delta_bias` `[D]`.
#[derive(Clone, Copy, Debug)]
pub struct ScanInputs<'a> {
    pub x: MatView<'a>,
    pub delta: MatView<'a>,
    pub a: &'a Tensor,
    pub b: MatView<'a>,
    pub c: MatView<'a>,
    pub d_skip: &'a Tensor,
    /// The gate: `y *= silu(z)`.
    pub z: Option<MatView<'a>>,
    /// Added to delta before the softplus.
    pub delta_bias: Option<&'a Tensor>,
    /// `delta = softplus(delta (+ bias))` (PyTorch's softplus, linear above 20).
    pub delta_softplus: bool,
}

/// Tuning knobs; the defaults are the measured best on lavapipe.
#[derive(Clone, Copy, Debug)]
pub struct ScanConfig {
    /// Steps per chunk T.
    pub chunk: usize,
    /// Rows of B and C staged in workgroup memory at a time (at most `chunk` are used) by the portable variant.
    pub stage: usize,
    /// Share B and C rows with subgroup operations where the device has fixed subgroups of >= 8 lanes.
    pub subgroups: bool,
}

impl Default for ScanConfig {
    fn default() -> ScanConfig {
        ScanConfig { chunk: DEFAULT_CHUNK, stage: DEFAULT_STAGE, subgroups: true }
    }
}

/// A prepared scan: its three kernels, bound to its tensors, and the chunk-state scratch sized for
/// the capacity `L_max` (the rows of `x`). Run [`SelectiveScan::kernels`] in order, every frame.
#[derive(Debug)]
pub struct SelectiveScan {
    kernels: [Kernel; 3],
    len: LenBuffer,
    capacity: usize,
    chunk: usize,
    subgroups: bool,
    /// Chunk end states `[nchunks, N, D]` then chunk delta sums `[nchunks, D]`.
    _state: Tensor,
}

fn same_buffer(a: &Tensor, b: &Tensor) -> bool {
    std::ptr::eq(a.buffer(), b.buffer())
}

impl SelectiveScan {
    /// Prepares the scan of `inputs` into `y` (`[L_max, D]`) for sequences of length `len` (at most
    /// `L_max` = rows of `x`; 0 writes nothing).
    pub fn new(gpu: &Gpu, inputs: &ScanInputs, y: MatView, len: SeqLen, config: ScanConfig) -> Result<SelectiveScan> {
        let ScanInputs { x, delta, a, b, c, d_skip, z, delta_bias, delta_softplus } = *inputs;
        let (l_max, d) = (x.rows, x.cols);
        if l_max == 0 || d == 0 {
            return shape_err(OP, format!("empty x [{l_max}, {d}]"));
        }
        let n = match *a.shape() {
            [ad, n] if ad == d => n,
            _ => return shape_err(OP, format!("A must be [D={d}, N], got {:?}", a.shape())),
        };
        if n == 0 || n > MAX_STATE {
            return shape_err(OP, format!("state size N = {n} must be 1..={MAX_STATE}"));
        }
        for (t, what) in [(a, "A"), (d_skip, "D")].into_iter().chain(delta_bias.map(|t| (t, "delta_bias"))) {
            if t.dtype() != DType::F32 {
                return shape_err(OP, format!("{what} must be f32, got {:?}", t.dtype()));
            }
        }
        if d_skip.shape() != [d] {
            return shape_err(OP, format!("D must be [{d}], got {:?}", d_skip.shape()));
        }
        if let Some(bias) = delta_bias {
            if bias.shape() != [d] {
                return shape_err(OP, format!("delta_bias must be [{d}], got {:?}", bias.shape()));
            }
        }
        x.check(OP, "x", l_max, d)?;
        delta.check(OP, "delta", l_max, d)?;
        b.check(OP, "B", l_max, n)?;
        c.check(OP, "C", l_max, n)?;
        y.check(OP, "y", l_max, d)?;
        if let Some(z) = z {
            z.check(OP, "z", l_max, d)?;
        }
        let inputs: Vec<&Tensor> = [x.tensor, delta.tensor, a, b.tensor, c.tensor, d_skip]
            .into_iter()
            .chain(z.map(|z| z.tensor))
            .chain(delta_bias)
            .collect();
        if inputs.iter().any(|t| same_buffer(t, y.tensor)) {
            return Err(Error::Invalid(format!("{OP}: y must not share a buffer with an input")));
        }
        for v in [&x, &delta, &b, &c, &y].into_iter().chain(z.as_ref()) {
            if (v.start() + l_max * v.stride) as u64 > u32::MAX as u64 {
                return Err(Error::Invalid(format!("{OP}: a view reaches past 2^32 elements")));
            }
        }
        let ScanConfig { chunk, stage, subgroups } = config;
        let (shader, subgroups) = match gpu.subgroup_size() {
            Some(s) if subgroups && s >= 8 => (&SHADER_SUBGROUP, true),
            _ => (&SHADER, false),
        };
        if chunk == 0 || stage == 0 || chunk > MAX_CHUNK {
            return Err(Error::Invalid(format!(
                "{OP}: chunk must be 1..={MAX_CHUNK} and stage positive, got {config:?}"
            )));
        }
        if l_max.div_ceil(chunk) > MAX_CHUNKS {
            return Err(Error::Invalid(format!(
                "{OP}: {} chunks of {chunk} for capacity {l_max} exceed {MAX_CHUNKS}; use longer chunks",
                l_max.div_ceil(chunk)
            )));
        }
        // The subgroup variant stages nothing: one "stage" spans the chunk.
        let stage = if subgroups { chunk } else { stage.min(chunk) };
        let nv = n.div_ceil(4);
        let wg_bytes = if subgroups { 0 } else { (2 * stage * nv * 16) as u64 };
        if wg_bytes > gpu.limits().max_compute_workgroup_storage_size as u64 {
            return Err(Error::Limit {
                op: OP,
                msg: format!("staging {stage} rows of B and C ({wg_bytes} bytes)"),
                name: "max_compute_workgroup_storage_size",
                limit: gpu.limits().max_compute_workgroup_storage_size as u64,
            });
        }
        let nchunks = l_max.div_ceil(chunk);
        let state = gpu.zeros(&[nchunks * d * (n + 1)], DType::F32)?;
        let len = LenBuffer::new(gpu, OP, len, l_max)?;
        let constants = [
            ("CHUNK", chunk as f64),
            ("STAGE", stage as f64),
            ("NS", n as f64),
            ("HAS_BIAS", delta_bias.is_some() as u32 as f64),
            ("SOFTPLUS", delta_softplus as u32 as f64),
            ("GATE", z.is_some() as u32 as f64),
        ];
        let params = Params {
            l_max: l_max as u32,
            d: d as u32,
            len_off: len.tensor.offset() as u32,
            sd_off: (state.offset() + nchunks * n * d) as u32,
            x_off: x.start() as u32,
            x_ld: x.stride as u32,
            dt_off: delta.start() as u32,
            dt_ld: delta.stride as u32,
            b_off: b.start() as u32,
            b_ld: b.stride as u32,
            c_off: c.start() as u32,
            c_ld: c.stride as u32,
            z_off: z.map_or(0, |z| z.start()) as u32,
            z_ld: z.map_or(0, |z| z.stride) as u32,
            y_off: y.start() as u32,
            y_ld: y.stride as u32,
            a_off: a.offset() as u32,
            dskip_off: d_skip.offset() as u32,
            bias_off: delta_bias.map_or(0, |t| t.offset()) as u32,
        };
        // Absent optional inputs bind a read-only input in their place; the shader never reads them.
        let bias_t = delta_bias.unwrap_or(d_skip);
        let z_t = z.map_or(x.tensor, |z| z.tensor);
        let tensors: [&Tensor; 11] =
            [&len.tensor, &state, a, x.tensor, delta.tensor, b.tensor, bias_t, c.tensor, d_skip, z_t, y.tensor];
        let blocks = (nchunks * d.div_ceil(WG)) as u64;
        let pipe = |entry: &str| gpu.pipeline(shader, entry, &constants);
        let tag = format!("L{l_max}xD{d}xN{n}/T{chunk}{}", if subgroups { "/sg" } else { "" });
        let kernels = [
            gpu.kernel(format!("{OP}.state {tag}"), pipe("chunk_state")?, &params, &tensors[..7], gpu.grid(blocks)?)?,
            gpu.kernel(
                format!("{OP}.carry {tag}"),
                pipe("chunk_carry")?,
                &params,
                &tensors[..3],
                gpu.grid((n * d).div_ceil(WG) as u64)?,
            )?,
            gpu.kernel(format!("{OP}.output {tag}"), pipe("chunk_output")?, &params, &tensors, gpu.grid(blocks)?)?,
        ];
        Ok(SelectiveScan { kernels, len, capacity: l_max, chunk, subgroups, _state: state })
    }

    /// The three passes, to be run in this order.
    pub fn kernels(&self) -> [&Kernel; 3] {
        [&self.kernels[0], &self.kernels[1], &self.kernels[2]]
    }

    /// Sets the sequence length of the following runs (only for [`SeqLen::Fixed`]).
    pub fn set_len(&self, gpu: &Gpu, l: usize) -> Result<()> {
        self.len.set(gpu, OP, l)
    }

    /// The largest sequence length it was prepared for.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    pub fn chunk(&self) -> usize {
        self.chunk
    }

    /// Whether the subgroup variant was chosen.
    pub fn uses_subgroups(&self) -> bool {
        self.subgroups
    }
}
