//! CPU twin of top-k (`ops::top_k`): a stable sort of the indices by descending score.

use std::cmp::Ordering;

/// Descending order with NaN first (every NaN equal), `-0.0 == +0.0`; `None` never happens.
fn descending(a: f32, b: f32) -> Ordering {
    match (a.is_nan(), b.is_nan()) {
        (true, true) => Ordering::Equal,
        (true, false) => Ordering::Less,
        (false, true) => Ordering::Greater,
        _ => b.partial_cmp(&a).unwrap(),
    }
}

/// The indices and values of the `k` largest scores (`k <= scores.len()`), descending, ties by index.
pub fn top_k(scores: &[f32], k: usize) -> (Vec<u32>, Vec<f32>) {
    let mut order: Vec<u32> = (0..scores.len() as u32).collect();
    // slice::sort_by is stable: equal scores keep increasing indices.
    order.sort_by(|&i, &j| descending(scores[i as usize], scores[j as usize]));
    order.truncate(k);
    let values = order.iter().map(|&i| scores[i as usize]).collect();
    (order, values)
}
