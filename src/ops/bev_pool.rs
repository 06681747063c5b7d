//! Lift-splat with BEV pool v2 (docs/model.md §2.5, `shaders/bev_pool.wgsl`). The frustum-point →
//! BEV-cell map depends only on the calibration: [`BevPool::new`] computes it on the host (float64, from
//! the float32 frustum of the original) and sorts the kept points by cell into per-cell intervals; per
//! frame one dispatch turns the context channels-last (`shaders/bev_pool_context.wgsl`, so a point's
//! channels are read as vec4s) and one sums `depth_prob * context` over each cell's interval.

use super::check_f32;
use super::matmul::idx;
use crate::calib::{inverse3, mul3, CameraCalib, Mat3};
use crate::error::{shape_err, Error, Result};
use crate::gpu::{shader_params, DType, Gpu, Kernel, Shader, Tensor};
pub use crate::types::bev_pool::{BevGrid, BevPoolDesc};
use crate::types::Tol;

pub const SHADER: Shader = Shader { name: "bev_pool", parts: &[include_str!("../../shaders/bev_pool.wgsl")] };
pub const CONTEXT_SHADER: Shader =
    Shader { name: "bev_pool_context", parts: &[include_str!("../../shaders/bev_pool_context.wgsl")] };

shader_params! {
    /// `bev_pool.wgsl`'s uniform: cells `[gx * gy]`, channels and their quads, and the tensors' offsets.
    pub struct Params { pub cells: u32, pub channels: u32, pub c4: u32, pub groups: u32, pub depth_off: u32, pub out_off: u32 }
}

shader_params! {
    /// `bev_pool_context.wgsl`'s uniform.
    pub struct ContextParams { pub pixels: u32, pub hw: u32, pub channels: u32, pub c4: u32, pub ctx_off: u32 }
}

/// Most channel quads one thread accumulates (the shader's accumulator array): 32 channels.
pub const MAX_QUADS_PER_THREAD: usize = 8;

/// float32 `torch.linspace(start, end, n)[i]`: `start + i*step` for the first half, `end - (n-1-i)*step`
/// for the rest, `step = (end - start) / (n - 1)` in float32.
pub fn linspace_f32(start: f32, end: f32, n: usize, i: usize) -> f32 {
    if n <= 1 {
        return start;
    }
    let step = (end - start) / (n - 1) as f32;
    if i < n / 2 {
        start + step * i as f32
    } else {
        end - step * (n - 1 - i) as f32
    }
}

/// A lift-splat prepared for one calibration: the per-cell intervals of the sorted frustum points on the GPU.
pub struct BevPool {
    pub desc: BevPoolDesc,
    ncam: usize,
    depth_count: usize,
    kept: usize,
    nonempty_cells: usize,
    max_interval: usize,
    ranges: Tensor,
    ranks: Tensor,
    quads_per_thread: usize,
}

/// The two dispatches of a lift-splat (run in this order) and the channels-last context they share.
#[derive(Debug)]
pub struct BevPoolKernels {
    pub context: Kernel,
    pub pool: Kernel,
    pub context_t: Tensor,
}

impl BevPoolKernels {
    pub fn all(&self) -> [&Kernel; 2] {
        [&self.context, &self.pool]
    }
}

