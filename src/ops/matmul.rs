//! What the matrix-product operators (gemm, conv2d, conv_transpose2d) share: the two register-blocked
//! cores (`shaders/matmul_subgroup.wgsl`, `shaders/matmul_tiled.wgsl`), the choice between them per
//! adapter, and the fused epilogue (`shaders/matmul_epilogue.wgsl`).
//!
//! Each operator is one WGSL "operand part" (its params, `load_a`, `load_b4`, `store`) composed with
//! either core, so blocking and sharing strategies live in one place.

use super::elementwise::Act;
use crate::error::{shape_err, Error, Result};
use crate::gpu::{DType, Gpu, Kernel, Shader, ShaderParams, Tensor};
pub use crate::types::params::WeightStorage;

pub const EPILOGUE: &str = include_str!("../../shaders/matmul_epilogue.wgsl");
pub const COMMON: &str = include_str!("../../shaders/matmul_common.wgsl");
/// Reading weights stored as f32 or as packed halves (see [`WeightStorage`]).
pub const PACKED: &str = include_str!("../../shaders/packed_weights.wgsl");
pub const SUBGROUP_CORE: &str = include_str!("../../shaders/matmul_subgroup.wgsl");
/// The subgroup core with 32 rows per thread (a 128 x 64 tile): half the B loads per multiply-add, for
/// products with many rows.
pub const SUBGROUP_TALL_CORE: &str = include_str!("../../shaders/matmul_subgroup_tall.wgsl");
/// The subgroup core with 64 rows per thread (a 256 x 64 tile): half the B loads of the 128-row tile again,
/// ~1.1x its speed on lavapipe at 1024³ and 2048³ (CHANGELOG.md, "Dense kernels").
pub const SUBGROUP_256_CORE: &str = include_str!("../../shaders/matmul_subgroup_256.wgsl");
/// The subgroup core with a 64 x 32 tile (32 threads): for products whose N would leave half of the last
/// 64-column tile idle (N = 96, 24, ...).
pub const SUBGROUP_NARROW_CORE: &str = include_str!("../../shaders/matmul_subgroup_narrow.wgsl");
pub const TILED_CORE: &str = include_str!("../../shaders/matmul_tiled.wgsl");
/// The cores' K-step hook for operand parts that run every step.
pub const K_DENSE: &str = include_str!("../../shaders/matmul_k_dense.wgsl");

/// Environment variable forcing a core: `subgroup` or `tiled`.
pub const MATMUL_ENV: &str = "BEVDILATION_MATMUL";

/// How a workgroup shares operands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MatmulCore {
    /// A shared across a subgroup by shuffles, no workgroup memory (fastest on lavapipe, see docs/benchmarks.md).
    Subgroup,
    /// A and B staged in workgroup memory (the standard for discrete GPUs; needs no subgroups).
    Tiled,
}

impl MatmulCore {
    /// The cores this device can run.
    pub fn available(gpu: &Gpu) -> Vec<MatmulCore> {
        let mut v = vec![MatmulCore::Tiled];
        // The subgroup core is written for 8-lane subgroups (lavapipe's).
        if gpu.subgroup_size() == Some(8) {
            v.insert(0, MatmulCore::Subgroup);
        }
        v
    }

    /// The core to use: [`MATMUL_ENV`] when set to an available core, else subgroup sharing on CPU
    /// adapters that have it and workgroup-memory tiling everywhere else.
    pub fn for_gpu(gpu: &Gpu) -> MatmulCore {
        let avail = MatmulCore::available(gpu);
        let forced = match std::env::var(MATMUL_ENV).as_deref() {
            Ok("subgroup") => Some(MatmulCore::Subgroup),
            Ok("tiled") => Some(MatmulCore::Tiled),
            _ => None,
        };
        match forced {
            Some(c) if avail.contains(&c) => c,
            _ if gpu.is_cpu() && avail.contains(&MatmulCore::Subgroup) => MatmulCore::Subgroup,
            _ => MatmulCore::Tiled,
        }
    }
}

/// An operand part composed with every core (the subgroup core in three tile heights and a narrow tile).
#[derive(Clone, Copy, Debug)]
pub struct MatmulShaders {
    pub subgroup: Shader,
    pub subgroup_tall: Shader,
    pub subgroup_256: Shader,
    pub subgroup_narrow: Shader,
    pub tiled: Shader,
}

/// Rows of the subgroup core's tall tile.
pub const TALL_ROWS: usize = 128;
/// Rows of the subgroup core's tallest tile.
pub const ROWS_256: usize = 256;

