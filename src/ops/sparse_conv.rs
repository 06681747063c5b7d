//! Sparse 3-D convolution with spconv 2.x semantics, batch 1: submanifold (`SubMConv3d`: output sites =
//! input sites, in their order) and strided (`SparseConv3d`: per-axis kernel, stride and padding).
//!
//! Two parts, as spconv's `indice_key`:
//! - [`NeighbourMap`]: built on the GPU from the active sites (`shaders/sparse_conv_map.wgsl` on the
//!   hash table, radix sort and compaction), it holds the output sites and, for every output site and
//!   kernel tap, the input row it reads or [`EMPTY`]. Layers that share an active set and a kernel share
//!   one map.
//! - [`SparseConv3d`]: one layer's weights; its kernel is an output-stationary implicit GEMM on the
//!   matmul cores (`shaders/sparse_conv.wgsl`): each output row sums `W_t · x[nbr[o, t]]` over the taps,
//!   no atomics, so results are bit-identical from run to run; the matmul epilogue fuses a folded
//!   BatchNorm (the layer bias), ReLU and a residual.
//!
//! Tap skipping: most (output, tap) pairs of a LiDAR active set are empty (an output has 3 to 20 of its
//! 27 neighbours), but a GEMM tile of 64 output rows must run a tap when any of its rows has it. So the
//! map also sorts its output rows by their tap mask (the set of non-empty taps, a 27-bit key; stable, so
//! the order is a function of the map alone) and keeps per 64 sorted rows the union of their masks (its
//! plan, [`NeighbourMap::tap_sorted`]); the convolution then runs a tile only over the K steps of its
//! union's taps and stores each sorted row at its own site. The skipped products are exact zeros and
//! the remaining ones are summed in the same k order, so the results are the dense kernel's, bit for bit.
//!
//! Row split: a map built with row chunks ([`NeighbourMap::new_chunked`], chunk rows a multiple of
//! [`PLAN_TILE_ROWS`]) sorts its rows by (chunk, tap mask), so each chunk's sorted rows are its own
//! sites; a convolution on it runs one dispatch per chunk with the chunk's output (and residual) rows
//! bound as a window of their own ([`Gpu::binding_window`]: the start rounded down to
//! `min_storage_buffer_offset_alignment`, the rest in the shader's offset), and reads an input larger
//! than one binding through two windows split by row. Per row, the taps and sums are the unsplit
//! kernel's, so the results are too, bit for bit. Tensors past one binding come from
//! [`Gpu::zeros_large`]; the map's own tables (neighbours, plan) must still fit one binding each.
//!
//! Strided output sites are in ascending order of their linearised key `(z * H + y) * W + x` (spconv 2.x
//! also sorts its unique output keys), whatever the order of the inputs. Counts stay on the GPU: the
//! input count is read from a u32 ([`Count::Device`]) and the output count is a u32 the map writes,
//! which drives the convolution's indirect grid and any later op.

use super::batch_norm::BatchNorm;
use super::compact::Compact;
use super::hash_table::HashTable;
use super::matmul::{epilogue_kernel_with, idx, transpose_padded, Epilogue, MatmulCore, MatmulShaders, WeightStorage};
use super::radix_sort::RadixSort;
use super::scan::CountSource;
use super::{Count, Passes};
use crate::error::{shape_err, Result};
use crate::gpu::{shader_params, DType, Flops, Gpu, Kernel, Shader, Tensor};

pub const MAP_SHADER: Shader =
    Shader { name: "sparse_conv_map", parts: &[include_str!("../../shaders/sparse_conv_map.wgsl")] };
pub const SHADERS: MatmulShaders = crate::matmul_shaders!("sparse_conv", "../../shaders/sparse_conv.wgsl", skips_k);

/// The neighbour map's "no input here" marker (the hash table's absent value).
pub const EMPTY: u32 = super::hash_table::EMPTY;

shader_params! {
    /// `sparse_conv.wgsl`'s uniform: channels (`coutp` padded), taps, the capacities, the offsets, the
    /// tap-sorted plan's (`perm_off`, `masks_off`), where x continues in its second binding (`x_split`,
    /// `x_hi_off`), and the chunk's first row and row count.
    pub struct Params {
        pub cin: u32,
        pub cout: u32,
        pub coutp: u32,
        pub kvol: u32,
        pub cap_in: u32,
        pub cap_out: u32,
        pub count_off: u32,
        pub x_off: u32,
        pub out_off: u32,
        pub res_off: u32,
        pub perm_off: u32,
        pub masks_off: u32,
        pub x_split: u32,
        pub x_hi_off: u32,
        pub row0: u32,
        pub rows: u32,
    }
}

shader_params! {
    /// `sparse_conv_map.wgsl`'s uniform: the count, capacities and taps; the input and output grids; the
    /// kernel, stride and padding with the reach `m = mz * my * mx` of one input; what `count_sites` counts
    /// ([`SiteCount`]); the plan's offsets; the row chunks.
    pub struct MapParams {
        pub count_off: u32,
        pub cap_in: u32,
        pub cap_out: u32,
        pub kvol: u32,
        pub in_d: u32,
        pub in_h: u32,
        pub in_w: u32,
        pub coords_off: u32,
        pub out_d: u32,
        pub out_h: u32,
        pub out_w: u32,
        pub mode: u32,
        pub kd: u32,
        pub kh: u32,
        pub kw: u32,
        pub m: u32,
        pub sd: u32,
        pub sh: u32,
        pub sw: u32,
        pub my: u32,
        pub pd: u32,
        pub ph: u32,
        pub pw: u32,
        pub mx: u32,
        pub perm_off: u32,
        pub masks_off: u32,
        pub chunk_rows: u32,
        pub n_chunks: u32,
    }
}

