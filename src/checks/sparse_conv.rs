//! The self-checks of [`crate::ops::sparse_conv`]: the operator on random input against its CPU twin.

use super::{run_check, Check};
use crate::error::Result;
use crate::gpu::{DType, Gpu};
use crate::ops::matmul::Epilogue;
use crate::ops::sparse_conv::*;
use crate::ops::Count;
use crate::reference::{sparse_conv as reference, Rng};

/// A SubM 3x3x3 32 -> 48 over 3000 random sites of a 20 x 40 x 40 grid against the reference.
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let (shape, n, cin, cout) = ([20, 40, 40], 3000, 32, 48);
    let mut rng = Rng::new(31);
    let coords = reference::random_sites(&mut rng, shape, n);
    let x = rng.vec(n * cin, -1.0, 1.0);
    let w = rng.vec(cout * 27 * cin, -1.0, 1.0);
    let desc = SparseConvDesc::subm(3);
    let flat: Vec<i32> = coords.iter().flatten().copied().collect();
    let (ct, xt) = (gpu.upload(&flat, &[n, 4])?, gpu.upload(&x, &[n, cin])?);
    let count = gpu.upload(&[n as u32], &[1])?;
    let map = NeighbourMap::new(gpu, desc, &ct, Count::Device(&count), shape, None)?;
    let conv = SparseConv3d::new(gpu, desc, cin, cout, &w, None, None)?;
    let out = gpu.zeros(&[n, cout], DType::F32)?;
    let passes = conv.kernels(gpu, &map, &xt, &out, &Epilogue::default())?;
    let want = reference::conv(&coords, &x, cin, &coords, cout, &w, None, &desc.kernel, &desc.stride, &desc.padding);
    let mut kernels = map.kernels();
    kernels.extend(passes.kernels());
    run_check(gpu, "sparse_conv subm 3x3x3 [3000] 32->48", &kernels, &out, &want, crate::ops::gemm::tolerance(27 * cin))
}

/// A strided 3x3x3 (stride 2) of 2000 sites 16 -> 32 (the strided neighbour map and the 32-column tile).
pub fn self_check_strided(gpu: &Gpu) -> Result<Check> {
    let (shape, n, cin, cout) = ([20, 40, 40], 2000, 16, 32);
    let mut rng = Rng::new(37);
    let coords = reference::random_sites(&mut rng, shape, n);
    let x = rng.vec(n * cin, -1.0, 1.0);
    let w = rng.vec(cout * 27 * cin, -1.0, 1.0);
    let desc = SparseConvDesc::strided([3; 3], [2; 3], [1; 3]);
    let flat: Vec<i32> = coords.iter().flatten().copied().collect();
    let (ct, xt) = (gpu.upload(&flat, &[n, 4])?, gpu.upload(&x, &[n, cin])?);
    let count = gpu.upload(&[n as u32], &[1])?;
    let map = NeighbourMap::new(gpu, desc, &ct, Count::Device(&count), shape, None)?;
    let conv = SparseConv3d::new(gpu, desc, cin, cout, &w, None, None)?;
    let outs = reference::out_sites(&coords, shape, desc.kernel, desc.stride, desc.padding);
    let out = gpu.zeros(&[map.cap_out(), cout], DType::F32)?;
    let passes = conv.kernels(gpu, &map, &xt, &out, &Epilogue::default())?;
    // The map's capacity holds every possible output; the rows past the active ones stay zero.
    let mut want = reference::conv(&coords, &x, cin, &outs, cout, &w, None, &desc.kernel, &desc.stride, &desc.padding);
    want.resize(map.cap_out() * cout, 0.0);
    let mut kernels = map.kernels();
    kernels.extend(passes.kernels());
    let what = format!("sparse_conv strided 3x3x3/2 [{n}] {cin}->{cout}");
    run_check(gpu, &what, &kernels, &out, &want, crate::ops::gemm::tolerance(27 * cin))
}
