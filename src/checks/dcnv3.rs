//! The self-check of [`crate::ops::dcnv3`]: the operator on random input against its CPU twin.

use super::{run_check, Check};
use crate::error::Result;
use crate::gpu::{DType, Gpu};
use crate::ops::dcnv3::*;
use crate::reference::{dcnv3 as reference, Tol};

/// The model's layer (G 4, 3x3) on a 24x24x64 map with offsets up to 3 px (some samples outside).
pub fn self_check(gpu: &Gpu) -> Result<Check> {
    let cfg = Dcnv3::model(4);
    let (h, w, c) = (24, 24, 64);
    let [v, offset, mask] = reference::random_inputs(&cfg, h, w, c, 3.0, 11);
    let vt = gpu.upload(&v, &[h, w, c])?;
    let ot = gpu.upload(&offset, &[h, w, 2 * 4 * 9])?;
    let mt = gpu.upload(&mask, &[h, w, 4 * 9])?;
    let out = gpu.zeros(&[h, w, c], DType::F32)?;
    let k = dcnv3(gpu, &cfg, &vt, &ot, &mt, &out)?;
    let want = reference::dcnv3(&cfg, &v, [h, w, c], &offset, &mask);
    run_check(gpu, "dcnv3 3x3 G4 [24,24,64]", &[&k], &out, &want, Tol { abs: 1e-5, rel: 1e-5 })
}