/// What `count_sites` of `sparse_conv_map.wgsl` counts ([`MapParams::mode`]).
#[derive(Clone, Copy, Debug)]
enum SiteCount {
    /// The outputs of a submanifold convolution: the input sites.
    Submanifold = 0,
    /// The outputs of a strided convolution: the kept unique candidates.
    Strided = 1,
    /// The candidate outputs, `n_in * m`.
    Candidates = 2,
}

/// The geometry of a sparse convolution; `[z, y, x]` triples.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SparseConvDesc {
    pub kernel: [usize; 3],
    pub stride: [usize; 3],
    pub padding: [usize; 3],
    /// Submanifold: stride 1, padding = kernel / 2 (odd kernels), output sites = input sites.
    pub subm: bool,
}

impl SparseConvDesc {
    /// `SubMConv3d` with a `k x k x k` kernel.
    pub fn subm(k: usize) -> SparseConvDesc {
        SparseConvDesc::subm_kernel([k; 3])
    }
    /// `SubMConv3d` with an odd kernel per axis.
    pub fn subm_kernel(kernel: [usize; 3]) -> SparseConvDesc {
        SparseConvDesc { kernel, stride: [1; 3], padding: kernel.map(|k| k / 2), subm: true }
    }
    /// `SparseConv3d(kernel, stride, padding)`.
    pub fn strided(kernel: [usize; 3], stride: [usize; 3], padding: [usize; 3]) -> SparseConvDesc {
        SparseConvDesc { kernel, stride, padding, subm: false }
    }

    /// Taps of the kernel, `kd * kh * kw`.
    pub fn kvol(&self) -> usize {
        self.kernel.iter().product()
    }

    /// The most outputs one input site feeds along each axis, `ceil(k / s)`.
    fn reach(&self) -> [usize; 3] {
        [0, 1, 2].map(|a| self.kernel[a].div_ceil(self.stride[a]))
    }

    fn validate(&self) -> Result<()> {
        const OP: &str = "sparse_conv";
        if self.kernel.contains(&0) || self.stride.contains(&0) {
            return shape_err(OP, format!("kernel and stride must be positive: {self:?}"));
        }
        if self.subm && (self.kernel.iter().any(|k| k % 2 == 0) || self.stride != [1; 3]) {
            return shape_err(OP, format!("a submanifold convolution needs odd kernels and stride 1: {self:?}"));
        }
        Ok(())
    }

    /// The output grid of an input grid `[D, H, W]`: the same for submanifold convolutions, else
    /// `floor((D + 2P - K) / s) + 1` per axis.
    pub fn out_shape(&self, shape: [usize; 3]) -> Result<[usize; 3]> {
        self.validate()?;
        if self.subm {
            return Ok(shape);
        }
        let mut out = [0; 3];
        for a in 0..3 {
            match (shape[a] + 2 * self.padding[a]).checked_sub(self.kernel[a]) {
                Some(r) => out[a] = r / self.stride[a] + 1,
                None => {
                    return shape_err("sparse_conv", format!("grid {shape:?} is smaller than the kernel of {self:?}"))
                }
            }
        }
        Ok(out)
    }
}

/// The most rows of `channels` f32 that one binding window holds at any offset: a window of `n` bytes
/// binds at most `n + align + 8` (its start rounded down to [`Gpu::binding_window`]'s alignment, its end
/// up to 16 bytes), so `max - 2 * align` bytes always fit.
fn rows_per_binding(gpu: &Gpu, channels: usize) -> usize {
    let room = gpu.limits().max_storage_buffer_binding_size - 2 * gpu.binding_alignment();
    (room / (4 * channels.max(1)) as u64) as usize
}

/// Keys must fit u32 below [`EMPTY`] (and the radix sort's key width).
fn key_bits(op: &'static str, shape: [usize; 3]) -> Result<u32> {
    let volume = shape.iter().product::<usize>();
    if volume == 0 || volume >= (1 << 31) {
        return shape_err(op, format!("grid {shape:?} must hold 1..2^31 cells"));
    }
    // EMPTY's low bits (all ones) must sort after every key.
    Ok((usize::BITS - volume.leading_zeros()).max(1))
}

/// The output sites of a convolution over an active set and the input row each output reads at each
/// kernel tap (spconv's rulebook in output-stationary form), all on the GPU. Build it once per active
/// set and kernel ([`NeighbourMap::kernels`]) and pass it to every layer that shares them.
#[derive(Debug)]
pub struct NeighbourMap {
    desc: SparseConvDesc,
    in_shape: [usize; 3],
    out_shape: [usize; 3],
    cap_in: usize,
    cap_out: usize,
    chunk_rows: usize,
    chunks: usize,
    out_coords: Tensor,
    counts: Tensor,
    nbr: Tensor,
    /// Tap-sorted neighbours, sites and tile masks (kernels of at most 32 taps), see [`NeighbourMap::plan`].
    plan: Option<Plan>,
    table: HashTable,
    passes: Passes,
    _scratch: Vec<Tensor>,
    _sort: Option<(RadixSort, Compact)>,
}