impl MatmulShaders {
    pub fn get(&self, core: MatmulCore) -> &Shader {
        match core {
            MatmulCore::Subgroup => &self.subgroup,
            MatmulCore::Tiled => &self.tiled,
        }
    }
    /// The shader and its tile height for an `m`-row product on `core`: the tallest subgroup tile (256 or
    /// 128 rows) that wastes no more rows than the 64-row one (m a multiple of the tile) or little (m at
    /// least 4 tiles), else the 64-row tile.
    pub fn for_rows(&self, core: MatmulCore, m: usize) -> (&Shader, usize) {
        let fits = |rows: usize| m.is_multiple_of(rows) || m >= 4 * rows;
        match core {
            MatmulCore::Subgroup if fits(ROWS_256) => (&self.subgroup_256, ROWS_256),
            MatmulCore::Subgroup if fits(TALL_ROWS) => (&self.subgroup_tall, TALL_ROWS),
            _ => (self.get(core), 64),
        }
    }
    /// The shader and its tile width for an `n`-column product with 64-row tiles on `core`: the narrow
    /// subgroup tile (32 columns) where it computes fewer columns than the 64-wide one (n mod 64 in 1..=32),
    /// else the 64-column tile.
    pub fn for_cols(&self, core: MatmulCore, n: usize) -> (&Shader, usize) {
        match core {
            MatmulCore::Subgroup if n.div_ceil(32) * 32 < n.div_ceil(64) * 64 => (&self.subgroup_narrow, 32),
            _ => (self.get(core), 64),
        }
    }
    pub fn all(&self) -> [Shader; 5] {
        [self.subgroup, self.subgroup_tall, self.subgroup_256, self.subgroup_narrow, self.tiled]
    }
}

/// Builds the [`MatmulShaders`] of an operand part: `matmul_shaders!("gemm", "../../shaders/gemm.wgsl")`.
#[macro_export]
#[doc(hidden)]
macro_rules! matmul_shaders {
    ($name:literal, $file:literal) => {
        $crate::matmul_shaders!(@parts $name, $file, $crate::ops::matmul::K_DENSE)
    };
    // The operand part defines its own `mm_k_next` (it skips all-zero K steps).
    ($name:literal, $file:literal, skips_k) => {
        $crate::matmul_shaders!(@parts $name, $file, "")
    };
    (@parts $name:literal, $file:literal, $k_steps:expr) => {
        $crate::ops::matmul::MatmulShaders {
            subgroup: $crate::matmul_shaders!(@core $name, "+subgroup", $file, $k_steps, SUBGROUP_CORE),
            subgroup_tall: $crate::matmul_shaders!(@core $name, "+subgroup_tall", $file, $k_steps, SUBGROUP_TALL_CORE),
            subgroup_256: $crate::matmul_shaders!(@core $name, "+subgroup_256", $file, $k_steps, SUBGROUP_256_CORE),
            subgroup_narrow: $crate::matmul_shaders!(@core $name, "+subgroup_narrow", $file, $k_steps, SUBGROUP_NARROW_CORE),
            tiled: $crate::matmul_shaders!(@core $name, "+tiled", $file, $k_steps, TILED_CORE),
        }
    };
    // One core's shader: the shared parts, the operand part, its K steps, the core.
    (@core $name:literal, $suffix:literal, $file:literal, $k_steps:expr, $core:ident) => {
        $crate::gpu::Shader {
            name: concat!($name, $suffix),
            parts: &[
                $crate::gpu::ACTIVATION,
                $crate::ops::matmul::EPILOGUE,
                $crate::ops::matmul::COMMON,
                $crate::ops::matmul::PACKED,
                include_str!($file),
                $k_steps,
                $crate::ops::matmul::$core,
            ],
        }
    };
}

impl WeightStorage {
    /// Uploads `data` (already in the layout its kernel reads) in this storage.
    pub fn upload(self, gpu: &Gpu, data: &[f32], shape: &[usize]) -> Result<Tensor> {
        match self {
            WeightStorage::F32 => gpu.upload(data, shape),
            WeightStorage::F16 => gpu.upload(&checked_f16(data)?, shape),
        }
    }

    /// The values the kernels read for `data`: itself for f32, each rounded to f16 (see [`to_f16`]) for f16.
    /// What a CPU reference must be fed to match the f16 mode.
    pub fn rounded(self, data: &[f32]) -> Vec<f32> {
        match self {
            WeightStorage::F32 => data.to_vec(),
            WeightStorage::F16 => to_f16(data).into_iter().map(half::f16::to_f32).collect(),
        }
    }

    /// The storage of a weight tensor (an error for dtypes that are neither).
    pub(crate) fn of(op: &'static str, t: &Tensor) -> Result<WeightStorage> {
        match t.dtype() {
            DType::F32 => Ok(WeightStorage::F32),
            DType::F16 => Ok(WeightStorage::F16),
            d => shape_err(op, format!("a weight must be f32 or f16, got {d:?}")),
        }
    }

