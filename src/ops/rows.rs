//! Shared by the row kernels (softmax, layer_norm, rms_norm): the team-reduction WGSL preludes and
//! the choice of team size, values per invocation and workgroup size for a row length.

use crate::error::{shape_err, Result};
use crate::gpu::{Gpu, Grid, Shader, Tensor};

/// Team reductions with subgroup operations (devices with one fixed subgroup size).
pub(crate) const REDUCE_SUBGROUP: &str = include_str!("../../shaders/reduce_subgroup.wgsl");
/// Team reductions through workgroup memory (every device).
pub(crate) const REDUCE_WORKGROUP: &str = include_str!("../../shaders/reduce_workgroup.wgsl");

/// Values per invocation a row kernel can keep in registers (`MAXPER` in the preludes).
pub(crate) const MAXPER: usize = 32;
/// The largest team (and workgroup): the preludes' workgroup array holds 256 values.
const MAX_TEAM: usize = 256;
/// Workgroups are at least this wide, so short rows pack several teams per workgroup.
const MIN_WG: usize = 64;
/// Rows up to this long get one invocation each (DCNv3's 9-point softmax).
const SHORT_ROW: usize = 16;
/// Teams are at least this wide without subgroups (with them: at least one subgroup).
const MIN_TEAM: usize = 8;
/// Rows a norm team takes in turn at most, and the fewest workgroups that leaves (keeps a large GPU
/// busy). On lavapipe, 8 rows per team (w and b loaded once for 8 rows) ran LayerNorm on
/// [32400, 64] and [32400, 256] 2-3x faster than one row per team.
const ROWS_PER_TEAM: usize = 8;
const MIN_GRID: usize = 256;

/// How a row kernel covers rows of one length.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct RowPlan {
    /// Invocations per row: 1 for short rows, else a power of two of at least one subgroup.
    pub team: usize,
    /// Values per invocation held in registers; 0 = stream the row from memory (rows over
    /// `MAX_TEAM * MAXPER` = 8192).
    pub per: usize,
    /// Workgroup size, a multiple of `team`.
    pub wg: usize,
    /// The subgroup size when the subgroup prelude is used.
    pub subgroup: Option<usize>,
}

impl RowPlan {
    /// The plan for rows of `len` values. Measured on lavapipe (subgroups of 8): a team of one
    /// subgroup, which needs no barrier, beat teams of 2, 4, 16 and 32 on rows of 128 and 256 (by
    /// 1.3-2x); so teams are as narrow as MAXPER allows but at least a subgroup.
    pub fn new(gpu: &Gpu, len: usize) -> RowPlan {
        // Subgroup reductions need a fixed power-of-two size that divides the workgroup.
        let subgroup = gpu.subgroup_size().map(|s| s as usize).filter(|&s| s.is_power_of_two() && s <= MIN_WG);
        let team = if len <= SHORT_ROW {
            1
        } else {
            len.div_ceil(MAXPER).next_power_of_two().max(subgroup.unwrap_or(MIN_TEAM)).min(MAX_TEAM)
        };
        let per = if team * MAXPER >= len { len.div_ceil(team) } else { 0 };
        RowPlan { team, per, wg: team.max(MIN_WG), subgroup }
    }

    /// The variant of a shader that matches the reduction prelude.
    pub fn shader<'a>(&self, with_subgroups: &'a Shader, portable: &'a Shader) -> &'a Shader {
        if self.subgroup.is_some() {
            with_subgroups
        } else {
            portable
        }
    }

    /// Override constants of the prelude and the row kernels.
    pub fn constants(&self) -> Vec<(&'static str, f64)> {
        vec![
            ("WG", self.wg as f64),
            ("TEAM", self.team as f64),
            ("SG", self.subgroup.unwrap_or(8) as f64),
            ("PER", self.per as f64),
        ]
    }

    /// The grid that gives every one of `rows` rows a team.
    pub fn grid(&self, gpu: &Gpu, rows: usize) -> Result<Grid> {
        self.grid_iters(gpu, rows, 1)
    }

    /// The grid when each team takes `iters` rows in turn.
    pub fn grid_iters(&self, gpu: &Gpu, rows: usize, iters: usize) -> Result<Grid> {
        gpu.grid(rows.div_ceil(self.wg / self.team * iters) as u64)
    }

    /// Rows each team of a norm kernel takes in turn, reusing the per-channel parameters it holds
    /// in registers: up to `ROWS_PER_TEAM`, fewer when that would leave the grid under `MIN_GRID`
    /// workgroups.
    pub fn norm_iters(&self, rows: usize) -> usize {
        if self.per == 0 {
            return 1;
        }
        let wgs = rows.div_ceil(self.wg / self.team);
        (wgs / MIN_GRID).clamp(1, ROWS_PER_TEAM)
    }
}

/// The checks LayerNorm and RMSNorm share: an output as large as the input, in another buffer, and a usable eps.
pub(crate) fn check_norm_output(op: &'static str, x: &Tensor, out: &Tensor, eps: f32) -> Result<()> {
    if out.numel() != x.numel() {
        return shape_err(op, format!("output {:?} differs in size from the input {:?}", out.shape(), x.shape()));
    }
    if !(eps >= 0.0 && eps.is_finite()) {
        return shape_err(op, format!("eps {eps} must be a finite non-negative number"));
    }
    if x.buffer() == out.buffer() {
        return shape_err(op, "input and output must be different buffers");
    }
    Ok(())
}