/// Where the parts of a map's plan lie in its tensor (element offsets).
#[derive(Debug)]
struct Plan {
    tensor: Tensor,
    perm_off: usize,
    masks_off: usize,
    _sort: RadixSort,
}

/// Output rows per tile of the plan's tap masks (the sparse convolution's GEMM tile height).
pub const PLAN_TILE_ROWS: usize = 64;
/// The most taps a plan's u32 masks hold; larger kernels run every tap.
pub const PLAN_MAX_TAPS: usize = 32;
/// The most row chunks a map may have (a convolution dispatches once per chunk).
pub const MAX_CHUNKS: usize = 64;

impl NeighbourMap {
    /// Prepares the map of `desc` over the sites `coords [cap_in, 4]` i32 `(0, z, y, x)` (the first
    /// `count` rows; a device count is clamped to `cap_in`) of the grid `in_shape [D, H, W]`. Sites must
    /// be distinct; one outside the grid or with a batch index other than 0 is counted in
    /// [`NeighbourMap::status`] and neither feeds nor receives anything. A strided map keeps at most
    /// `cap_out` output sites (default: every one possible, `cap_in * prod(ceil(k / s))` or the grid's
    /// volume) and counts the rest in [`NeighbourMap::dropped`].
    pub fn new(
        gpu: &Gpu,
        desc: SparseConvDesc,
        coords: &Tensor,
        count: Count,
        in_shape: [usize; 3],
        cap_out: Option<usize>,
    ) -> Result<NeighbourMap> {
        NeighbourMap::new_chunked(gpu, desc, coords, count, in_shape, cap_out, None)
    }

