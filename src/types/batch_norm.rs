//! Eval-mode BatchNorm on the host: folded into the preceding convolution or Linear, or turned into
//! a per-channel scale/shift for an epilogue (a BN after an add or a ReLU). No shader of its own.

use crate::error::{Error, Result};

/// `y = (x - running_mean) / sqrt(running_var + eps) * weight + bias`, per channel.
#[derive(Clone, Debug, PartialEq)]
pub struct BatchNorm {
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
    pub running_mean: Vec<f32>,
    pub running_var: Vec<f32>,
    pub eps: f32,
}

impl BatchNorm {
    /// Checks that the four vectors have one length and the statistics are usable.
    pub fn new(
        weight: Vec<f32>,
        bias: Vec<f32>,
        running_mean: Vec<f32>,
        running_var: Vec<f32>,
        eps: f32,
    ) -> Result<Self> {
        let bn = BatchNorm { weight, bias, running_mean, running_var, eps };
        bn.validate()?;
        Ok(bn)
    }

    pub fn channels(&self) -> usize {
        self.weight.len()
    }

    fn validate(&self) -> Result<()> {
        let c = self.weight.len();
        if self.bias.len() != c || self.running_mean.len() != c || self.running_var.len() != c {
            return Err(Error::Invalid(format!(
                "batch norm: weight {}, bias {}, running_mean {}, running_var {} values (all must match)",
                c,
                self.bias.len(),
                self.running_mean.len(),
                self.running_var.len()
            )));
        }
        if let Some(i) = self
            .running_var
            .iter()
            .position(|&v| (v as f64 + self.eps as f64).partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater))
        {
            return Err(Error::Invalid(format!(
                "batch norm: running_var[{i}] + eps = {} + {} is not positive",
                self.running_var[i], self.eps
            )));
        }
        Ok(())
    }

    /// `(scale, shift)` with `y = x * scale + shift`: `scale = weight / sqrt(var + eps)`,
    /// `shift = bias - mean * scale` (computed in f64, rounded once).
    pub fn fold_scale_shift(&self) -> (Vec<f32>, Vec<f32>) {
        let scale: Vec<f64> = self
            .weight
            .iter()
            .zip(&self.running_var)
            .map(|(&w, &v)| w as f64 / (v as f64 + self.eps as f64).sqrt())
            .collect();
        let shift =
            scale.iter().zip(&self.bias).zip(&self.running_mean).map(|((&s, &b), &m)| (b as f64 - m as f64 * s) as f32);
        (scale.iter().map(|&s| s as f32).collect(), shift.collect())
    }

    /// Folds this BN into a preceding convolution or Linear whose weights are laid out output-major
    /// (`[out, ...]`, `out` = the BN's channels): scales each output's weights in place and returns the
    /// new bias `(bias - mean) * scale + beta` (`bias` = 0 when the layer has none).
    pub fn fold_into(&self, weight_out_major: &mut [f32], bias: Option<&[f32]>) -> Result<Vec<f32>> {
        self.validate()?;
        let c = self.channels();
        if c == 0 || !weight_out_major.len().is_multiple_of(c) {
            return Err(Error::Invalid(format!(
                "batch norm fold: {} weights do not split into {c} output channels",
                weight_out_major.len()
            )));
        }
        if let Some(b) = bias {
            if b.len() != c {
                return Err(Error::Invalid(format!("batch norm fold: bias of {} values for {c} channels", b.len())));
            }
        }
        let per = weight_out_major.len() / c;
        let mut new_bias = Vec::with_capacity(c);
        for o in 0..c {
            let s = self.weight[o] as f64 / (self.running_var[o] as f64 + self.eps as f64).sqrt();
            for w in &mut weight_out_major[o * per..(o + 1) * per] {
                *w = (*w as f64 * s) as f32;
            }
            let b = bias.map_or(0.0, |b| b[o] as f64);
            new_bias.push(((b - self.running_mean[o] as f64) * s + self.bias[o] as f64) as f32);
        }
        Ok(new_bias)
    }
}