    /// The value of an operand part's `*_F16` override constant.
    pub(crate) fn constant(self) -> f64 {
        (self == WeightStorage::F16) as u32 as f64
    }
}

/// f32 -> IEEE binary16, rounded to nearest, ties to even: magnitudes from 65520 on (the largest half,
/// 65504, plus half its ulp) become ±inf, those up to 2^-25 (half the smallest subnormal) ±0, subnormals
/// keep what bits they can, NaN stays NaN (`half::f16::from_f32`; edge cases in tests/it/f16_weights.rs).
pub fn to_f16(data: &[f32]) -> Vec<half::f16> {
    data.iter().map(|&v| half::f16::from_f32(v)).collect()
}

/// [`to_f16`], an error when a finite value overflows to ±inf (|v| ≥ 65520): such a weight needs f32
/// storage.
pub fn checked_f16(data: &[f32]) -> Result<Vec<half::f16>> {
    let h = to_f16(data);
    match data.iter().zip(&h).position(|(v, h)| v.is_finite() && h.is_infinite()) {
        Some(i) => Err(Error::Invalid(format!(
            "a weight value {:e} (element {i}) overflows f16 (|w| <= 65504): store these weights as f32 (no --f16-weights)",
            data[i]
        ))),
        None => Ok(h),
    }
}

/// Where a residual is added: before the activation (`relu(bn(conv(x)) + x)`) or after it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ResidualAt {
    BeforeAct = 1,
    AfterAct = 2,
}

/// What runs on each output value before it is stored:
/// `post(act(acc + bias[ch] + residual?) + residual?)`, `post(v) = v * scale[ch] + shift[ch]`.
#[derive(Clone, Debug)]
pub struct Epilogue {
    pub act: Act,
    /// One value per output channel.
    pub bias: Option<Tensor>,
    /// A tensor shaped like the output.
    pub residual: Option<(Tensor, ResidualAt)>,
    /// Per-channel `(scale, shift)`, e.g. a BatchNorm that follows an add.
    pub post: Option<(Tensor, Tensor)>,
}

impl Default for Epilogue {
    fn default() -> Self {
        Epilogue { act: Act::None, bias: None, residual: None, post: None }
    }
}

impl Epilogue {
    pub fn act(act: Act) -> Epilogue {
        Epilogue { act, ..Default::default() }
    }
    pub fn with_bias(mut self, bias: &Tensor) -> Epilogue {
        self.bias = Some(bias.clone());
        self
    }
    pub fn with_residual(mut self, res: &Tensor, at: ResidualAt) -> Epilogue {
        self.residual = Some((res.clone(), at));
        self
    }
    pub fn with_post(mut self, scale: &Tensor, shift: &Tensor) -> Epilogue {
        self.post = Some((scale.clone(), shift.clone()));
        self
    }

    fn constants(&self) -> Vec<(&'static str, f64)> {
        vec![
            ("ACT", self.act.code()),
            ("HAS_BIAS", self.bias.is_some() as u32 as f64),
            ("RES", self.residual.as_ref().map_or(0.0, |(_, at)| *at as u32 as f64)),
            ("HAS_POST", self.post.is_some() as u32 as f64),
        ]
    }

    /// Checks the epilogue tensors against an output of `out_numel` elements and `channels` channels.
    fn validate(&self, op: &'static str, out_numel: usize, channels: usize) -> Result<()> {
        let per_channel = |t: &Tensor, what: &str| -> Result<()> {
            if t.dtype() != DType::F32 || t.numel() != channels || t.offset() != 0 {
                return shape_err(
                    op,
                    format!("{what} must be a standalone f32 tensor of {channels} values, got {:?}", t.shape()),
                );
            }
            Ok(())
        };
        if let Some(b) = &self.bias {
            per_channel(b, "bias")?;
        }
        if let Some((s, t)) = &self.post {
            per_channel(s, "post scale")?;
            per_channel(t, "post shift")?;
        }
        if let Some((r, _)) = &self.residual {
            if r.dtype() != DType::F32 || r.numel() != out_numel {
                return shape_err(
                    op,
                    format!("residual {:?} does not match an output of {out_numel} elements", r.shape()),
                );
            }
        }
        Ok(())
    }

    /// Element offset of the residual window (0 without one).
    pub(crate) fn res_offset(&self) -> usize {
        self.residual.as_ref().map_or(0, |(r, _)| r.offset())
    }
}

/// The shape of one matrix product launch: `groups` products of `m x k` by `k x n`.
pub(crate) struct MatmulLaunch<'a, P: ShaderParams> {
    pub op: &'static str,
    pub shaders: &'a MatmulShaders,
    pub core: MatmulCore,
    pub m: usize,
    pub n: usize,
    pub groups: usize,
    /// Output channels (length of the bias / post vectors).
    pub channels: usize,
    pub constants: Vec<(&'static str, f64)>,
    pub params: P,
}