    /// [`NeighbourMap::new`] with the output rows in chunks of `chunk_rows` (a positive multiple of
    /// [`PLAN_TILE_ROWS`]; `None`: one chunk): a convolution on the map writes each chunk's rows
    /// through a binding of their own, so its output may exceed one storage binding. The tap-sorted
    /// order keeps every chunk's rows within the chunk (rows sorted by chunk, then tap mask), so the
    /// results are the unchunked map's bit for bit. See [`NeighbourMap::chunk_rows_for`].
    pub fn new_chunked(
        gpu: &Gpu,
        desc: SparseConvDesc,
        coords: &Tensor,
        count: Count,
        in_shape: [usize; 3],
        cap_out: Option<usize>,
        chunk_rows: Option<usize>,
    ) -> Result<NeighbourMap> {
        const OP: &str = "sparse_conv.map";
        let out_shape = desc.out_shape(in_shape)?;
        key_bits(OP, in_shape)?;
        let out_bits = key_bits(OP, out_shape)?;
        let cap_in = match (coords.dtype(), coords.shape()) {
            (DType::I32, &[n, 4]) => n,
            (d, s) => return shape_err(OP, format!("coords must be i32 [cap, 4], got {d:?} {s:?}")),
        };
        let reach = desc.reach();
        let m = reach.iter().product::<usize>();
        let kvol = desc.kvol();
        let cap_out = if desc.subm {
            if cap_out.is_some_and(|c| c != cap_in) {
                return shape_err(OP, "a submanifold map has exactly the input's capacity");
            }
            cap_in
        } else {
            cap_out.unwrap_or((cap_in * m).min(out_shape.iter().product()))
        };
        idx(OP, cap_in.max(1) * m.max(kvol))?;
        idx(OP, cap_out.max(1) * kvol)?;
        let tap_sorted = kvol <= PLAN_MAX_TAPS;
        let chunk_rows = match chunk_rows {
            None => cap_out.max(1),
            Some(r) if r > 0 && r.is_multiple_of(PLAN_TILE_ROWS) => {
                r.min(cap_out.max(1).next_multiple_of(PLAN_TILE_ROWS))
            }
            Some(r) => return shape_err(OP, format!("chunk rows {r} must be a positive multiple of {PLAN_TILE_ROWS}")),
        };
        let chunks = cap_out.max(1).div_ceil(chunk_rows);
        let chunk_bits = usize::BITS - (chunks - 1).leading_zeros();
        if chunks > MAX_CHUNKS || (tap_sorted && chunks > 1 && kvol + chunk_bits as usize > 32) {
            return shape_err(
                OP,
                format!("{chunks} row chunks of {chunk_rows} (at most {MAX_CHUNKS}, within 32 key bits)"),
            );
        }
        idx(OP, chunk_rows)?;
        let n_cand = cap_in * m;
        let source = CountSource::new(gpu, OP, count, cap_in)?;
        let count_t = source.tensor.clone();
        // n_out, queries, dropped, candidates, non-empty pairs, then from 8 the rows of each chunk on.
        let counts = gpu.zeros(&[8 + chunks], DType::U32)?;
        let out_count = counts.view(0, &[1])?;
        let query_count = counts.view(1, &[1])?;
        let cand_count = counts.view(3, &[1])?;
        let u = |v: usize| v as u32;
        // Only count_sites reads the mode.
        let params = |mode: SiteCount, count_off: usize, coords_off: usize| MapParams {
            count_off: u(count_off),
            cap_in: u(cap_in),
            cap_out: u(cap_out),
            kvol: u(kvol),
            in_d: u(in_shape[0]),
            in_h: u(in_shape[1]),
            in_w: u(in_shape[2]),
            coords_off: u(coords_off),
            out_d: u(out_shape[0]),
            out_h: u(out_shape[1]),
            out_w: u(out_shape[2]),
            mode: mode as u32,
            kd: u(desc.kernel[0]),
            kh: u(desc.kernel[1]),
            kw: u(desc.kernel[2]),
            m: u(m),
            sd: u(desc.stride[0]),
            sh: u(desc.stride[1]),
            sw: u(desc.stride[2]),
            my: u(reach[1]),
            pd: u(desc.padding[0]),
            ph: u(desc.padding[1]),
            pw: u(desc.padding[2]),
            mx: u(reach[2]),
            perm_off: 0,
            masks_off: 0,
            chunk_rows: u(chunk_rows),
            n_chunks: u(chunks),
        };
        let pl = |entry: &str| gpu.pipeline(&MAP_SHADER, entry, &[]);
        let mut scratch = Vec::new();
        let mut list: Vec<Kernel> = Vec::new();

        // The input sites' table: key -> row.
        let in_keys = gpu.zeros(&[cap_in.max(1)], DType::U32)?;
        let in_vals = gpu.zeros(&[cap_in.max(1)], DType::U32)?;
        let table = HashTable::new(gpu, cap_in.max(1))?;
        let p_in = params(SiteCount::Submanifold, count_t.offset(), coords.offset());
        list.push(gpu.kernel(
            "sparse_conv.keys",
            pl("keys")?,
            &p_in,
            &[&count_t, coords, &in_keys, &in_vals],
            source.grid(gpu, 1, 1, 256)?,
        )?);
        list.push(table.clear(gpu)?);
        let in_count = match source.host {
            Some(n) => Count::Host(n),
            None => Count::Device(&count_t),
        };
        list.extend(table.insert(gpu, &in_keys, &in_vals, in_count)?.list);

        let (out_coords, sort) = if desc.subm {
            let mode = params(SiteCount::Submanifold, count_t.offset(), 0);
            let k = gpu.kernel(
                "sparse_conv.count",
                pl("count_sites")?,
                &mode,
                &[&count_t, &count_t, &counts],
                gpu.grid(1)?,
            )?;
            list.push(k);
            (coords.clone(), None)
        } else {
            // Candidate outputs of every input, sorted; the first of each run of equal keys is an output.
            let cand = gpu.zeros(&[n_cand.max(1)], DType::U32)?;
            let cand_vals = gpu.zeros(&[n_cand.max(1)], DType::U32)?;
            let flags = gpu.zeros(&[n_cand.max(1)], DType::U32)?;
            let uniq = gpu.zeros(&[n_cand.max(1)], DType::U32)?;
            let kept = gpu.zeros(&[1], DType::U32)?;
            let out_coords = gpu.zeros(&[cap_out.max(1), 4], DType::I32)?;
            let p_cand = params(SiteCount::Candidates, count_t.offset(), coords.offset());
            list.push(gpu.kernel(
                "sparse_conv.count_candidates",
                pl("count_sites")?,
                &p_cand,
                &[&count_t, &count_t, &counts],
                gpu.grid(1)?,
            )?);
            list.push(gpu.kernel(
                "sparse_conv.candidates",
                pl("candidates")?,
                &p_cand,
                &[&count_t, coords, &cand],
                source.grid(gpu, 1, m, 256)?,
            )?);
            let sorter = RadixSort::new(gpu, n_cand.max(1), out_bits)?;
            let compact = Compact::new(gpu, n_cand.max(1))?;
            let sorted = sorter.kernels(gpu, &cand, &cand_vals, Count::Device(&cand_count))?;
            let flag = gpu.kernel(
                "sparse_conv.unique_flags",
                pl("unique_flags")?,
                &p_cand,
                &[&count_t, &cand, &flags],
                source.grid(gpu, 1, m, 256)?,
            )?;
            let compacted = compact.kernels(gpu, &flags, Some(&cand), &uniq, &kept, Count::Device(&cand_count))?;
            let p_out = params(SiteCount::Strided, count_t.offset(), 0);
            let counted =
                gpu.kernel("sparse_conv.count", pl("count_sites")?, &p_out, &[&count_t, &kept, &counts], gpu.grid(1)?)?;
            let outs = CountSource::new(gpu, OP, Count::Device(&out_count), cap_out)?;
            let decode = gpu.kernel(
                "sparse_conv.decode",
                pl("decode")?,
                &params(SiteCount::Strided, 0, 0),
                &[&out_count, &uniq, &out_coords],
                outs.grid(gpu, 1, 1, 256)?,
            )?;
            let decode = outs.finish(gpu, vec![decode])?;
            // Stage the sort and compaction passes in order after the candidates.
            list.extend(sorted.list);
            list.push(flag);
            list.extend(compacted.list);
            list.push(counted);
            list.extend(decode.list);
            scratch.extend([cand, cand_vals, flags, uniq, kept]);
            (out_coords, Some((sorter, compact)))
        };
        // Which input row each output reads at each tap: the keys it looks at, then the table.
        let nbr = gpu.zeros(&[cap_out.max(1), kvol], DType::U32)?;
        let n_pairs = cap_out.max(1) * kvol;
        // The queries are dead after the lookup: their buffer then holds the plan.
        let (perm_off, masks_off) = (n_pairs, n_pairs + cap_out.max(1));
        let plan_len = if tap_sorted { masks_off + cap_out.max(1).div_ceil(PLAN_TILE_ROWS) } else { n_pairs };
        idx(OP, plan_len)?;
        let plan_t = gpu.zeros(&[plan_len], DType::U32)?;
        let queries = plan_t.view(0, &[n_pairs])?;
        let outs = CountSource::new(gpu, OP, Count::Device(&out_count), cap_out)?;
        let taps = gpu.kernel(
            "sparse_conv.taps",
            pl("taps")?,
            &params(SiteCount::Submanifold, 0, out_coords.offset()),
            &[&out_count, &out_coords, &queries],
            outs.grid(gpu, 1, kvol, 256)?,
        )?;
        let mut out_list = vec![taps];
        out_list.extend(table.lookup(gpu, &queries, &nbr, Count::Device(&query_count))?.list);
        let plan = if tap_sorted {
            // Tap masks, the rows sorted by them, the neighbours and sites in that order, the tiles' unions.
            let row_masks = gpu.zeros(&[cap_out.max(1)], DType::U32)?;
            let row_ids = gpu.zeros(&[cap_out.max(1)], DType::U32)?;
            let p = MapParams {
                perm_off: perm_off as u32,
                masks_off: masks_off as u32,
                ..params(SiteCount::Submanifold, 0, 0)
            };
            out_list.push(gpu.kernel(
                "sparse_conv.tap_masks",
                pl("tap_masks")?,
                &p,
                &[&counts, &nbr, &row_masks, &row_ids],
                outs.grid(gpu, 1, 1, 256)?,
            )?);
            let key_bits = kvol.max(1) as u32 + if chunks > 1 { chunk_bits } else { 0 };
            let sorter = RadixSort::new(gpu, cap_out.max(1), key_bits)?;
            out_list.extend(sorter.kernels(gpu, &row_masks, &row_ids, Count::Device(&out_count))?.list);
            out_list.push(gpu.kernel(
                "sparse_conv.sorted_rows",
                pl("sorted_rows")?,
                &p,
                &[&out_count, &nbr, &plan_t, &row_ids],
                outs.grid(gpu, 1, kvol, 256)?,
            )?);
            out_list.push(gpu.kernel(
                "sparse_conv.tile_masks",
                pl("tile_masks")?,
                &p,
                &[&out_count, &row_masks, &plan_t],
                outs.grid(gpu, PLAN_TILE_ROWS, 1, 256)?,
            )?);
            scratch.extend([row_masks, row_ids]);
            Some(Plan { tensor: plan_t.clone(), perm_off, masks_off, _sort: sorter })
        } else {
            None
        };
        list.extend(outs.finish(gpu, out_list)?.list);
        let passes = source.finish(gpu, list)?;
        scratch.extend([in_keys, in_vals, plan_t, count_t]);
        Ok(NeighbourMap {
            desc,
            in_shape,
            out_shape,
            cap_in,
            cap_out,
            chunk_rows,
            chunks,
            out_coords,
            counts,
            nbr,
            plan,
            table,
            passes,
            _scratch: scratch,
            _sort: sort,
        })
    }

