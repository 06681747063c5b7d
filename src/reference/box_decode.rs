//! CPU twin of `ops::box_decode` (docs/model.md §6.3-6.6): the proposals' world centres, box
//! decoding, scores, labels and the `post_center_range` filter, in float32 as the original.

pub use crate::types::box_decode::Geometry;

/// One decoded proposal.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Decoded {
    pub bbox: [f32; 9],
    pub score: f32,
    pub label: u32,
    pub keep: bool,
}

/// Decodes proposal `i`: `reg` = center 2, height 1, dim 3, rot 2, vel 2; `logits [ncls]`;
/// `heat_at_class` = `H[class, cell]`.
pub fn decode(g: &Geometry, reg: &[f32], logits: &[f32], class: usize, cell: usize, heat_at_class: f32) -> Decoded {
    let (x, y) = g.world(reg[0], reg[1], cell);
    let (dx, dy, dz) = (reg[3].exp(), reg[4].exp(), reg[5].exp());
    let z = reg[2] - dz * 0.5;
    let yaw = reg[6].atan2(reg[7]);
    let score = 1.0 / (1.0 + (-logits[class]).exp()) * heat_at_class;
    let keep = [x, y, z].iter().enumerate().all(|(a, &v)| v >= g.range[a] && v <= g.range[a + 3]);
    // torch's argmax over the one-hot-masked scores: the class, or 0 when every entry is 0.
    let label = if score > 0.0 { class as u32 } else { 0 };
    Decoded { bbox: [x, y, z, dx, dy, dz, yaw, reg[8], reg[9]], score, label, keep }
}
