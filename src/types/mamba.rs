//! A bidirectional Mamba's parameters on the host (f32, PyTorch's layouts) and its sizes.

use super::params::{shaped, Params, WeightStorage};
use super::rng::Rng;
use crate::error::{shape_err, Result};

const OP: &str = "mamba";

#[derive(Clone, Debug, Default, PartialEq)]
pub struct MambaSizes {
    pub d_model: usize,
    pub d_inner: usize,
    pub d_state: usize,
    pub d_conv: usize,
    /// `ceil(d_model / 16)`.
    pub dt_rank: usize,
    /// `x_proj` output `dt_rank + 2 * d_state`.
    pub x_proj_out: usize,
}

/// One block's parameters on the host, f32, in PyTorch's layouts.
#[derive(Clone, Debug)]
pub struct MambaParams {
    pub sizes: MambaSizes,
    /// RMSNorm epsilon.
    pub eps: f32,
    /// `norm.weight [d_model]`.
    pub norm: Vec<f32>,
    /// `mixer.in_proj.weight [2 d_inner, d_model]` (x rows first, then z).
    pub in_proj: Vec<f32>,
    /// `mixer.conv1d.weight [d_inner, 1, d_conv]` and `.bias [d_inner]`.
    pub conv_weight: Vec<f32>,
    pub conv_bias: Vec<f32>,
    /// `mixer.x_proj.weight [dt_rank + 2 d_state, d_inner]` (dt, B, C rows).
    pub x_proj: Vec<f32>,
    /// `mixer.dt_proj.weight [d_inner, dt_rank]` and `.bias [d_inner]`.
    pub dt_proj_weight: Vec<f32>,
    pub dt_proj_bias: Vec<f32>,
    /// `mixer.A_log [d_inner, d_state]`, `mixer.D [d_inner]`.
    pub a_log: Vec<f32>,
    pub d: Vec<f32>,
    /// `mixer.out_proj.weight [d_model, d_inner]`.
    pub out_proj: Vec<f32>,
    /// How the four projections are stored on the GPU (the rest stays f32).
    pub storage: WeightStorage,
}