    /// u32 words per output row of a map's largest tensor (its plan: the tap-sorted neighbours, the row's
    /// site and a share of the tile masks; the neighbours alone past [`PLAN_MAX_TAPS`] taps): a map of
    /// `cap_out` rows needs `4 * cap_out * row_words` bytes in one binding.
    pub fn row_words(desc: &SparseConvDesc) -> usize {
        match desc.kvol() <= PLAN_MAX_TAPS {
            true => desc.kvol() + 2,
            false => desc.kvol(),
        }
    }

    /// The kernels that build the map, in order (one submission or among other kernels).
    pub fn kernels(&self) -> Vec<&Kernel> {
        self.passes.kernels()
    }
    pub fn desc(&self) -> SparseConvDesc {
        self.desc
    }
    pub fn in_shape(&self) -> [usize; 3] {
        self.in_shape
    }
    pub fn out_shape(&self) -> [usize; 3] {
        self.out_shape
    }
    pub fn cap_in(&self) -> usize {
        self.cap_in
    }
    pub fn cap_out(&self) -> usize {
        self.cap_out
    }
    /// Output rows per chunk (see [`NeighbourMap::new_chunked`]); the last chunk may hold fewer.
    pub fn chunk_rows(&self) -> usize {
        self.chunk_rows
    }
    /// Row chunks: `ceil(cap_out / chunk_rows)`, 1 for an unchunked map.
    pub fn chunks(&self) -> usize {
        self.chunks
    }
    /// One u32: the output rows of chunk `c` and after, `n_out - min(n_out, c * chunk_rows)` (the
    /// count of chunk `c`'s rows once clamped to [`NeighbourMap::chunk_rows`]).
    pub fn chunk_count(&self, c: usize) -> Result<Tensor> {
        match c < self.chunks {
            true => self.counts.view(8 + c, &[1]),
            false => shape_err("sparse_conv.map", format!("chunk {c} of {}", self.chunks)),
        }
    }
    /// The largest chunk rows (a multiple of [`PLAN_TILE_ROWS`]) whose rows of `channels` f32 fit one
    /// storage binding at any offset: the chunk size for maps whose layers write `channels` outputs.
    pub fn chunk_rows_for(gpu: &Gpu, channels: usize) -> usize {
        rows_per_binding(gpu, channels) / PLAN_TILE_ROWS * PLAN_TILE_ROWS
    }
    /// The output sites `[cap_out, 4]` i32 `(0, z, y, x)`: the input coords themselves for a
    /// submanifold map, else ascending by key.
    pub fn out_coords(&self) -> &Tensor {
        &self.out_coords
    }
    /// One u32: the number of output sites (drives [`Count::Device`] of later ops).
    pub fn out_count(&self) -> Tensor {
        self.counts.view(0, &[1]).expect("counts holds 4 u32")
    }
    /// One u32: strided output sites dropped past `cap_out` (0 for submanifold maps).
    pub fn dropped(&self) -> Tensor {
        self.counts.view(2, &[1]).expect("counts holds 4 u32")
    }
    /// One u32: the non-empty (output site, tap) pairs, the map's useful multiply count per channel pair
    /// (counted by the plan's build: 0 for kernels of more than [`PLAN_MAX_TAPS`] taps).
    pub fn pairs(&self) -> Tensor {
        self.counts.view(4, &[1]).expect("counts holds 8 u32")
    }
    /// Whether the map holds a tap-sorted plan (kernels of at most [`PLAN_MAX_TAPS`] taps), which the
    /// convolution uses to skip empty taps.
    pub fn tap_sorted(&self) -> bool {
        self.plan.is_some()
    }
    /// The plan: `[cap_out, kvol]` u32 the neighbours of the rows in tap-sorted order, then `[cap_out]` the
    /// output site of each sorted row, then one u32 per [`PLAN_TILE_ROWS`] sorted rows, the union of
    /// their tap masks (bit t: some row reads tap t); rows past the count are stale. `None` past
    /// [`PLAN_MAX_TAPS`] taps.
    pub fn plan(&self) -> Option<(&Tensor, usize, usize)> {
        self.plan.as_ref().map(|p| (&p.tensor, p.perm_off, p.masks_off))
    }
    /// One u32: input sites outside the grid or in another batch (the table's skipped keys).
    pub fn status(&self) -> &Tensor {
        self.table.status()
    }
    /// `[cap_out, kvol]` u32: the input row output `o` reads at tap `t = (tz * kh + ty) * kw + tx`, or [`EMPTY`].
    pub fn neighbours(&self) -> &Tensor {
        &self.nbr
    }
}

