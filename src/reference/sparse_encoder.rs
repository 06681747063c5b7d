//! CPU twin of `model::sparse_encoder`: the same layer sequence on `reference::sparse_conv`, BatchNorm
//! applied unfolded in f64 after each convolution.

use super::sparse_conv::{bn_residual_relu, conv, out_sites};
use crate::error::Result;
use crate::types::params::Params;

/// Sites and `[n, c]` features of one named output.
pub type Output = (String, Vec<[i32; 4]>, Vec<f32>);

/// The encoder's layout (the config's derived sizes): the input sparse grid `[D, H, W]`, and per encoder stage
/// its basic blocks and the padding `(z, y, x)` of its stride-2 downsampling, if any.
#[derive(Clone, Debug)]
pub struct EncoderLayout {
    pub sparse_shape: [usize; 3],
    pub stages: Vec<(usize, Option<[usize; 3]>)>,
}

struct Layer<'a> {
    w: &'a dyn Params,
}

impl Layer<'_> {
    /// conv (`weight` key) + BN (`bn` prefix, eps 1e-3) + residual + ReLU from `ins` to `outs`.
    #[allow(clippy::too_many_arguments)]
    fn run(
        &self,
        weight: &str,
        bn: &str,
        ins: &[[i32; 4]],
        x: &[f32],
        outs: &[[i32; 4]],
        geometry: ([usize; 3], [usize; 3], [usize; 3]),
        residual: Option<&[f32]>,
    ) -> Result<Vec<f32>> {
        let (k, s, p) = geometry;
        let (shape, w) = self.w.tensor(weight)?;
        let (cout, cin) = (shape[0], shape[4]);
        let y = conv(ins, x, cin, outs, cout, w, None, &k, &s, &p);
        let get = |name: &str| self.w.tensor(&format!("{bn}.{name}")).map(|(_, d)| d);
        let b = (get("weight")?, get("bias")?, get("running_mean")?, get("running_var")?, 1e-3);
        Ok(bn_residual_relu(&y, cout, Some(b), residual, true))
    }
}

/// `conv_input`, `encoder_layer1..n`, `encoder_bev` of the encoder of `layout` on `sites` / `features`.
pub fn forward(
    layout: &EncoderLayout,
    weights: &dyn Params,
    sites: &[[i32; 4]],
    features: &[f32],
) -> Result<Vec<Output>> {
    let p = "pts_middle_encoder";
    let l = Layer { w: weights };
    let subm = ([3; 3], [1; 3], [1; 3]);
    let mut outputs = Vec::new();
    let mut s = sites.to_vec();
    let mut shape = layout.sparse_shape;
    let mut x =
        l.run(&format!("{p}.conv_input.0.weight"), &format!("{p}.conv_input.1"), &s, features, &s, subm, None)?;
    outputs.push(("conv_input".to_string(), s.clone(), x.clone()));
    let strided = |w: &str, bn: &str, s: &mut Vec<[i32; 4]>, shape: &mut [usize; 3], x: &mut Vec<f32>, g| {
        let (k, st, pad) = g;
        let outs = out_sites(s, *shape, k, st, pad);
        *x = l.run(w, bn, s, x, &outs, g, None)?;
        *shape = super::sparse_conv::out_shape(*shape, k, st, pad);
        *s = outs;
        Result::Ok(())
    };
    for (i, &(basic_blocks, down)) in layout.stages.iter().enumerate() {
        let sp = format!("{p}.encoder_layers.encoder_layer{}", i + 1);
        for j in 0..basic_blocks {
            let b = format!("{sp}.{j}");
            let y = l.run(&format!("{b}.conv1.weight"), &format!("{b}.bn1"), &s, &x, &s, subm, None)?;
            x = l.run(&format!("{b}.conv2.weight"), &format!("{b}.bn2"), &s, &y, &s, subm, Some(&x))?;
        }
        if let Some(padding_zyx) = down {
            let b = format!("{sp}.{basic_blocks}");
            let g = ([3; 3], [2; 3], padding_zyx);
            strided(&format!("{b}.0.weight"), &format!("{b}.1"), &mut s, &mut shape, &mut x, g)?;
        }
        outputs.push((format!("encoder_layer{}", i + 1), s.clone(), x.clone()));
    }
    let g = ([3, 1, 1], [2, 1, 1], [0; 3]);
    strided(&format!("{p}.conv_out.0.weight"), &format!("{p}.conv_out.1"), &mut s, &mut shape, &mut x, g)?;
    let g = ([2, 1, 1], [1; 3], [0; 3]);
    strided(
        &format!("{p}.conv_out_to_bev.0.weight"),
        &format!("{p}.conv_out_to_bev.1"),
        &mut s,
        &mut shape,
        &mut x,
        g,
    )?;
    outputs.push(("encoder_bev".to_string(), s, x));
    Ok(outputs)
}
