//! Matching, the 101-point precision/recall and TP-error curves, AP and TP errors: the devkit's
//! `accumulate`, `calc_ap` and `calc_tp` (nuscenes/eval/detection/algo.py), step for step, in float64.

use std::collections::HashSet;

use super::{EvalBox, EvalBoxes, TpMetric, BARRIER, TP_METRICS};
use crate::nuscenes::quaternion;

/// Points of the interpolated curves (recall 0, 0.01, …, 1).
pub const NELEM: usize = 101;

/// The devkit's `DetectionMetricData`: curves sampled at the 101 recall points.
#[derive(Clone, Debug, PartialEq)]
pub struct MetricData {
    pub recall: Vec<f64>,
    pub precision: Vec<f64>,
    pub confidence: Vec<f64>,
    /// Indexed like [`TP_METRICS`].
    pub tp: [Vec<f64>; 5],
}

/// `np.linspace(0, 1, 101)`: `i * 0.01` (not `i / 100`; the exact values decide ties in the interpolation).
pub fn recall_points() -> Vec<f64> {
    let mut r: Vec<f64> = (0..NELEM).map(|i| i as f64 * (1.0 / (NELEM - 1) as f64)).collect();
    r[NELEM - 1] = 1.0;
    r
}

impl MetricData {
    /// No matches: zero precision and confidence, every error 1.
    pub fn no_predictions() -> MetricData {
        MetricData {
            recall: recall_points(),
            precision: vec![0.0; NELEM],
            confidence: vec![0.0; NELEM],
            tp: std::array::from_fn(|_| vec![1.0; NELEM]),
        }
    }

    /// The index of the highest recall reached: the last nonzero confidence (0 when there is none).
    pub fn max_recall_ind(&self) -> usize {
        self.confidence.iter().rposition(|&c| c != 0.0).unwrap_or(0)
    }
}

/// `np.interp(x, xp, fp, left, right)` for nondecreasing `xp`, reproducing numpy's choice among repeated
/// `xp` values: the segment starts at the last `xp[j] <= x`, and `x == xp[j]` returns `fp[j]`.
pub fn interp(x: &[f64], xp: &[f64], fp: &[f64], left: f64, right: f64) -> Vec<f64> {
    let n = xp.len();
    x.iter()
        .map(|&v| {
            if v.is_nan() {
                return v;
            }
            if v > xp[n - 1] {
                return right;
            }
            if v < xp[0] {
                return left;
            }
            let j = xp.partition_point(|&p| p <= v) - 1;
            if j == n - 1 || xp[j] == v {
                return fp[j];
            }
            let slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j]);
            let mut r = slope * (v - xp[j]) + fp[j];
            if r.is_nan() {
                r = slope * (v - xp[j + 1]) + fp[j + 1];
                if r.is_nan() && fp[j] == fp[j + 1] {
                    r = fp[j];
                }
            }
            r
        })
        .collect()
}

/// The devkit's `cummean`: the running mean ignoring NaNs (0 before the first value); all ones when
/// every value is NaN.
pub fn cummean(x: &[f64]) -> Vec<f64> {
    if x.iter().all(|v| v.is_nan()) {
        return vec![1.0; x.len()];
    }
    let (mut sum, mut count) = (0.0f64, 0usize);
    x.iter()
        .map(|&v| {
            if !v.is_nan() {
                sum += v;
                count += 1;
            }
            if count == 0 {
                0.0
            } else {
                sum / count as f64
            }
        })
        .collect()
}

/// xy distance of the box centres.
pub fn center_distance(gt: &EvalBox, pred: &EvalBox) -> f64 {
    let (dx, dy) = (pred.translation[0] - gt.translation[0], pred.translation[1] - gt.translation[1]);
    (dx * dx + dy * dy).sqrt()
}

fn velocity_l2(gt: &EvalBox, pred: &EvalBox) -> f64 {
    let (dx, dy) = (pred.velocity[0] - gt.velocity[0], pred.velocity[1] - gt.velocity[1]);
    (dx * dx + dy * dy).sqrt()
}

