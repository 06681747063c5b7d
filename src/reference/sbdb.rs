//! CPU twin of `model::sbdb`: one SBDB layer and the cascade's image encoder, as the original's
//! forward loops (encoder levels, then `norm(deconv(x) + skip)` from the coarsest), from the
//! reference blocks.

use super::basic_block::basic_block;
use super::batch_norm::batch_norm as bn_apply;
use super::conv_transpose2d::conv_transpose2d;
use super::mm_dcn::{basic_block_dcn, MmDcnOut};
use crate::error::Result;
use crate::types::params::{batch_norm, Params};

const BN_EPS: f32 = 1e-3;

/// A feature map and its `[c, h, w]`.
pub type Map = (Vec<f32>, [usize; 3]);

/// The blocks `prefix.0..` (the first gets `stride` when it has a downsample branch).
fn blocks(p: &dyn Params, prefix: &str, stride: usize, mut x: Map) -> Result<Map> {
    let mut j = 0;
    while p.contains(&format!("{prefix}.{j}.conv1.weight")) {
        let key = format!("{prefix}.{j}");
        let s = if j == 0 && p.contains(&format!("{key}.downsample_layer.0.weight")) { stride } else { 1 };
        x = basic_block(p, &key, s, &x.0, x.1)?;
        j += 1;
    }
    Ok(x)
}

/// `img_feats` of the image encoder at `prefix` (`pts_backbone.img_layers.0`).
pub fn img_encoder(p: &dyn Params, prefix: &str, strides: &[usize], x: Map) -> Result<Vec<Map>> {
    let mut feats: Vec<Map> = Vec::new();
    let mut cur = x;
    for (l, &s) in strides.iter().enumerate() {
        cur = blocks(p, &format!("{prefix}.encoder.{l}"), s, cur)?;
        feats.push(cur.clone());
    }
    Ok(feats)
}

/// One SBDB layer at `prefix` on `x`: the output and, per level past the first, each DCN block's
/// module internals.
pub fn sbdb_layer(
    p: &dyn Params,
    prefix: &str,
    strides: &[usize],
    groups: usize,
    x: Map,
    img_feats: &[Map],
) -> Result<(Map, Vec<Vec<MmDcnOut>>)> {
    let mut feats = vec![blocks(p, &format!("{prefix}.lidar_first_encoder"), strides[0], x)?];
    let mut internals = Vec::new();
    for (l, &s) in strides.iter().enumerate().skip(1) {
        let key = format!("{prefix}.lidar_second_encoder.{}", l - 1);
        let prev = feats.last().expect("level 0");
        let mut cur = basic_block(p, &format!("{key}.0"), s, &prev.0, prev.1)?;
        let mut level = Vec::new();
        let mut b = 1;
        while p.contains(&format!("{key}.{b}.gamma1")) {
            let (out, d) = basic_block_dcn(p, &format!("{key}.{b}"), groups, &cur.0, &img_feats[l].0, cur.1)?;
            cur.0 = out;
            level.push(d);
            b += 1;
        }
        internals.push(level);
        feats.push(cur);
    }
    let mut y = feats.last().expect("a level").clone();
    for i in 0..strides.len() - 1 {
        let key = format!("{prefix}.lidar_decoder.{i}");
        let skip = &feats[feats.len() - 2 - i];
        let (shape, w) = p.tensor(&format!("{key}.0.weight"))?;
        let (cin, cout, s) = (shape[0], shape[1], shape[2]);
        let [_, h, wd] = y.1;
        let mut d = conv_transpose2d(&y.0, cin, h, wd, w, cout, s, None);
        let inner = h * s * wd * s;
        d = bn_apply(&d, inner, &batch_norm(p, &format!("{key}.1"), cout, BN_EPS)?);
        d.iter_mut().zip(&skip.0).for_each(|(v, k)| *v = v.max(0.0) + k);
        let norm = batch_norm(p, &format!("{prefix}.lidar_decoder_norm.{i}"), cout, BN_EPS)?;
        y = (bn_apply(&d, inner, &norm), [cout, h * s, wd * s]);
    }
    Ok((y, internals))
}