impl BevPool {
    /// `cams` carry `sensor2keyego` (docs/model.md §1). Computes every frustum point's cell: frustum
    /// `(u, v, d)` (float32 linspace / arange as the original), `q = post_rot⁻¹ ((u,v,d) - post_tran)`,
    /// ego `= (R K⁻¹) (q_x q_z, q_y q_z, q_z) + t`, cell = truncation toward zero of `(ego - lower) / step`,
    /// kept when inside the grid (all in float64); then sorts the kept points by cell (stable).
    pub fn new(gpu: &Gpu, cams: &[CameraCalib], desc: &BevPoolDesc) -> Result<BevPool> {
        const OP: &str = "bev_pool";
        desc.validate()?;
        if cams.is_empty() {
            return shape_err(OP, "no cameras");
        }
        let [gx, gy, _] = desc.grid.size();
        let cells = gx * gy;
        let d = desc.depth_count();
        let ([hin, win], [h, w], c) = (desc.input_hw, desc.feature_hw, desc.channels);
        let hw = h * w;
        idx(OP, cams.len() * d * hw)?;
        idx(OP, cams.len() * c * hw)?;
        idx(OP, c * cells)?;
        let us: Vec<f64> = (0..w).map(|j| linspace_f32(0.0, (win - 1) as f32, w, j) as f64).collect();
        let vs: Vec<f64> = (0..h).map(|i| linspace_f32(0.0, (hin - 1) as f32, h, i) as f64).collect();
        let ds: Vec<f64> = (0..d).map(|k| (desc.depth_bins[0] + k as f64 * desc.depth_bins[2]) as f32 as f64).collect();
        let lower = [desc.grid.x[0], desc.grid.y[0], desc.grid.z[0]];
        let step = [desc.grid.x[2], desc.grid.y[2], desc.grid.z[2]];
        let size = desc.grid.size().map(|v| v as f64);
        // (cell, depth index, pixel) of every kept point, in frustum order (cam, k, i, j).
        let mut kept: Vec<(u32, u32, u32)> = Vec::new();
        for (ci, cam) in cams.iter().enumerate() {
            cam.validate(&format!("{OP}: camera {ci}"))?;
            let inv_post = inverse3(&cam.post_rot)?;
            let r: Mat3 = std::array::from_fn(|a| std::array::from_fn(|b| cam.sensor2ego[a][b]));
            let combine = mul3(&r, &inverse3(&cam.intrinsics)?);
            let t = [cam.sensor2ego[0][3], cam.sensor2ego[1][3], cam.sensor2ego[2][3]];
            for (k, &dk) in ds.iter().enumerate() {
                for (i, &v) in vs.iter().enumerate() {
                    for (j, &u) in us.iter().enumerate() {
                        let a = [u - cam.post_tran[0], v - cam.post_tran[1], dk - cam.post_tran[2]];
                        let q: [f64; 3] = std::array::from_fn(|r| (0..3).map(|s| inv_post[r][s] * a[s]).sum());
                        let pc = [q[0] * q[2], q[1] * q[2], q[2]];
                        let mut cell = [0usize; 3];
                        let mut inside = true;
                        for ax in 0..3 {
                            let e = (0..3).map(|s| combine[ax][s] * pc[s]).sum::<f64>() + t[ax];
                            let g = ((e - lower[ax]) / step[ax]).trunc();
                            inside &= g >= 0.0 && g < size[ax];
                            cell[ax] = if inside { g as usize } else { 0 };
                        }
                        if inside {
                            let pix = i * w + j;
                            kept.push((
                                (cell[1] * gx + cell[0]) as u32,
                                ((ci * d + k) * hw + pix) as u32,
                                (ci * hw + pix) as u32,
                            ));
                        }
                    }
                }
            }
        }
        // Counting sort by cell keeps the frustum order inside a cell.
        let mut ranges = vec![0u32; 2 * cells];
        for &(cell, _, _) in &kept {
            ranges[2 * cell as usize + 1] += 1;
        }
        let mut at = 0u32;
        for cell in 0..cells {
            ranges[2 * cell] = at;
            at += ranges[2 * cell + 1];
        }
        let mut next: Vec<u32> = (0..cells).map(|cell| ranges[2 * cell]).collect();
        let mut ranks = vec![0u32; 2 * kept.len()];
        for &(cell, di, pix) in &kept {
            let r = next[cell as usize] as usize;
            next[cell as usize] += 1;
            ranks[2 * r] = di;
            ranks[2 * r + 1] = pix;
        }
        let lens = ranges.iter().skip(1).step_by(2);
        let nonempty_cells = lens.clone().filter(|&&l| l > 0).count();
        let max_interval = lens.copied().max().unwrap_or(0) as usize;
        Ok(BevPool {
            desc: *desc,
            ncam: cams.len(),
            depth_count: d,
            kept: kept.len(),
            nonempty_cells,
            max_interval,
            ranges: gpu.upload(&ranges, &[cells, 2])?,
            ranks: gpu.upload(&ranks, &[kept.len(), 2])?,
            quads_per_thread: if gpu.is_cpu() { MAX_QUADS_PER_THREAD.min(c.div_ceil(4)) } else { 1 },
        })
    }

    /// Channel quads one thread accumulates (1 to [`MAX_QUADS_PER_THREAD`]; default: all channels, up to
    /// 32, on CPU adapters, where every load costs, else 1 so neighbouring threads share a pixel's row).
    pub fn with_quads_per_thread(mut self, v: usize) -> Result<BevPool> {
        if !(1..=MAX_QUADS_PER_THREAD).contains(&v) {
            return Err(Error::Invalid(format!(
                "bev_pool: {v} channel quads per thread (1 to {MAX_QUADS_PER_THREAD})"
            )));
        }
        self.quads_per_thread = v;
        Ok(self)
    }

