//! Where model blocks read their tensors by official key: the loaded [`Weights`], or a [`ParamMap`]
//! of in-memory tensors (tests and benches: random weights at any size, which the config-checked
//! [`Weights`] would reject).

use super::Weights;
use crate::error::{Error, Result};
use crate::gpu::Gpu;
use crate::ops::conv2d::{Conv2d, Conv2dDesc};
use crate::ops::matmul::{MatmulCore, WeightStorage};
pub use crate::types::params::{batch_norm, shaped, ParamMap, Params};

/// `params` read through another [`Params::weight_storage`] (e.g. the detector's f16 weight mode).
pub struct StoredAs<'a> {
    pub params: &'a dyn Params,
    pub storage: WeightStorage,
}

impl Params for StoredAs<'_> {
    fn tensor(&self, key: &str) -> Result<(&[usize], &[f32])> {
        self.params.tensor(key)
    }
    fn contains(&self, key: &str) -> bool {
        self.params.contains(key)
    }
    fn weight_storage(&self) -> WeightStorage {
        self.storage
    }
}

impl Params for Weights {
    fn tensor(&self, key: &str) -> Result<(&[usize], &[f32])> {
        let t = Weights::tensor(self, key)?;
        Ok((t.shape, t.data))
    }
    fn contains(&self, key: &str) -> bool {
        Weights::contains(self, key)
    }
}

/// The weight `[cout, cin/groups, kh, kw]` and bias (`conv.weight`, `conv.bias` when present) of the
/// convolution at `conv`, with the BatchNorm at `bn` `(prefix, eps)` folded in when given.
pub fn folded_conv(
    p: &dyn Params,
    conv: &str,
    bn: Option<(&str, f32)>,
    desc: Conv2dDesc,
) -> Result<(Vec<f32>, Option<Vec<f32>>)> {
    let [kh, kw] = desc.kernel;
    let mut weight = shaped(p, &format!("{conv}.weight"), &[desc.cout, desc.cin / desc.groups, kh, kw])?.to_vec();
    let bias_key = format!("{conv}.bias");
    let bias = if p.contains(&bias_key) { Some(shaped(p, &bias_key, &[desc.cout])?.to_vec()) } else { None };
    let bias = match bn {
        Some((prefix, eps)) => Some(batch_norm(p, prefix, desc.cout, eps)?.fold_into(&mut weight, bias.as_deref())?),
        None => bias,
    };
    Ok((weight, bias))
}

/// The convolution at `conv` with the BatchNorm at `bn` folded in, on the GPU (weight in `p`'s storage).
pub fn conv_bn(gpu: &Gpu, p: &dyn Params, conv: &str, bn: Option<(&str, f32)>, desc: Conv2dDesc) -> Result<Conv2d> {
    let (weight, bias) = folded_conv(p, conv, bn, desc)?;
    Conv2d::new_stored(gpu, desc, &weight, bias.as_deref(), MatmulCore::for_gpu(gpu), p.weight_storage())
        .map_err(|e| Error::Invalid(format!("weights: `{conv}.weight` (BatchNorm folded in): {e}")))
}

/// Checks that the matrix-product weights of `table` (Linear, convolutions) that `p` holds fit f16,
/// naming the first tensor holding a finite value beyond ±65504 (it would become infinite there).
pub fn check_f16_range(p: &dyn Params, table: &[super::TensorSpec]) -> Result<()> {
    use super::Layout::*;
    for spec in table {
        if !matches!(spec.layout, SpConv3d | Conv2d | ConvTranspose2d | Conv1d | Linear) || !p.contains(&spec.key) {
            continue;
        }
        let (_, data) = p.tensor(&spec.key)?;
        if let Some((i, v)) =
            data.iter().enumerate().find(|(_, v)| v.is_finite() && half::f16::from_f32(**v).is_infinite())
        {
            return Err(Error::Invalid(format!(
                "weights: `{}` element {i} is {v:e}, beyond f16's range (|w| <= 65504): it cannot be stored as f16 \
                 (drop --f16-weights)",
                spec.key
            )));
        }
    }
    Ok(())
}
