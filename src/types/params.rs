//! Where model blocks and their CPU twins read tensors by official key: the [`Params`] interface, the
//! in-memory [`ParamMap`] (tests and benches: random weights at any size) and how matrix-product weights
//! are stored on the GPU.

use std::collections::BTreeMap;

use super::batch_norm::BatchNorm;
use super::rng::Rng;
use crate::error::{Error, Result};

/// How a matrix-product operator (gemm/[`super::gemm::Linear`], conv2d, conv_transpose2d, sparse_conv) stores
/// its weight on the GPU. Either way the kernels compute and accumulate in f32: f16 halves the weight's
/// memory and the bytes its loads move, at the price of rounding each weight to 11 significant bits
/// (relative error at most 2^-11 for values in the normal range of f16, |w| in [2^-14, 65504]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum WeightStorage {
    #[default]
    F32,
    /// IEEE binary16, two per u32 word (`shaders/packed_weights.wgsl`); needs no SHADER_F16.
    F16,
}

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