/// IoU of the two boxes aligned at one centre and orientation (sizes are checked positive on load).
fn scale_iou(gt: &EvalBox, pred: &EvalBox) -> f64 {
    let min: [f64; 3] = std::array::from_fn(|k| gt.size[k].min(pred.size[k]));
    let vol = |s: &[f64; 3]| s[0] * s[1] * s[2];
    let inter = vol(&min);
    inter / (vol(&gt.size) + vol(&pred.size) - inter)
}

/// `|angle_diff(yaw_gt, yaw_pred, period)|` with Python's floor modulo.
fn yaw_diff(gt: &EvalBox, pred: &EvalBox, period: f64) -> f64 {
    let (a, b) = (quaternion::yaw(&gt.rotation), quaternion::yaw(&pred.rotation));
    let mut d = (a - b + period / 2.0).rem_euclid(period) - period / 2.0;
    if d > std::f64::consts::PI {
        d -= 2.0 * std::f64::consts::PI;
    }
    d.abs()
}

/// 1 - attribute accuracy; NaN (ignored later) when the GT box has no attribute.
fn attr_err(gt: &EvalBox, pred: &EvalBox) -> f64 {
    if gt.attribute.is_empty() {
        f64::NAN
    } else if gt.attribute == pred.attribute {
        0.0
    } else {
        1.0
    }
}

/// The devkit's `accumulate` for one class and one match distance: greedy matching of the predictions
/// in descending score (equal scores: the later prediction first, as its reversed ascending sort of
/// `(score, index)` gives) to the closest free GT box of their sample (first in GT order on equal
/// distances), a match when the distance is below `dist_th`.
pub fn accumulate(gt: &EvalBoxes, pred: &EvalBoxes, class: usize, dist_th: f64) -> MetricData {
    let npos = gt.boxes.iter().flatten().filter(|b| b.class == class).count();
    if npos == 0 {
        return MetricData::no_predictions();
    }
    // (sample index in `pred`, box) in the order of `pred_boxes.all`.
    let preds: Vec<(usize, &EvalBox)> = pred
        .boxes
        .iter()
        .enumerate()
        .flat_map(|(s, bs)| bs.iter().map(move |b| (s, b)))
        .filter(|(_, b)| b.class == class)
        .collect();
    let mut order: Vec<usize> = (0..preds.len()).collect();
    order.sort_by(|&a, &b| preds[b].1.score.total_cmp(&preds[a].1.score).then(b.cmp(&a)));

    let (mut tp, mut fp, mut conf) = (Vec::new(), Vec::new(), Vec::new());
    let mut errs: [Vec<f64>; 5] = Default::default();
    let mut match_conf = Vec::new();
    let mut taken: HashSet<(usize, usize)> = HashSet::new();
    for &i in &order {
        let (ps, p) = preds[i];
        let gt_sample = gt.index_of(&pred.tokens[ps]);
        let gts: &[EvalBox] = gt_sample.map_or(&[], |g| &gt.boxes[g]);
        let mut min_dist = f64::INFINITY;
        let mut best = None;
        for (gi, g) in gts.iter().enumerate() {
            if g.class == class && !taken.contains(&(ps, gi)) {
                let d = center_distance(g, p);
                if d < min_dist {
                    min_dist = d;
                    best = Some(gi);
                }
            }
        }
        conf.push(p.score);
        match best {
            Some(gi) if min_dist < dist_th => {
                taken.insert((ps, gi));
                tp.push(1.0);
                fp.push(0.0);
                let g = &gts[gi];
                let period = if class == BARRIER { std::f64::consts::PI } else { 2.0 * std::f64::consts::PI };
                for (k, m) in TP_METRICS.iter().enumerate() {
                    errs[k].push(match m {
                        TpMetric::Trans => center_distance(g, p),
                        TpMetric::Scale => 1.0 - scale_iou(g, p),
                        TpMetric::Orient => yaw_diff(g, p, period),
                        TpMetric::Vel => velocity_l2(g, p),
                        TpMetric::Attr => attr_err(g, p),
                    });
                }
                match_conf.push(p.score);
            }
            _ => {
                tp.push(0.0);
                fp.push(1.0);
            }
        }
    }
    if match_conf.is_empty() {
        return MetricData::no_predictions();
    }
    let cumsum = |v: &[f64]| {
        let mut s = 0.0;
        v.iter()
            .map(|x| {
                s += x;
                s
            })
            .collect::<Vec<f64>>()
    };
    let (tp, fp) = (cumsum(&tp), cumsum(&fp));
    let prec: Vec<f64> = tp.iter().zip(&fp).map(|(t, f)| t / (f + t)).collect();
    let rec: Vec<f64> = tp.iter().map(|t| t / npos as f64).collect();
    let rec_interp = recall_points();
    let precision = interp(&rec_interp, &rec, &prec, prec[0], 0.0);
    let confidence = interp(&rec_interp, &rec, &conf, conf[0], 0.0);

    // Each error's running mean, resampled at the interpolated confidences (both reversed so that they increase).
    let conf_rev: Vec<f64> = confidence.iter().rev().copied().collect();
    let match_conf_rev: Vec<f64> = match_conf.iter().rev().copied().collect();
    let tp_curves = errs.map(|e| {
        let mean_rev: Vec<f64> = cummean(&e).into_iter().rev().collect();
        let (left, right) = (mean_rev[0], mean_rev[mean_rev.len() - 1]);
        let mut r = interp(&conf_rev, &match_conf_rev, &mean_rev, left, right);
        r.reverse();
        r
    });
    MetricData { recall: rec_interp, precision, confidence, tp: tp_curves }
}

