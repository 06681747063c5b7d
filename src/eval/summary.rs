//! The metrics of one evaluation (the devkit's `DetectionMetrics`) and `metrics_summary.json` in the
//! devkit's layout, undefined values (NaN there) written as `null`.

use std::path::Path;

use serde::ser::SerializeMap;
use serde::{Serialize, Serializer};
use serde_json::{json, Value};

use super::algo::{accumulate, calc_ap, calc_tp};
use super::{DetectionConfig, EvalBoxes, DETECTION_NAMES, TP_METRICS};
use crate::error::{Error, Result};

/// Per-class APs and TP errors and their summaries.
#[derive(Clone, Debug, PartialEq)]
pub struct Metrics {
    pub cfg: DetectionConfig,
    /// `[class][threshold]`, thresholds as `cfg.dist_ths`.
    pub label_aps: Vec<Vec<f64>>,
    /// `[class][metric]` in [`TP_METRICS`] order; `None` where undefined for the class.
    pub label_tp_errors: Vec<[Option<f64>; 5]>,
    /// The submission's `meta`, copied into the summary.
    pub meta: Value,
    pub eval_time: f64,
}

impl Metrics {
    /// Accumulates every class at every match distance and computes APs and TP errors (`DetectionEval.evaluate`).
    pub fn compute(gt: &EvalBoxes, pred: &EvalBoxes, cfg: &DetectionConfig) -> Metrics {
        let start = std::time::Instant::now();
        let mut label_aps = Vec::new();
        let mut label_tp_errors = Vec::new();
        for class in 0..DETECTION_NAMES.len() {
            let mut aps = Vec::new();
            let mut tp_md = None;
            for &th in &cfg.dist_ths {
                let md = accumulate(gt, pred, class, th);
                aps.push(calc_ap(&md, cfg.min_recall, cfg.min_precision));
                if th == cfg.dist_th_tp {
                    tp_md = Some(md);
                }
            }
            let tp_md = tp_md.unwrap_or_else(|| accumulate(gt, pred, class, cfg.dist_th_tp));
            label_aps.push(aps);
            label_tp_errors.push(TP_METRICS.map(|m| m.defined_for(class).then(|| calc_tp(&tp_md, cfg.min_recall, m))));
        }
        Metrics {
            cfg: cfg.clone(),
            label_aps,
            label_tp_errors,
            meta: Value::Null,
            eval_time: start.elapsed().as_secs_f64(),
        }
    }

    /// Per class, the mean AP over the match distances.
    pub fn mean_dist_aps(&self) -> Vec<f64> {
        self.label_aps.iter().map(|a| a.iter().sum::<f64>() / a.len() as f64).collect()
    }

    /// mAP: the mean over classes of [`Metrics::mean_dist_aps`].
    pub fn mean_ap(&self) -> f64 {
        let m = self.mean_dist_aps();
        m.iter().sum::<f64>() / m.len() as f64
    }