/// One sparse convolution layer: its geometry and weights on the GPU in the layout its kernel reads.
#[derive(Debug)]
pub struct SparseConv3d {
    pub desc: SparseConvDesc,
    pub cin: usize,
    pub cout: usize,
    weight: Tensor,
    bias: Option<Tensor>,
    core: MatmulCore,
    skip_taps: bool,
    x_split_rows: Option<usize>,
    tile_rows: Option<usize>,
}

impl SparseConv3d {
    /// `weight` in spconv 2.x's `[cout, kd, kh, kw, cin]` layout, an optional `bias` `[cout]`, and an
    /// optional BatchNorm folded into both (`y = bn(conv(x) + bias)`).
    pub fn new(
        gpu: &Gpu,
        desc: SparseConvDesc,
        cin: usize,
        cout: usize,
        weight: &[f32],
        bias: Option<&[f32]>,
        bn: Option<&BatchNorm>,
    ) -> Result<SparseConv3d> {
        SparseConv3d::new_stored(gpu, desc, cin, cout, weight, bias, bn, WeightStorage::F32)
    }

    /// [`SparseConv3d::new`] with the (folded) weight in `storage` (the bias stays f32).
    #[allow(clippy::too_many_arguments)]
    pub fn new_stored(
        gpu: &Gpu,
        desc: SparseConvDesc,
        cin: usize,
        cout: usize,
        weight: &[f32],
        bias: Option<&[f32]>,
        bn: Option<&BatchNorm>,
        storage: WeightStorage,
    ) -> Result<SparseConv3d> {
        const OP: &str = "sparse_conv";
        desc.validate()?;
        let kvol = desc.kvol();
        if cin == 0 || cout == 0 || weight.len() != cout * kvol * cin || bias.is_some_and(|b| b.len() != cout) {
            return shape_err(
                OP,
                format!(
                    "weight of {} values for [{cout}, {:?}, {cin}] (or a bias not of {cout})",
                    weight.len(),
                    desc.kernel
                ),
            );
        }
        let mut w = weight.to_vec();
        let bias = match bn {
            Some(bn) if bn.channels() != cout => {
                return shape_err(OP, format!("batch norm of {} channels after {cout} outputs", bn.channels()))
            }
            Some(bn) => Some(bn.fold_into(&mut w, bias)?),
            None => bias.map(<[f32]>::to_vec),
        };
        // [cout, kvol * cin] -> [kvol * cin, cout padded to 4]: B rows as vec4s.
        let (wt, coutp) = transpose_padded(&w, cout, kvol * cin, 4);
        Ok(SparseConv3d {
            desc,
            cin,
            cout,
            weight: storage.upload(gpu, &wt, &[kvol * cin, coutp])?,
            bias: bias.map(|b| gpu.upload(&b, &[cout])).transpose()?,
            core: MatmulCore::for_gpu(gpu),
            skip_taps: true,
            x_split_rows: None,
            tile_rows: None,
        })
    }