/// The devkit's `calc_ap`: mean of `max(precision - min_precision, 0)` over the recall points above
/// `min_recall`, normalised by `1 - min_precision`.
pub fn calc_ap(md: &MetricData, min_recall: f64, min_precision: f64) -> f64 {
    let first = (100.0 * min_recall).round() as usize + 1;
    let clipped = &md.precision[first.min(NELEM)..];
    let sum: f64 = clipped.iter().map(|p| (p - min_precision).max(0.0)).sum();
    sum / clipped.len() as f64 / (1.0 - min_precision)
}

/// The devkit's `calc_tp`: the mean error over the recall points from just above `min_recall` to the
/// highest recall reached; 1 when that recall does not exceed `min_recall`.
pub fn calc_tp(md: &MetricData, min_recall: f64, metric: TpMetric) -> f64 {
    let first = (100.0 * min_recall).round() as usize + 1;
    let last = md.max_recall_ind();
    if last < first {
        return 1.0;
    }
    let curve = &md.tp[metric as usize][first..=last];
    curve.iter().sum::<f64>() / curve.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn interp_matches_numpy_on_repeated_points() {
        // np.interp([0, .5, .75, 1, 1.5], [.5, .5, 1], [1, .5, .6], right=0) == [1, .5, .55, .6, 0]
        let r = interp(&[0.0, 0.5, 0.75, 1.0, 1.5], &[0.5, 0.5, 1.0], &[1.0, 0.5, 0.6], 1.0, 0.0);
        let want = [1.0, 0.5, 0.55, 0.6, 0.0];
        for (a, b) in r.iter().zip(want) {
            assert!((a - b).abs() < 1e-12, "{r:?}");
        }
    }

    #[test]
    fn cummean_ignores_nans() {
        let r = cummean(&[f64::NAN, 1.0, f64::NAN, 3.0]);
        assert_eq!(r, [0.0, 1.0, 1.0, 2.0]);
        assert_eq!(cummean(&[f64::NAN, f64::NAN]), [1.0, 1.0]);
    }

    #[test]
    fn recall_points_are_numpy_linspace() {
        let r = recall_points();
        assert_eq!(r[7], 7.0 * 0.01);
        assert_eq!(r[100], 1.0);
    }
}
