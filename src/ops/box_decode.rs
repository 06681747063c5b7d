//! The DAL head's per-proposal index and box steps (docs/model.md §6.2-6.6, `shaders/box_decode.wgsl`):
//! splitting the top-k flat indices into class and cell (with the one-hot class), the image sampling
//! points, the box decoding with score, label and the `post_center_range` test, and the in-order
//! compaction of the kept boxes into one detections buffer (the frame's only readback).

use super::matmul::idx;
use crate::error::{shape_err, Result};
use crate::gpu::{shader_params, DType, Gpu, Kernel, Shader, Tensor};
use crate::types::box_decode::Geometry;
use crate::types::report::FrameReport;
use crate::types::Tol;

pub const SHADER: Shader = Shader { name: "box_decode", parts: &[include_str!("../../shaders/box_decode.wgsl")] };

const OP: &str = "box_decode";

shader_params! {
    /// `box_decode.wgsl`'s uniform: proposals, classes, the BEV map and its geometry; `channels` is the gathered
    /// map's (gather only).
    pub struct Params {
        pub n: u32,
        pub ncls: u32,
        pub nx: u32,
        pub plane: u32,
        pub scale_x: f32,
        pub scale_y: f32,
        pub voxel_x: f32,
        pub voxel_y: f32,
        pub min_x: f32,
        pub min_y: f32,
        pub channels: u32,
        pub _p1: u32,
        pub range_lo: [f32; 4],
        pub range_hi: [f32; 4],
    }
}
/// The most proposals (the top-k limit).
pub const MAX_PROPOSALS: usize = super::top_k::MAX_K;
/// Regression outputs per proposal: center 2, height 1, dim 3, rot 2, vel 2.
pub const REG: usize = 10;
/// Words per decoded row: box 9, score, label, keep.
pub const ROW: usize = 12;
/// Words per detection in the compacted buffer: box 9, score, label.
pub const DET: usize = 11;

/// Words of the compacted buffer for `n` proposals: the count, room for `n` detections, then the number
/// of proposals with a non-finite box or score.
pub const fn det_words(n: usize) -> usize {
    2 + DET * n
}

/// The launchers for `n` proposals of `ncls` classes on a `Y x X` map.
#[derive(Clone, Debug)]
pub struct BoxDecode {
    pub n: usize,
    pub ncls: usize,
    pub geometry: Geometry,
    params: Params,
}

fn check(t: &Tensor, dtype: DType, shape: &[usize], what: &str) -> Result<()> {
    if t.dtype() != dtype || t.shape() != shape || t.offset() != 0 {
        return shape_err(
            OP,
            format!(
                "{what} must be a whole {dtype:?} {shape:?} tensor, got {:?} {:?} at offset {}",
                t.dtype(),
                t.shape(),
                t.offset()
            ),
        );
    }
    Ok(())
}

impl BoxDecode {
    pub fn new(n: usize, ncls: usize, geometry: Geometry) -> Result<BoxDecode> {
        let g = &geometry;
        if n == 0 || n > MAX_PROPOSALS || ncls == 0 || g.nx == 0 || g.ny == 0 {
            return shape_err(
                OP,
                format!("{n} proposals (1..={MAX_PROPOSALS}), {ncls} classes, {}x{} map", g.ny, g.nx),
            );
        }
        idx(OP, ncls * g.nx * g.ny)?;
        let params = Params {
            n: n as u32,
            ncls: ncls as u32,
            nx: g.nx as u32,
            plane: (g.nx * g.ny) as u32,
            scale_x: g.scale,
            scale_y: g.scale,
            voxel_x: g.voxel[0],
            voxel_y: g.voxel[1],
            min_x: g.min[0],
            min_y: g.min[1],
            channels: 0,
            _p1: 0,
            range_lo: [g.range[0], g.range[1], g.range[2], 0.0],
            range_hi: [g.range[3], g.range[4], g.range[5], 0.0],
        };
        Ok(BoxDecode { n, ncls, geometry, params })
    }

    fn kernel(&self, gpu: &Gpu, entry: &str, tensors: &[&Tensor], threads: usize) -> Result<Kernel> {
        let pipeline = gpu.pipeline(&SHADER, entry, &[])?;
        gpu.kernel(
            format!("{OP}.{entry} {}", self.n),
            pipeline,
            &self.params,
            tensors,
            gpu.grid(threads.div_ceil(64) as u64)?,
        )
    }

    /// `top [n]` u32 flat indices `class * YX + cell` -> `prop [2, n]` u32 (class row, cell row), `onehot [n, ncls]`.
    pub fn split(&self, gpu: &Gpu, top: &Tensor, prop: &Tensor, onehot: &Tensor) -> Result<Kernel> {
        check(top, DType::U32, &[self.n], "top")?;
        check(prop, DType::U32, &[2, self.n], "prop")?;
        check(onehot, DType::F32, &[self.n, self.ncls], "onehot")?;
        self.kernel(gpu, "split", &[top, prop, onehot], self.n)
    }