    /// Forces a matmul core.
    pub fn with_core(mut self, core: MatmulCore) -> SparseConv3d {
        self.core = core;
        self
    }

    /// Whether to skip empty taps through the map's plan (default; needs [`NeighbourMap::tap_sorted`]),
    /// or to run all of them in the map's row order (the reference for benches and tests: same results).
    pub fn with_tap_skipping(mut self, skip: bool) -> SparseConv3d {
        self.skip_taps = skip;
        self
    }

    /// Runs output tiles of `rows` rows (64, 128 or 256 on the subgroup core; its narrow tile and the
    /// workgroup-memory core have 64 only) instead of [`SparseConv3d::tile`]'s choice: for benches and tests.
    pub fn with_tile_rows(mut self, rows: Option<usize>) -> SparseConv3d {
        self.tile_rows = rows;
        self
    }

    /// The core's shader, its tile rows and its tile columns for this layer on `map`: the narrow 64 x 32
    /// subgroup tile where 64-column tiles would leave more columns idle (`MatmulShaders::for_cols`); the
    /// 256 x 64 tile for submanifold layers of 128 or more output channels on maps of at least 4 such tiles
    /// (the deep stages, whose sites are dense: on the bench frame's stage 4, 192 -> 192 with 19.7 of 27 taps
    /// per site, ~1.2x the 64-row tile; on sparse layers, strided ones included, the taller tile's tap unions
    /// cost as much as it saves, `cargo bench --bench sparse_conv`); else 64 x 64.
    pub fn tile(&self, map: &NeighbourMap) -> Result<(&'static Shader, usize, usize)> {
        let (shader, cols) = SHADERS.for_cols(self.core, self.cout);
        let rows = match self.tile_rows {
            Some(r) => r,
            None if self.desc.subm
                && cols == 64
                && self.core == MatmulCore::Subgroup
                && self.cout >= 128
                && map.cap_out >= 1024 =>
            {
                256
            }
            None => 64,
        };
        match (rows, cols, self.core) {
            (64, _, _) => Ok((shader, 64, cols)),
            (128, 64, MatmulCore::Subgroup) => Ok((&SHADERS.subgroup_tall, 128, 64)),
            (256, 64, MatmulCore::Subgroup) => Ok((&SHADERS.subgroup_256, 256, 64)),
            _ => shape_err("sparse_conv", format!("no {rows}-row tile for {} channels on {:?}", self.cout, self.core)),
        }
    }

    /// Reads the input's rows from `rows` on through a second binding (default: where one binding
    /// ends, none when the input fits one): tests force small splits; results are the same bit for bit.
    pub fn with_input_split(mut self, rows: Option<usize>) -> SparseConv3d {
        self.x_split_rows = rows;
        self
    }