    /// Frustum points inside the grid.
    pub fn kept_points(&self) -> usize {
        self.kept
    }
    /// Cells with at least one frustum point (the intervals).
    pub fn intervals(&self) -> usize {
        self.nonempty_cells
    }
    /// The most frustum points of one cell.
    pub fn max_interval(&self) -> usize {
        self.max_interval
    }
    /// `[ncam, D, h, w]`.
    pub fn depth_shape(&self) -> [usize; 4] {
        let [h, w] = self.desc.feature_hw;
        [self.ncam, self.depth_count, h, w]
    }
    /// `[ncam, C, h, w]`.
    pub fn context_shape(&self) -> [usize; 4] {
        let [h, w] = self.desc.feature_hw;
        [self.ncam, self.desc.channels, h, w]
    }
    /// `[C, Y, X]`.
    pub fn out_shape(&self) -> [usize; 3] {
        let [gx, gy, _] = self.desc.grid.size();
        [self.desc.channels, gy, gx]
    }
    /// Bytes one run reads and writes at least: both inputs once, the intervals, the output.
    pub fn bytes_moved(&self) -> u64 {
        let n = |s: &[usize]| s.iter().product::<usize>() as u64;
        4 * (n(&self.depth_shape()) + n(&self.context_shape()) + n(&self.out_shape()))
            + self.ranges.byte_len()
            + self.ranks.byte_len()
    }

    /// `out [C, Y, X] = pool(depth_prob [ncam, D, h, w] * context [ncam, C, h, w])`; every cell is written.
    /// Allocates the channels-last copy of the context the two dispatches share.
    pub fn kernels(&self, gpu: &Gpu, depth_prob: &Tensor, context: &Tensor, out: &Tensor) -> Result<BevPoolKernels> {
        const OP: &str = "bev_pool";
        check_f32(OP, &[depth_prob, context, out])?;
        for (t, want, what) in [
            (depth_prob, &self.depth_shape()[..], "depth_prob"),
            (context, &self.context_shape()[..], "context"),
            (out, &self.out_shape()[..], "output"),
        ] {
            if t.shape() != want {
                return shape_err(OP, format!("{what} must be {want:?}, got {:?}", t.shape()));
            }
        }
        let [c, gy, gx] = self.out_shape();
        let [h, w] = self.desc.feature_hw;
        let v = self.quads_per_thread;
        let c4 = c.div_ceil(4).next_multiple_of(v);
        let pixels = self.ncam * h * w;
        for t in [depth_prob, context, out] {
            idx(OP, t.offset() + t.numel())?;
        }
        let context_t = gpu.zeros(&[pixels, 4 * c4], DType::F32)?;
        let params = ContextParams {
            pixels: idx(OP, pixels)?,
            hw: idx(OP, h * w)?,
            channels: idx(OP, c)?,
            c4: idx(OP, c4)?,
            ctx_off: idx(OP, context.offset())?,
        };
        let label = format!("bev_pool {}x{}x{h}x{w} -> {c}x{gy}x{gx}", self.ncam, self.depth_count);
        let ctx_kernel = gpu.kernel(
            format!("{label} context"),
            gpu.pipeline(&CONTEXT_SHADER, "main", &[])?,
            &params,
            &[context, &context_t],
            gpu.grid(((pixels * c4) as u64).div_ceil(256))?,
        )?;
        let groups = c4 / v;
        let params = Params {
            cells: idx(OP, gx * gy)?,
            channels: idx(OP, c)?,
            c4: idx(OP, c4)?,
            groups: idx(OP, groups)?,
            depth_off: idx(OP, depth_prob.offset())?,
            out_off: idx(OP, out.offset())?,
        };
        let threads = idx(OP, gx * gy * groups)?;
        let pool = gpu.kernel(
            format!("{label} pool (v{v})"),
            gpu.pipeline(&SHADER, "main", &[("V", v as f64)])?,
            &params,
            &[&self.ranges, &self.ranks, depth_prob, &context_t, out],
            gpu.grid((threads as u64).div_ceil(256))?,
        )?;
        Ok(BevPoolKernels { context: ctx_kernel, pool, context_t })
    }
}

/// A cell sums `n` products `depth * context` (inputs in [0, 1] x [-1, 1]) in float32 in frustum order
/// against a float64 reference: the GEMM's dot-product bound for `n` terms.
pub fn tolerance(max_interval: usize) -> Tol {
    super::gemm::tolerance(max_interval)
}