    /// `out [n, C]` = `map [C, Y, X]` (a whole tensor) at each proposal's cell.
    pub fn gather(&self, gpu: &Gpu, prop: &Tensor, map: &Tensor, out: &Tensor) -> Result<Kernel> {
        let plane = self.geometry.nx * self.geometry.ny;
        let c = match *map.shape() {
            [c, y, x] if y * x == plane && c > 0 => c,
            ref s => {
                return shape_err(OP, format!("map must be [C, {}, {}], got {s:?}", self.geometry.ny, self.geometry.nx))
            }
        };
        check(prop, DType::U32, &[2, self.n], "prop")?;
        check(map, DType::F32, &[c, self.geometry.ny, self.geometry.nx], "map")?;
        check(out, DType::F32, &[self.n, c], "out")?;
        let params = Params { channels: idx(OP, c)?, ..self.params };
        let pipeline = gpu.pipeline(&SHADER, "gather", &[])?;
        let threads = idx(OP, self.n * c)? as usize;
        gpu.kernel(
            format!("{OP}.gather {}x{c}", self.n),
            pipeline,
            &params,
            &[prop, map, out],
            gpu.grid(threads.div_ceil(64) as u64)?,
        )
    }

    /// `points [n, 3]` = the ego-frame centre `(x, y, height)` of each proposal from `reg [n, 10]`.
    pub fn points(&self, gpu: &Gpu, prop: &Tensor, reg: &Tensor, points: &Tensor) -> Result<Kernel> {
        check(prop, DType::U32, &[2, self.n], "prop")?;
        check(reg, DType::F32, &[self.n, REG], "reg")?;
        check(points, DType::F32, &[self.n, 3], "points")?;
        self.kernel(gpu, "points", &[prop, reg, points], self.n)
    }

    /// `rows [n, 12]` u32 words (box, score, label, keep) and `qhs [n, ncls]` = `heat[:, cell]`.
    pub fn decode(&self, gpu: &Gpu, tensors: DecodeTensors<'_>) -> Result<Kernel> {
        let DecodeTensors { prop, reg, logits, heat, rows, qhs } = tensors;
        let plane = self.geometry.nx * self.geometry.ny;
        check(prop, DType::U32, &[2, self.n], "prop")?;
        check(reg, DType::F32, &[self.n, REG], "reg")?;
        check(logits, DType::F32, &[self.n, self.ncls], "logits")?;
        if heat.dtype() != DType::F32 || heat.numel() != self.ncls * plane || heat.offset() != 0 {
            return shape_err(
                OP,
                format!("heat must be a whole f32 [{}, {plane}] tensor, got {:?}", self.ncls, heat.shape()),
            );
        }
        check(rows, DType::U32, &[self.n, ROW], "rows")?;
        check(qhs, DType::F32, &[self.n, self.ncls], "qhs")?;
        self.kernel(gpu, "decode", &[prop, reg, logits, heat, rows, qhs], self.n)
    }

    /// `det [2 + 11 n]` u32 ([`det_words`]): the count, then the kept rows (box, score, label) in proposal
    /// order; the last word counts the proposals whose box or score is NaN or infinite.
    pub fn compact(&self, gpu: &Gpu, rows: &Tensor, det: &Tensor) -> Result<Kernel> {
        check(rows, DType::U32, &[self.n, ROW], "rows")?;
        check(det, DType::U32, &[det_words(self.n)], "det")?;
        let pipeline = gpu.pipeline(&SHADER, "compact", &[])?;
        gpu.kernel(format!("{OP}.compact {}", self.n), pipeline, &self.params, &[rows, det], gpu.grid(1)?)
    }
}

/// The tensors of [`BoxDecode::decode`].
pub struct DecodeTensors<'a> {
    pub prop: &'a Tensor,
    pub reg: &'a Tensor,
    pub logits: &'a Tensor,
    /// The sigmoid heatmap `[ncls, Y, X]`.
    pub heat: &'a Tensor,
    pub rows: &'a Tensor,
    pub qhs: &'a Tensor,
}

/// Final detections read back from the compacted buffer.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Detections {
    /// `[K]` boxes `(x, y, z_bottom, dx, dy, dz, yaw, vx, vy)`, ego frame.
    pub boxes: Vec<[f32; 9]>,
    pub scores: Vec<f32>,
    pub labels: Vec<u32>,
    /// What the frame lost on the way (read back with the boxes by `Detector::detect`; all zero when
    /// the detections come from the head alone).
    pub report: FrameReport,
}

impl Detections {
    /// Parses the words of a compacted buffer ([`det_words`]); the count of non-finite proposals goes to
    /// `report.non_finite_outputs`.
    pub fn from_words(words: &[u32]) -> Result<Detections> {
        let k = *words.first().unwrap_or(&0) as usize;
        if words.len() < DET.saturating_mul(k).saturating_add(2) {
            return shape_err(OP, format!("{} words cannot hold {k} detections", words.len()));
        }
        let mut d = Detections::default();
        d.report.non_finite_outputs = words[words.len() - 1];
        for row in words[1..1 + DET * k].chunks_exact(DET) {
            d.boxes.push(std::array::from_fn(|j| f32::from_bits(row[j])));
            d.scores.push(f32::from_bits(row[9]));
            d.labels.push(row[10]);
        }
        Ok(d)
    }
}

/// World coordinates of tens of metres may be contracted into FMAs on the GPU: 1e-5 relative.
pub const TOL: Tol = Tol { abs: 1e-6, rel: 1e-5 };