impl<P: ShaderParams> MatmulLaunch<'_, P> {
    /// Prepares the kernel with bindings a, b, out, bias, residual, post scale, post shift.
    pub fn kernel(self, gpu: &Gpu, a: &Tensor, b: &Tensor, out: &Tensor, epi: &Epilogue) -> Result<Kernel> {
        let constants = self.constants;
        if !MatmulCore::available(gpu).contains(&self.core) {
            return Err(Error::Invalid(format!("{}: the {:?} core needs 8-lane subgroups", self.op, self.core)));
        }
        let (shader, tile_rows) = self.shaders.for_rows(self.core, self.m);
        let tiles = self.m.div_ceil(tile_rows) * self.n.div_ceil(64) * self.groups;
        let label =
            format!("{} {}x{}x{} ({:?}, {tile_rows}-row tile)", self.op, self.groups, self.m, self.n, self.core);
        let grid = gpu.grid(tiles as u64)?;
        epilogue_kernel(gpu, self.op, label, shader, constants, &self.params, [a, b, out], epi, self.channels, grid)
    }
}

/// Prepares a kernel of a shader that ends in `matmul_epilogue.wgsl`: bindings a, b, out, bias,
/// residual, post scale, post shift (absent ones bound to a dummy), the epilogue's constants added.
#[allow(clippy::too_many_arguments)]
pub(crate) fn epilogue_kernel<P: ShaderParams>(
    gpu: &Gpu,
    op: &'static str,
    label: String,
    shader: &Shader,
    constants: Vec<(&'static str, f64)>,
    params: &P,
    [a, b, out]: [&Tensor; 3],
    epi: &Epilogue,
    channels: usize,
    grid: crate::gpu::Grid,
) -> Result<Kernel> {
    epilogue_kernel_with(gpu, op, label, shader, constants, params, [a, b, out], epi, channels, grid, &[])
}

/// [`epilogue_kernel`] with `extra` tensors bound after the epilogue's, from binding 8 on.
#[allow(clippy::too_many_arguments)]
pub(crate) fn epilogue_kernel_with<P: ShaderParams>(
    gpu: &Gpu,
    op: &'static str,
    label: String,
    shader: &Shader,
    mut constants: Vec<(&'static str, f64)>,
    params: &P,
    [a, b, out]: [&Tensor; 3],
    epi: &Epilogue,
    channels: usize,
    grid: crate::gpu::Grid,
    extra: &[&Tensor],
) -> Result<Kernel> {
    epi.validate(op, out.numel(), channels)?;
    // An f16 operand is a stored weight (WeightStorage::F16): its operand part reads it packed.
    for (what, t, f16_ok) in [("a", a, true), ("b", b, true), ("out", out, false)] {
        if t.dtype() != DType::F32 && !(f16_ok && t.dtype() == DType::F16) {
            return shape_err(op, format!("{what} must be f32, got {:?}", t.dtype()));
        }
    }
    constants.extend(epi.constants());
    let pipeline = gpu.pipeline(shader, "main", &constants)?;
    let dummy = gpu.zeros(&[4], DType::F32)?;
    let bias = epi.bias.as_ref().unwrap_or(&dummy);
    let res = epi.residual.as_ref().map_or(&dummy, |(r, _)| r);
    let (scale, shift) = epi.post.as_ref().map_or((&dummy, &dummy), |(s, t)| (s, t));
    let mut tensors = vec![a, b, out, bias, res, scale, shift];
    tensors.extend(extra);
    gpu.kernel(label, pipeline, params, &tensors, grid)
}

/// The `EXACT_DIV` constant of the operand parts that divide indices with `div_small`
/// (matmul_common.wgsl): its float division is exact below 2^22, so larger indices take the plain `/`.
pub(crate) fn exact_div(largest_dividend: usize) -> (&'static str, f64) {
    ("EXACT_DIV", (largest_dividend >= 1 << 22) as u32 as f64)
}

/// u32 params must hold every index: reject tensors past 2^32 elements.
pub(crate) fn idx(op: &'static str, v: usize) -> Result<u32> {
    u32::try_from(v).map_err(|_| Error::Shape { op, msg: format!("{v} does not fit the shader's 32-bit indices") })
}

/// Transposes a row-major `[rows, cols]` weight to `[cols, rows']`, each new row zero-padded to a multiple of
/// `pad` (the layout the cores read as vec4s when `pad` is 4).
pub(crate) fn transpose_padded(src: &[f32], rows: usize, cols: usize, pad: usize) -> (Vec<f32>, usize) {
    let rp = rows.next_multiple_of(pad);
    let mut t = vec![0.0; cols * rp];
    for r in 0..rows {
        for c in 0..cols {
            t[c * rp + r] = src[r * cols + c];
        }
    }
    (t, rp)
}