    /// `out [cap_out, cout] = epilogue(conv(x) + bias)` for the map's output sites (rows past its count
    /// are left alone), `x [cap_in, cin]` the rows of the map's input sites. `epi.bias` must be unset (the
    /// layer's own bias and folded BatchNorm go there); a residual is shaped like `out`.
    pub fn kernels(&self, gpu: &Gpu, map: &NeighbourMap, x: &Tensor, out: &Tensor, epi: &Epilogue) -> Result<Passes> {
        const OP: &str = "sparse_conv";
        if map.desc != self.desc {
            return shape_err(OP, format!("the map was built for {:?}, the layer is {:?}", map.desc, self.desc));
        }
        let (kvol, coutp) = (self.desc.kvol(), self.cout.next_multiple_of(4));
        if x.dtype() != DType::F32 || x.numel() != map.cap_in * self.cin {
            return shape_err(OP, format!("input {:?} is not [{}, {}] f32", x.shape(), map.cap_in, self.cin));
        }
        if out.dtype() != DType::F32 || out.numel() != map.cap_out * self.cout {
            return shape_err(OP, format!("output {:?} is not [{}, {}] f32", out.shape(), map.cap_out, self.cout));
        }
        if x.buffer() == out.buffer() || epi.residual.as_ref().is_some_and(|(r, _)| r.buffer() == out.buffer()) {
            return shape_err(OP, "the output must not share a buffer with the input or the residual");
        }
        if epi.bias.is_some() {
            return shape_err(OP, "the epilogue bias is the layer's own");
        }
        let mut epi = epi.clone();
        epi.bias = self.bias.clone();
        let max_binding = gpu.limits().max_storage_buffer_binding_size;
        // Whether a tensor's buffer (a pooled one's future buffer: its storage) binds whole.
        let fits = |t: &Tensor| (t.capacity() * t.dtype().size()) as u64 <= max_binding;
        // The input's rows in at most two bindings: rows below x_split in the first.
        let x_split = match self.x_split_rows {
            Some(r) => r.min(map.cap_in),
            None if fits(x) => map.cap_in,
            None => rows_per_binding(gpu, self.cin).min(map.cap_in),
        };
        if map.cap_in - x_split > x_split.max(1) {
            return shape_err(OP, format!("input of {} rows needs more than two bindings of {x_split}", map.cap_in));
        }
        let (x_lo, x_hi) = if x_split == map.cap_in && fits(x) {
            (x.clone(), x.clone())
        } else {
            let lo = gpu.binding_window(&x.view(0, &[x_split.max(1).min(map.cap_in) * self.cin])?)?;
            let hi = match map.cap_in > x_split {
                true => gpu.binding_window(&x.view(x_split * self.cin, &[(map.cap_in - x_split) * self.cin])?)?,
                false => lo.clone(),
            };
            (lo, hi)
        };
        let vec4 = self.cin.is_multiple_of(4) && x_lo.offset().is_multiple_of(4) && x_hi.offset().is_multiple_of(4);
        let plan = map.plan().filter(|_| self.skip_taps);
        let (rows_t, perm_off, masks_off) = plan.unwrap_or((map.neighbours(), 0, 0));
        idx(OP, map.cap_in * self.cin + 4)?;
        let label = format!("sparse_conv {:?} {}->{} ({:?})", self.desc.kernel, self.cin, self.cout, self.core);
        let (shader, tile_rows, tile_cols) = self.tile(map)?;
        let whole = map.chunks() == 1 && fits(out) && epi.residual.as_ref().is_none_or(|(r, _)| fits(r));
        let mut parts = Vec::new();
        for c in 0..map.chunks() {
            // The chunk's output rows (and the residual's) through a binding of their own.
            let row0 = c * map.chunk_rows();
            let rows_c = map.chunk_rows().min(map.cap_out - row0.min(map.cap_out)).max(1);
            let window = |t: &Tensor| -> Result<Tensor> {
                match whole {
                    true => Ok(t.clone()),
                    false => gpu.binding_window(&t.view(row0 * self.cout, &[rows_c.min(map.cap_out) * self.cout])?),
                }
            };
            let out_c = window(out)?;
            let mut epi_c = epi.clone();
            if let Some((r, at)) = &epi.residual {
                epi_c.residual = Some((window(r)?, *at));
            }
            let count_c = match map.chunks() {
                1 => map.out_count(),
                _ => map.chunk_count(c)?,
            };
            let params = Params {
                cin: idx(OP, self.cin)?,
                cout: idx(OP, self.cout)?,
                coutp: idx(OP, coutp)?,
                kvol: idx(OP, kvol)?,
                cap_in: idx(OP, map.cap_in)?,
                cap_out: idx(OP, map.cap_out)?,
                count_off: idx(OP, count_c.offset())?,
                x_off: idx(OP, x_lo.offset())?,
                out_off: idx(OP, out_c.offset())?,
                res_off: idx(OP, epi_c.res_offset())?,
                perm_off: idx(OP, perm_off)?,
                masks_off: idx(OP, masks_off)?,
                x_split: idx(OP, x_split)?,
                x_hi_off: idx(OP, x_hi.offset())?,
                row0: idx(OP, row0)?,
                rows: idx(OP, rows_c)?,
            };
            let rows = CountSource::new(gpu, OP, Count::Device(&count_c), rows_c)?;
            let grid = rows.grid(gpu, tile_rows, self.cout.div_ceil(tile_cols), 1)?;
            let label = match map.chunks() {
                1 => label.clone(),
                n => format!("{label} rows {c}/{n}"),
            };
            let k = epilogue_kernel_with(
                gpu,
                OP,
                label,
                shader,
                vec![
                    ("A_VEC4", vec4 as u32 as f64),
                    ("SKIP_TAPS", plan.is_some() as u32 as f64),
                    ("X_SPLIT", (x_split < map.cap_in) as u32 as f64),
                    ("WT_F16", WeightStorage::of(OP, &self.weight)?.constant()),
                ],
                &params,
                [&x_lo, &self.weight, &out_c],
                &epi_c,
                self.cout,
                grid,
                &[rows_t, &count_c, &x_hi],
            )?;
            // Useful work: the non-empty (output, tap) pairs (what a tile runs past them multiplies
            // zeros), all on the first chunk's kernel.
            let flops = match (c, map.tap_sorted()) {
                (0, true) => Flops::PerRow {
                    per_row: 2 * (self.cin * self.cout) as u64,
                    rows: map.pairs(),
                    max_rows: (map.cap_out * kvol) as u64,
                },
                (0, false) => Flops::PerRow {
                    per_row: 2 * (self.cin * self.cout * kvol) as u64,
                    rows: map.out_count(),
                    max_rows: map.cap_out as u64,
                },
                _ => Flops::Uncounted,
            };
            parts.push(rows.finish(gpu, vec![k.with_flops(flops)])?);
        }
        Ok(Passes::chain(parts))
    }
}
