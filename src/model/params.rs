//! Where model blocks read their tensors by official key: the loaded [`Weights`], or a [`ParamMap`]
//! of in-memory tensors (tests and benches: random weights at any size, which the config-checked
//! [`Weights`] would reject).

use std::collections::BTreeMap;

use super::Weights;
use crate::error::{Error, Result};
use crate::gpu::Gpu;
use crate::ops::batch_norm::BatchNorm;
use crate::ops::conv2d::{Conv2d, Conv2dDesc};
use crate::ops::matmul::{MatmulCore, WeightStorage};
use crate::reference::Rng;

/// Tensors by official key.
pub trait Params {
    /// The tensor's shape and f32 data, or an error naming the key.
    fn tensor(&self, key: &str) -> Result<(&[usize], &[f32])>;
    fn contains(&self, key: &str) -> bool;
    /// How the blocks store the weights of their matrix-product operators (Linear, conv2d,
    /// conv_transpose2d, sparse conv) on the GPU; biases, norms and other small tensors stay f32.
    fn weight_storage(&self) -> WeightStorage {
        WeightStorage::F32
    }
}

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

/// `key`'s data, checked to have `shape`.
pub fn shaped<'a>(p: &'a dyn Params, key: &str, shape: &[usize]) -> Result<&'a [f32]> {
    let (s, data) = p.tensor(key)?;
    if s != shape {
        return Err(Error::Invalid(format!("weights: `{key}` has shape {s:?}, expected {shape:?}")));
    }
    Ok(data)
}

/// The eval-mode BatchNorm of `c` channels at `prefix` (`.weight`, `.bias`, `.running_mean`, `.running_var`).
pub fn batch_norm(p: &dyn Params, prefix: &str, c: usize, eps: f32) -> Result<BatchNorm> {
    let get = |name: &str| shaped(p, &format!("{prefix}.{name}"), &[c]).map(<[f32]>::to_vec);
    BatchNorm::new(get("weight")?, get("bias")?, get("running_mean")?, get("running_var")?, eps)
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

/// In-memory tensors by key.
#[derive(Clone, Debug, Default)]
pub struct ParamMap {
    tensors: BTreeMap<String, (Vec<usize>, Vec<f32>)>,
}

impl ParamMap {
    pub fn new() -> ParamMap {
        ParamMap::default()
    }

    /// Adds (or replaces) `key`; `data` must hold `shape`'s element count.
    pub fn insert(&mut self, key: impl Into<String>, shape: &[usize], data: Vec<f32>) -> Result<()> {
        let key = key.into();
        if data.len() != shape.iter().product::<usize>() {
            return Err(Error::Invalid(format!("`{key}`: {} values for shape {shape:?}", data.len())));
        }
        self.tensors.insert(key, (shape.to_vec(), data));
        Ok(())
    }

    /// Adds `key` with values uniform in `[lo, hi)`.
    pub fn random(&mut self, rng: &mut Rng, key: impl Into<String>, shape: &[usize], lo: f32, hi: f32) {
        let data = rng.vec(shape.iter().product(), lo, hi);
        self.tensors.insert(key.into(), (shape.to_vec(), data));
    }

    /// Adds a random BatchNorm of `c` channels at `prefix`: weight in [0.5, 1.5), bias and mean in
    /// [-0.3, 0.3), variance in [0.5, 2).
    pub fn random_bn(&mut self, rng: &mut Rng, prefix: &str, c: usize) {
        self.random(rng, format!("{prefix}.weight"), &[c], 0.5, 1.5);
        self.random(rng, format!("{prefix}.bias"), &[c], -0.3, 0.3);
        self.random(rng, format!("{prefix}.running_mean"), &[c], -0.3, 0.3);
        self.random(rng, format!("{prefix}.running_var"), &[c], 0.5, 2.0);
    }

    /// Adds a Linear or convolution weight of `shape` (output first) uniform in ±1/sqrt(fan_in) (the
    /// PyTorch default range, so activations keep their scale through deep stacks), and a bias.
    pub fn random_layer(&mut self, rng: &mut Rng, prefix: &str, shape: &[usize], bias: bool) {
        let bound = 1.0 / (shape[1..].iter().product::<usize>() as f32).sqrt();
        self.random(rng, format!("{prefix}.weight"), shape, -bound, bound);
        if bias {
            self.random(rng, format!("{prefix}.bias"), &shape[..1], -bound, bound);
        }
    }

    pub fn len(&self) -> usize {
        self.tensors.len()
    }
    pub fn is_empty(&self) -> bool {
        self.tensors.is_empty()
    }
}

impl Params for ParamMap {
    fn tensor(&self, key: &str) -> Result<(&[usize], &[f32])> {
        let (s, d) = self.tensors.get(key).ok_or_else(|| Error::Invalid(format!("params: no tensor `{key}`")))?;
        Ok((s, d))
    }
    fn contains(&self, key: &str) -> bool {
        self.tensors.contains_key(key)
    }
}