impl MambaParams {
    /// The (key suffix, shape) of every tensor of a block, in the order of the struct's fields.
    fn specs(s: &MambaSizes) -> [(&'static str, Vec<usize>); 10] {
        let (c, di, n, r) = (s.d_model, s.d_inner, s.d_state, s.dt_rank);
        [
            ("norm.weight", vec![c]),
            ("mixer.in_proj.weight", vec![2 * di, c]),
            ("mixer.conv1d.weight", vec![di, 1, s.d_conv]),
            ("mixer.conv1d.bias", vec![di]),
            ("mixer.x_proj.weight", vec![s.x_proj_out, di]),
            ("mixer.dt_proj.weight", vec![di, r]),
            ("mixer.dt_proj.bias", vec![di]),
            ("mixer.A_log", vec![di, n]),
            ("mixer.D", vec![di]),
            ("mixer.out_proj.weight", vec![c, di]),
        ]
    }

    fn fields(&self) -> [&Vec<f32>; 10] {
        [
            &self.norm,
            &self.in_proj,
            &self.conv_weight,
            &self.conv_bias,
            &self.x_proj,
            &self.dt_proj_weight,
            &self.dt_proj_bias,
            &self.a_log,
            &self.d,
            &self.out_proj,
        ]
    }

    fn from_fields(sizes: &MambaSizes, eps: f32, mut v: Vec<Vec<f32>>, storage: WeightStorage) -> MambaParams {
        let mut take = || v.remove(0);
        MambaParams {
            sizes: sizes.clone(),
            eps,
            norm: take(),
            in_proj: take(),
            conv_weight: take(),
            conv_bias: take(),
            x_proj: take(),
            dt_proj_weight: take(),
            dt_proj_bias: take(),
            a_log: take(),
            d: take(),
            out_proj: take(),
            storage,
        }
    }

    /// The block at `prefix` (e.g. `...mamba_autoRegression.mamba_encoder_list.0`): `prefix.norm.weight`
    /// and `prefix.mixer.*`, each checked against `sizes`.
    pub fn load(w: &dyn Params, prefix: &str, sizes: &MambaSizes, eps: f32) -> Result<MambaParams> {
        let mut v = Vec::new();
        for (suffix, shape) in MambaParams::specs(sizes) {
            let key = format!("{prefix}.{suffix}");
            v.push(shaped(w, &key, &shape)?.to_vec());
        }
        Ok(MambaParams::from_fields(sizes, eps, v, w.weight_storage()))
    }

    /// Random parameters at the scales of mamba-ssm's initialisation: dt = softplus(bias) in
    /// [0.001, 0.1], `A = -[1..=N]` with jitter, D near 1, projections of unit gain.
    pub fn random(rng: &mut Rng, sizes: &MambaSizes) -> MambaParams {
        let (c, di, n, r) = (sizes.d_model, sizes.d_inner, sizes.d_state, sizes.dt_rank);
        let lin = |rng: &mut Rng, out: usize, inp: usize| {
            let b = 1.0 / (inp as f32).sqrt();
            rng.vec(out * inp, -b, b)
        };
        let dt_bias = (0..di)
            .map(|_| {
                // Inverse softplus of a log-uniform step, as `Mamba.__init__` does.
                let dt = (rng.uniform(0.001f32.ln(), 0.1f32.ln())).exp();
                dt + (-(-dt).exp_m1()).ln()
            })
            .collect();
        let a_log = (0..di * n).map(|i| ((i % n + 1) as f32 * rng.uniform(0.8, 1.25)).ln()).collect();
        MambaParams {
            sizes: sizes.clone(),
            eps: 1e-5,
            norm: rng.vec(c, 0.5, 1.5),
            in_proj: lin(rng, 2 * di, c),
            conv_weight: rng.vec(di * sizes.d_conv, -0.5, 0.5),
            conv_bias: rng.vec(di, -0.5, 0.5),
            x_proj: lin(rng, sizes.x_proj_out, di),
            dt_proj_weight: lin(rng, di, r),
            dt_proj_bias: dt_bias,
            a_log,
            d: rng.vec(di, 0.5, 1.5),
            out_proj: lin(rng, c, di),
            storage: WeightStorage::F32,
        }
    }

    /// Checks that every tensor has the element count its sizes give.
    pub fn validate(&self) -> Result<()> {
        let s = &self.sizes;
        if s.d_model == 0 || s.d_inner == 0 || s.d_state == 0 || s.d_conv == 0 || s.dt_rank == 0 {
            return shape_err(OP, format!("empty Mamba sizes {s:?}"));
        }
        if s.x_proj_out != s.dt_rank + 2 * s.d_state {
            return shape_err(OP, format!("x_proj_out must be dt_rank + 2 d_state in {s:?}"));
        }
        for ((name, shape), v) in MambaParams::specs(s).iter().zip(self.fields()) {
            if v.len() != shape.iter().product::<usize>() {
                return shape_err(OP, format!("{name} has {} values, {shape:?} needs more or fewer", v.len()));
            }
        }
        Ok(())
    }

    /// `A = -exp(A_log)` (in f32, as mamba-ssm computes it).
    pub fn a(&self) -> Vec<f32> {
        self.a_log.iter().map(|v| -v.exp()).collect()
    }
}

/// A LayerNorm's weight and bias on the host.
#[derive(Clone, Debug)]
pub struct LnHost {
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

/// The bidirectional wrapper's parameters: `mamba_encoder_list.{0,1}`, `norm`, `norm_back`.
#[derive(Clone, Debug)]
pub struct BiMambaParams {
    pub fwd: MambaParams,
    pub bwd: MambaParams,
    pub norm: LnHost,
    pub norm_back: LnHost,
    /// LayerNorm epsilon (the original passes `norm_epsilon` to both kinds of norm).
    pub eps: f32,
}

impl BiMambaParams {
    /// The module at `prefix` (e.g. [`SVDB_MAMBA_PREFIX`]).
    pub fn load(w: &dyn Params, prefix: &str, sizes: &MambaSizes, eps: f32) -> Result<BiMambaParams> {
        let ln = |name: &str| -> Result<LnHost> {
            let get = |t: &str| shaped(w, &format!("{prefix}.{name}.{t}"), &[sizes.d_model]).map(<[f32]>::to_vec);
            Ok(LnHost { weight: get("weight")?, bias: get("bias")? })
        };
        Ok(BiMambaParams {
            fwd: MambaParams::load(w, &format!("{prefix}.mamba_encoder_list.0"), sizes, eps)?,
            bwd: MambaParams::load(w, &format!("{prefix}.mamba_encoder_list.1"), sizes, eps)?,
            norm: ln("norm")?,
            norm_back: ln("norm_back")?,
            eps,
        })
    }

    pub fn random(rng: &mut Rng, sizes: &MambaSizes) -> BiMambaParams {
        let c = sizes.d_model;
        let ln = |rng: &mut Rng| LnHost { weight: rng.vec(c, 0.5, 1.5), bias: rng.vec(c, -0.5, 0.5) };
        let (fwd, bwd) = (MambaParams::random(rng, sizes), MambaParams::random(rng, sizes));
        BiMambaParams { norm: ln(rng), norm_back: ln(rng), fwd, bwd, eps: 1e-5 }
    }

    pub fn validate(&self) -> Result<()> {
        self.fwd.validate()?;
        self.bwd.validate()?;
        if self.fwd.sizes != self.bwd.sizes {
            return shape_err(OP, format!("branch sizes differ: {:?} vs {:?}", self.fwd.sizes, self.bwd.sizes));
        }
        let c = self.fwd.sizes.d_model;
        for (name, ln) in [("norm", &self.norm), ("norm_back", &self.norm_back)] {
            if ln.weight.len() != c || ln.bias.len() != c {
                return shape_err(OP, format!("{name} must hold {c} channels"));
            }
        }
        Ok(())
    }
}
