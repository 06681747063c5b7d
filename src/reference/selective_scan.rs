//! CPU twin of `shaders/selective_scan.wgsl`: the plain sequential recurrence, in f64.

use super::Rng;

/// One scan, contiguous channels-last: `x`, `delta`, `z` `[l, d]`, `b`, `c` `[l, n]`, `a` `[d, n]`,
/// `d_skip`, `delta_bias` `[d]`.
#[derive(Clone, Debug)]
pub struct ScanProblem {
    pub l: usize,
    pub d: usize,
    pub n: usize,
    pub x: Vec<f32>,
    pub delta: Vec<f32>,
    pub a: Vec<f32>,
    pub b: Vec<f32>,
    pub c: Vec<f32>,
    pub d_skip: Vec<f32>,
    pub z: Option<Vec<f32>>,
    pub delta_bias: Option<Vec<f32>>,
    pub delta_softplus: bool,
}

impl ScanProblem {
    /// Random inputs with `l` steps, `d` channels, `n` states, bias, softplus and gate: raw deltas in
    /// [-4, 1) plus a bias in [-1, 1) give steps of about 0.007..2.1; A = -exp(U(ln 0.5, ln 16)) spans
    /// Mamba's initialisation (-1..-16) and a little more; everything else uniform of order 1.
    pub fn random(rng: &mut Rng, l: usize, d: usize, n: usize) -> ScanProblem {
        ScanProblem {
            l,
            d,
            n,
            x: rng.vec(l * d, -1.0, 1.0),
            delta: rng.vec(l * d, -4.0, 1.0),
            a: (0..d * n).map(|_| -rng.uniform(0.5f32.ln(), 16f32.ln()).exp()).collect(),
            b: rng.vec(l * n, -1.0, 1.0),
            c: rng.vec(l * n, -1.0, 1.0),
            d_skip: rng.vec(d, -1.0, 1.0),
            z: Some(rng.vec(l * d, -3.0, 3.0)),
            delta_bias: Some(rng.vec(d, -1.0, 1.0)),
            delta_softplus: true,
        }
    }
}

fn softplus(v: f64) -> f64 {
    if v > 20.0 {
        v
    } else {
        v.exp().ln_1p()
    }
}

/// `y [l, d]`: for each channel, `h = exp(dt*A)*h + dt*B_t*x_t`, `y_t = C_t·h + D*x_t`, times `silu(z_t)`.
pub fn selective_scan(p: &ScanProblem) -> Vec<f32> {
    let (l, d, n) = (p.l, p.d, p.n);
    let mut y = vec![0.0f32; l * d];
    let mut h = vec![0.0f64; n];
    for ch in 0..d {
        h.iter_mut().for_each(|v| *v = 0.0);
        for t in 0..l {
            let mut dt = p.delta[t * d + ch] as f64;
            if let Some(bias) = &p.delta_bias {
                dt += bias[ch] as f64;
            }
            if p.delta_softplus {
                dt = softplus(dt);
            }
            let xv = p.x[t * d + ch] as f64;
            let mut out = 0.0f64;
            for (s, hs) in h.iter_mut().enumerate() {
                let decay = (dt * p.a[ch * n + s] as f64).exp();
                *hs = decay * *hs + dt * p.b[t * n + s] as f64 * xv;
                out += p.c[t * n + s] as f64 * *hs;
            }
            out += p.d_skip[ch] as f64 * xv;
            if let Some(z) = &p.z {
                let zv = z[t * d + ch] as f64;
                out *= zv / (1.0 + (-zv).exp());
            }
            y[t * d + ch] = out as f32;
        }
    }
    y
}