    /// Per metric, the mean over the classes where it is defined (mATE, mASE, mAOE, mAVE, mAAE).
    pub fn tp_errors(&self) -> [Option<f64>; 5] {
        std::array::from_fn(|k| {
            let v: Vec<f64> = self.label_tp_errors.iter().filter_map(|e| e[k]).collect();
            (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
        })
    }

    /// `max(0, 1 - error)` per metric (an undefined error scores as the devkit's NaN would: `max(0, NaN) = 0`).
    pub fn tp_scores(&self) -> [f64; 5] {
        self.tp_errors().map(|e| e.map_or(0.0, |e| (1.0 - e).max(0.0)))
    }

    /// NDS = (mean_ap_weight * mAP + sum of TP scores) / (mean_ap_weight + 5).
    pub fn nd_score(&self) -> f64 {
        let s: f64 = self.tp_scores().iter().sum();
        (self.cfg.mean_ap_weight * self.mean_ap() + s) / (self.cfg.mean_ap_weight + TP_METRICS.len() as f64)
    }

    /// `metrics_summary.json` as a JSON value (a `Value` sorts the keys; [`Metrics::summary_text`] keeps the
    /// devkit's order).
    pub fn summary_json(&self) -> Value {
        serde_json::to_value(OrderedValue::from_summary(self)).expect("a summary is valid JSON")
    }

    /// The summary JSON text, keys in the devkit's order, indented like its `json.dump(…, indent=2)`.
    pub fn summary_text(&self) -> String {
        let mut out = Vec::new();
        let mut ser =
            serde_json::Serializer::with_formatter(&mut out, serde_json::ser::PrettyFormatter::with_indent(b"  "));
        OrderedValue::from_summary(self).serialize(&mut ser).expect("serialising to memory");
        String::from_utf8(out).expect("JSON is UTF-8")
    }

    /// Writes `dir/metrics_summary.json` (creating `dir`).
    pub fn write_summary(&self, dir: &Path) -> Result<()> {
        std::fs::create_dir_all(dir).map_err(|e| Error::Data(format!("{}: cannot create: {e}", dir.display())))?;
        let path = dir.join("metrics_summary.json");
        crate::files::write_bytes(&path, (self.summary_text() + "\n").as_bytes())
    }

    /// The devkit's printout: mAP, the five mean errors, NDS, then a per-class table.
    pub fn table(&self) -> String {
        let f = |v: Option<f64>| v.map_or("   nan".to_string(), |v| format!("{v:6.3}"));
        let mut s = format!("mAP: {:.4}\n", self.mean_ap());
        for (m, e) in TP_METRICS.iter().zip(self.tp_errors()) {
            s += &format!("{}: {}\n", m.summary_name(), e.map_or("nan".to_string(), |e| format!("{e:.4}")));
        }
        s += &format!("NDS: {:.4}\nEval time: {:.1}s\n\nPer-class results:\n", self.nd_score(), self.eval_time);
        s += &format!(
            "{:<20}  {:>6}  {:>6}  {:>6}  {:>6}  {:>6}  {:>6}\n",
            "Object Class", "AP", "ATE", "ASE", "AOE", "AVE", "AAE"
        );
        for (c, name) in DETECTION_NAMES.iter().enumerate() {
            let e = &self.label_tp_errors[c];
            s += &format!(
                "{:<20}  {:6.3}  {}  {}  {}  {}  {}\n",
                name,
                self.mean_dist_aps()[c],
                f(e[0]),
                f(e[1]),
                f(e[2]),
                f(e[3]),
                f(e[4])
            );
        }
        s
    }
}

/// The summary as a tree of ordered objects (for the file; `Value` would sort the keys).
enum OrderedValue {
    Leaf(Value),
    Object(Vec<(String, OrderedValue)>),
}

impl Serialize for OrderedValue {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        match self {
            OrderedValue::Leaf(v) => v.serialize(s),
            OrderedValue::Object(entries) => {
                let mut m = s.serialize_map(Some(entries.len()))?;
                for (k, v) in entries {
                    m.serialize_entry(k, v)?;
                }
                m.end()
            }
        }
    }
}

impl OrderedValue {
    fn from_summary(m: &Metrics) -> OrderedValue {
        use OrderedValue::{Leaf, Object};
        let names = || DETECTION_NAMES.iter().map(|s| s.to_string());
        let tp = |e: &[Option<f64>; 5]| {
            Object(TP_METRICS.iter().map(|k| (k.key().to_string(), Leaf(json!(e[*k as usize])))).collect())
        };
        let c = &m.cfg;
        Object(vec![
            (
                "label_aps".into(),
                Object(
                    names()
                        .zip(&m.label_aps)
                        .map(|(n, a)| {
                            (
                                n,
                                Object(
                                    c.dist_ths.iter().zip(a).map(|(t, v)| (format!("{t:?}"), Leaf(json!(v)))).collect(),
                                ),
                            )
                        })
                        .collect(),
                ),
            ),
            (
                "mean_dist_aps".into(),
                Object(names().zip(m.mean_dist_aps()).map(|(n, v)| (n, Leaf(json!(v)))).collect()),
            ),
            ("mean_ap".into(), Leaf(json!(m.mean_ap()))),
            ("label_tp_errors".into(), Object(names().zip(&m.label_tp_errors).map(|(n, e)| (n, tp(e))).collect())),
            ("tp_errors".into(), tp(&m.tp_errors())),
            ("tp_scores".into(), tp(&m.tp_scores().map(Some))),
            ("nd_score".into(), Leaf(json!(m.nd_score()))),
            ("eval_time".into(), Leaf(json!(m.eval_time))),
            (
                "cfg".into(),
                Object(vec![
                    (
                        "class_range".into(),
                        Object(names().zip(c.class_range).map(|(n, r)| (n, Leaf(json!(r)))).collect()),
                    ),
                    ("dist_fcn".into(), Leaf(json!("center_distance"))),
                    ("dist_ths".into(), Leaf(json!(c.dist_ths))),
                    ("dist_th_tp".into(), Leaf(json!(c.dist_th_tp))),
                    ("min_recall".into(), Leaf(json!(c.min_recall))),
                    ("min_precision".into(), Leaf(json!(c.min_precision))),
                    ("max_boxes_per_sample".into(), Leaf(json!(c.max_boxes_per_sample))),
                    ("mean_ap_weight".into(), Leaf(json!(c.mean_ap_weight))),
                ]),
            ),
            ("meta".into(), Leaf(m.meta.clone())),
        ])
    }
}
