//! The weights table and the safetensors loader: the table derived from each config equals the
//! official state_dict listing (`tests/data/weights/names-*.txt`), the golden file loads cleanly, and
//! fabricated bad files give one report naming every problem.

use crate::common;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use bevdilation::model::weights::{format_names, format_table, table, Layout, TensorSpec};
use bevdilation::model::{Config, Weights, WeightsReport};
use bevdilation::reference::Rng;
use bevdilation::Error;
use common::Scratch;
use safetensors::{serialize, Dtype, SafeTensors};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}
fn data(rel: &str) -> PathBuf {
    root().join("tests/data").join(rel)
}
fn config(name: &str) -> Config {
    Config::load(root().join("configs").join(format!("bevdilation-{name}.json"))).unwrap()
}

/// Asserts two tables are equal line by line, showing the first difference.
fn assert_same_lines(got: &str, want: &str, what: &str) {
    for (i, (g, w)) in got.lines().zip(want.lines()).enumerate() {
        assert_eq!(g, w, "{what}: line {} differs", i + 1);
    }
    assert_eq!(got.lines().count(), want.lines().count(), "{what}: line counts differ");
    assert_eq!(got, want, "{what}: differs (line endings?)");
}

#[test]
fn table_equals_the_official_names() {
    for name in ["tiny", "nuscenes"] {
        let path = data(&format!("weights/names-{name}.txt"));
        let want = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        assert_same_lines(&format_names(&table(&config(name))), &want, &format!("names-{name}.txt"));
    }
}

#[test]
fn committed_tables_are_up_to_date() {
    // weights-format/*.txt are `bevdilation weights --config C` output; regenerate them with it.
    for name in ["tiny", "nuscenes"] {
        let path = root().join(format!("weights-format/bevdilation-{name}.txt"));
        let want = std::fs::read_to_string(&path).unwrap();
        assert_same_lines(&format_table(&table(&config(name))), &want, &path.display().to_string());
    }
}

#[test]
fn table_layouts_match_shapes() {
    let t = table(&config("nuscenes"));
    for s in &t {
        let rank = s.shape.len();
        let ok = match s.layout {
            Layout::SpConv3d => rank == 5,
            Layout::Conv2d | Layout::ConvTranspose2d => rank == 4,
            Layout::Conv1d => rank == 3,
            Layout::Linear => rank == 2,
            Layout::BnNumBatchesTracked => rank == 0,
            Layout::Param => rank >= 1,
            _ => rank == 1,
        };
        assert!(ok, "{} {:?} has layout {:?}", s.key, s.shape, s.layout);
    }
    // spot checks of the layout conventions
    let get = |k: &str| t.iter().find(|s| s.key == k).unwrap();
    assert_eq!(get("pts_middle_encoder.SVDB.img_layer.decoder.0.0.weight").layout, Layout::ConvTranspose2d);
    assert_eq!(
        get("pts_middle_encoder.SVDB.mamba_autoRegression.mamba_encoder_list.0.norm.weight").layout,
        Layout::RmsNormWeight
    );
    assert_eq!(get("pts_middle_encoder.SVDB.mamba_autoRegression.norm.bias").layout, Layout::LnBias);
    assert_eq!(get("pts_backbone.layers.0.lidar_second_encoder.0.1.gamma1").layout, Layout::Param);
    assert_eq!(get("img_backbone.layer3.5.bn3.running_var").layout, Layout::BnRunningVar);
}

#[test]
fn golden_weights_load_cleanly() {
    let cfg = config("tiny");
    let path = data("golden/tiny-seed100.safetensors");
    let w = Weights::load_prefixed(&path, &cfg, "weights/").unwrap_or_else(|e| panic!("{e}"));
    let t = table(&cfg);
    let readable: Vec<&TensorSpec> = t.iter().filter(|s| !s.training_only()).collect();
    assert_eq!(w.len(), readable.len());
    let r = w.report();
    assert!(r.is_ok());
    assert_eq!(r.ignored.len(), t.len() - readable.len(), "every num_batches_tracked is ignored");
    assert!(r.ignored.iter().all(|k| k.ends_with(".num_batches_tracked")));
    assert!(r.outside_prefix > 0, "inputs/ and expected/ are skipped");

    // Every tensor equals what an independent safetensors reader finds.
    let bytes = std::fs::read(&path).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    for s in readable {
        let v = st.tensor(&format!("weights/{}", s.key)).unwrap();
        assert_eq!(v.dtype(), Dtype::F32);
        let want: Vec<f32> = v.data().chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect();
        let got = w.tensor(&s.key).unwrap();
        assert_eq!(got.shape, &s.shape[..]);
        assert_eq!(got.data, &want[..], "{}", s.key);
    }
    let bn = w.bn("pts_middle_encoder.conv_input.1").unwrap();
    assert_eq!(bn.running_var, w.get("pts_middle_encoder.conv_input.1.running_var").unwrap());
    assert_eq!(bn.weight.len(), 8);
    let ln = w.ln("pts_middle_encoder.SVDB.mamba_autoRegression.norm").unwrap();
    assert_eq!(ln.bias.len(), 24);
    let (wt, b) = w.weight_bias("pts_bbox_head.shared_conv").unwrap();
    assert_eq!((wt.shape, b.map(|b| b.len())), (&[32, 32, 3, 3][..], Some(32)));
    let (_, b) = w.weight_bias("pts_bbox_head.heatmap_head.0.conv").unwrap();
    assert!(b.is_none());
    assert!(w.get("pts_middle_encoder.conv_input.1.num_batches_tracked").is_err());
    assert!(w.get("no.such.key").is_err());
}

/// A tensor to write: key, safetensors dtype, shape, little-endian bytes.
struct Entry {
    key: String,
    dtype: Dtype,
    shape: Vec<usize>,
    bytes: Vec<u8>,
}

fn f32_entry(key: &str, shape: &[usize], data: &[f32]) -> Entry {
    Entry { key: key.into(), dtype: Dtype::F32, shape: shape.to_vec(), bytes: bytemuck::cast_slice(data).to_vec() }
}

/// Random f32 weights for every readable tensor of `cfg`'s table (running_var kept positive).
fn synthetic(cfg: &Config, seed: u64) -> Vec<(String, Vec<usize>, Vec<f32>)> {
    let mut rng = Rng::new(seed);
    table(cfg)
        .into_iter()
        .filter(|s| !s.training_only())
        .map(|s| {
            let (lo, hi) = if s.layout == Layout::BnRunningVar { (0.5, 1.5) } else { (-1.0, 1.0) };
            let data = rng.vec(s.numel(), lo, hi);
            (s.key, s.shape, data)
        })
        .collect()
}

/// Writes `entries` with the safetensors crate (an independent writer) to `path`.
fn write(entries: &[Entry], path: PathBuf) -> PathBuf {
    let views: Vec<(String, safetensors::tensor::TensorView)> = entries
        .iter()
        .map(|e| (e.key.clone(), safetensors::tensor::TensorView::new(e.dtype, e.shape.clone(), &e.bytes).unwrap()))
        .collect();
    std::fs::write(&path, serialize(views, None).unwrap()).unwrap();
    path
}

fn report_of(path: &Path, cfg: &Config) -> WeightsReport {
    match Weights::load(path, cfg) {
        Ok(_) => panic!("{} loaded", path.display()),
        Err(Error::Weights(r)) => *r,
        Err(e) => panic!("expected a weights report, got {e}"),
    }
}

const CONV_IN: &str = "pts_middle_encoder.conv_input.0.weight";
const F16_KEY: &str = "pts_bbox_head.shared_conv.weight";
const BF16_KEY: &str = "img_neck.fpn_convs.0.conv.weight";
const MISSING: &str = "pts_middle_encoder.SVDB.add_features";
const MISSHAPED: &str = "pts_backbone.layers.1.lidar_decoder.0.0.weight";
const INT_KEY: &str = "pts_middle_encoder.SVDB.fg_pred.3.bias";

/// The tiny model with: one key missing, one misshaped, one extra, one stored as I32, one f16,
/// one bf16, plus training-only entries (num_batches_tracked, auxiliary_heads.*).
fn bad_entries(cfg: &Config) -> Vec<Entry> {
    let mut out = Vec::new();
    for (key, shape, data) in synthetic(cfg, 7) {
        match key.as_str() {
            MISSING => continue,
            MISSHAPED => out.push(f32_entry(&key, &[shape[0], shape[1], 3, 3], &vec![0.5; shape[0] * shape[1] * 9])),
            INT_KEY => out.push(Entry { key, dtype: Dtype::I32, shape, bytes: vec![0; 4] }),
            F16_KEY => out.push(Entry {
                key,
                dtype: Dtype::F16,
                shape,
                bytes: data.iter().flat_map(|&x| half::f16::from_f32(x).to_le_bytes()).collect(),
            }),
            BF16_KEY => out.push(Entry {
                key,
                dtype: Dtype::BF16,
                shape,
                bytes: data.iter().flat_map(|&x| half::bf16::from_f32(x).to_le_bytes()).collect(),
            }),
            _ => out.push(f32_entry(&key, &shape, &data)),
        }
    }
    out.push(f32_entry("pts_bbox_head.extra_layer.weight", &[4, 2], &[0.0; 8]));
    out.push(f32_entry("auxiliary_heads.0.weight", &[3], &[0.0; 3]));
    out.push(Entry {
        key: "pts_middle_encoder.conv_input.1.num_batches_tracked".into(),
        dtype: Dtype::I64,
        shape: vec![],
        bytes: 7i64.to_le_bytes().to_vec(),
    });
    out
}

#[test]
fn f16_and_bf16_are_converted_on_the_host() {
    let cfg = config("tiny");
    let clean: Vec<Entry> = bad_entries(&cfg)
        .into_iter()
        .filter(|e| e.key != MISSHAPED && e.key != INT_KEY && e.key != "pts_bbox_head.extra_layer.weight")
        .collect();
    let mut clean = clean;
    let syn: HashMap<String, (Vec<usize>, Vec<f32>)> =
        synthetic(&cfg, 7).into_iter().map(|(k, s, d)| (k, (s, d))).collect();
    for k in [MISSING, MISSHAPED, INT_KEY] {
        let (s, d) = &syn[k];
        clean.push(f32_entry(k, s, d));
    }
    let dir = Scratch::new("weights-f16");
    let path = write(&clean, dir.path("f16-bf16.safetensors"));
    let w = Weights::load(&path, &cfg).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(w.report().ignored, ["auxiliary_heads.0.weight", "pts_middle_encoder.conv_input.1.num_batches_tracked"]);
    let (_, want) = &syn[F16_KEY];
    let got = w.get(F16_KEY).unwrap();
    for (g, x) in got.iter().zip(want) {
        assert_eq!(*g, half::f16::from_f32(*x).to_f32());
        // f16 keeps 11 significant bits: relative error at most 2^-11 on [-1, 1] normals.
        assert!((g - x).abs() <= x.abs() * 4.9e-4 + 6e-8, "{g} vs {x}");
    }
    let (_, want) = &syn[BF16_KEY];
    for (g, x) in w.get(BF16_KEY).unwrap().iter().zip(want) {
        assert_eq!(*g, half::bf16::from_f32(*x).to_f32());
    }
    let (_, want) = &syn[CONV_IN];
    assert_eq!(w.get(CONV_IN).unwrap(), &want[..]);
}

#[test]
fn every_problem_is_reported_at_once() {
    let cfg = config("tiny");
    let dir = Scratch::new("weights-every");
    let path = write(&bad_entries(&cfg), dir.path("bad.safetensors"));
    let r = report_of(&path, &cfg);
    assert_eq!(r.missing, [(MISSING.to_string(), vec![1, 24])]);
    assert_eq!(r.misshaped.len(), 1);
    assert_eq!(r.misshaped[0].key, MISSHAPED);
    assert_eq!(
        (r.misshaped[0].expected.clone(), r.misshaped[0].found.clone()),
        (vec![32, 32, 2, 2], vec![32, 32, 3, 3])
    );
    assert_eq!(r.unexpected, [("pts_bbox_head.extra_layer.weight".to_string(), vec![4, 2], "F32".to_string())]);
    assert_eq!(r.unsupported_dtype, [(INT_KEY.to_string(), "I32".to_string())]);
    assert!(r.truncated.is_empty() && r.malformed.is_empty() && r.fatal.is_none());
    assert_eq!(r.ignored, ["auxiliary_heads.0.weight", "pts_middle_encoder.conv_input.1.num_batches_tracked"]);
    assert_eq!(r.problems(), 4);
    let text = r.to_string();
    for needle in [
        "4 problems",
        "missing (1):",
        "pts_middle_encoder.SVDB.add_features [1, 24]",
        "expected [32, 32, 2, 2], found [32, 32, 3, 3]",
        "unexpected (1):",
        "I32 (accepted: F32, F16, BF16)",
        "1 `*.num_batches_tracked`, auxiliary_heads.0.weight",
    ] {
        assert!(text.contains(needle), "report lacks `{needle}`:\n{text}");
    }
}

#[test]
fn truncated_files_are_reported_with_the_rest() {
    let cfg = config("tiny");
    let dir = Scratch::new("weights-truncated");
    let path = write(&bad_entries(&cfg), dir.path("bad.safetensors"));
    let bytes = std::fs::read(&path).unwrap();
    let (header_len, meta) = SafeTensors::read_metadata(&bytes).unwrap();
    let data_len = bytes.len() - 8 - header_len;
    // Cut 10 kB: every tensor ending past the new end is truncated, the others still checked.
    let cut = data_len - 10_000;
    let mut want: Vec<String> =
        meta.tensors().iter().filter(|(_, i)| i.data_offsets.1 > cut).map(|(k, _)| k.to_string()).collect();
    want.sort();
    assert!(!want.is_empty());
    let short = path.with_file_name("truncated.safetensors");
    std::fs::write(&short, &bytes[..8 + header_len + cut]).unwrap();
    let r = report_of(&short, &cfg);
    let mut got: Vec<String> = r.truncated.iter().map(|t| t.0.clone()).collect();
    got.sort();
    assert_eq!(got, want);
    assert!(r.truncated.iter().all(|t| t.3 == cut));
    // The other problems are still found (unless their own tensor was among the truncated).
    assert_eq!(r.missing.len(), 1);
    assert_eq!(r.unexpected.len(), usize::from(!want.contains(&"pts_bbox_head.extra_layer.weight".to_string())));
    assert!(r.to_string().contains("which has only"));

    // Cut inside the header: nothing can be read.
    let tiny = path.with_file_name("header-cut.safetensors");
    std::fs::write(&tiny, &bytes[..100]).unwrap();
    let r = report_of(&tiny, &cfg);
    assert!(r.fatal.as_deref().unwrap().contains("truncated"), "{r}");
    std::fs::write(&tiny, &bytes[..5]).unwrap();
    assert!(report_of(&tiny, &cfg).fatal.is_some());
    let r = report_of(&path.with_file_name("does-not-exist.safetensors"), &cfg);
    assert!(r.fatal.as_deref().unwrap().contains("cannot open"));
}

#[test]
fn malformed_headers_and_non_finite_values_are_reported() {
    let cfg = config("tiny");
    // Hand-built header: one entry with a byte count that does not match its shape, one without dtype.
    let good: Vec<Entry> = synthetic(&cfg, 3)
        .into_iter()
        .map(|(k, s, mut d)| {
            if k == CONV_IN {
                d[5] = f32::NAN;
                d[6] = f32::INFINITY;
            }
            f32_entry(&k, &s, &d)
        })
        .collect();
    let dir = Scratch::new("weights-malformed");
    let path = write(&good, dir.path("nan.safetensors"));
    let r = report_of(&path, &cfg);
    assert_eq!(r.non_finite, [(CONV_IN.to_string(), 2)]);
    assert_eq!(r.problems(), 1);

    let header = r#"{"a.weight":{"dtype":"F32","shape":[3],"data_offsets":[0,8]},"b.weight":{"shape":[1],"data_offsets":[8,12]}}"#;
    let mut bytes = (header.len() as u64).to_le_bytes().to_vec();
    bytes.extend_from_slice(header.as_bytes());
    bytes.extend_from_slice(&[0u8; 12]);
    let path = path.with_file_name("malformed.safetensors");
    std::fs::write(&path, &bytes).unwrap();
    let r = report_of(&path, &cfg);
    let keys: Vec<&str> = r.malformed.iter().map(|m| m.0.as_str()).collect();
    assert_eq!(keys, ["a.weight", "b.weight"]);
    assert_eq!(r.missing.len(), table(&cfg).iter().filter(|s| !s.training_only()).count());
}

#[test]
fn from_tensors_checks_like_a_file() {
    let cfg = config("tiny");
    let w = Weights::from_tensors(&cfg, synthetic(&cfg, 11)).unwrap();
    assert_eq!(w.get(CONV_IN).unwrap().len(), 8 * 27 * 5);
    let mut t = synthetic(&cfg, 11);
    t.retain(|(k, _, _)| k != MISSING);
    match Weights::from_tensors(&cfg, t) {
        Err(Error::Weights(r)) => assert_eq!(r.missing.len(), 1),
        other => panic!("expected a missing-key report, got {other:?}"),
    }
}

#[test]
fn cli_prints_and_checks() {
    let exe = env!("CARGO_BIN_EXE_bevdilation");
    let tiny = root().join("configs/bevdilation-tiny.json");
    let out = std::process::Command::new(exe).args(["weights", "--config"]).arg(&tiny).output().unwrap();
    assert!(out.status.success());
    let want = std::fs::read_to_string(root().join("weights-format/bevdilation-tiny.txt")).unwrap();
    assert_eq!(String::from_utf8(out.stdout).unwrap(), want);

    let golden = data("golden/tiny-seed100.safetensors");
    let out = std::process::Command::new(exe)
        .args(["weights", "--prefix", "weights/", "--config"])
        .arg(&tiny)
        .arg("--check")
        .arg(&golden)
        .output()
        .unwrap();
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(out.status.success(), "{text}");
    assert!(text.contains("OK, 724 tensors"), "{text}");

    let cfg = config("tiny");
    let dir = Scratch::new("weights-cli");
    let bad = write(&bad_entries(&cfg), dir.path("cli-bad.safetensors"));
    let out = std::process::Command::new(exe)
        .args(["weights", "--config"])
        .arg(&tiny)
        .arg("--check")
        .arg(&bad)
        .output()
        .unwrap();
    let text = String::from_utf8(out.stdout).unwrap();
    assert_eq!(out.status.code(), Some(1), "{text}");
    assert!(text.contains("missing (1):") && text.contains("misshaped (1):"), "{text}");

    // A bad config is an error (exit 2) naming the field.
    let out = std::process::Command::new(exe).args(["weights", "--config", "/nonexistent.json"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8(out.stderr).unwrap().contains("/nonexistent.json"));
}

#[test]
fn table_follows_the_config() {
    // Distinct strides: decoder.0 undoes the coarsest level (kernel = its stride), as the
    // original builds `for idx in range(levels - 1, 0, -1)`.
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(root().join("configs/bevdilation-tiny.json")).unwrap()).unwrap();
    v["svdb"]["img_encoder_strides"] = serde_json::json!([1, 2, 4]);
    v["svdb"]["img_encoder_blocks"] = serde_json::json!([2, 0, 3]);
    v["sbdb"]["channels"] = serde_json::json!(24);
    v["sbdb"]["dcn_groups"] = serde_json::json!(3);
    v["head"]["sparse_fuse_layers"] = serde_json::json!(3);
    let cfg = Config::from_json(&v.to_string()).unwrap();
    let t = table(&cfg);
    let shape = |k: &str| t.iter().find(|s| s.key == k).map(|s| s.shape.clone());
    let p = "pts_middle_encoder.SVDB.img_layer";
    assert_eq!(shape(&format!("{p}.decoder.0.0.weight")), Some(vec![8, 8, 4, 4]));
    assert_eq!(shape(&format!("{p}.decoder.1.0.weight")), Some(vec![8, 8, 2, 2]));
    assert!(shape(&format!("{p}.encoder.0.1.conv1.weight")).is_some());
    assert!(shape(&format!("{p}.encoder.1.1.conv1.weight")).is_none());
    assert!(shape(&format!("{p}.encoder.2.3.conv1.weight")).is_some());
    // sbdb.channels = LiDAR width 24: no projection block in layer 0 (the original's conditional).
    assert!(shape("pts_backbone.layers.0.lidar_first_encoder.0.downsample_layer.0.weight").is_none());
    assert!(shape("pts_backbone.layers.0.lidar_first_encoder.1.conv1.weight").is_none());
    assert_eq!(shape("pts_backbone.layers.0.lidar_second_encoder.0.1.dcn.offset.weight"), Some(vec![54, 24]));
    assert_eq!(shape("pts_bbox_head.fuse_convs.1.conv.weight"), Some(vec![56, 56, 1]));
    assert_eq!(shape("pts_bbox_head.fuse_convs.2.conv.weight"), Some(vec![32, 56, 1]));
}

#[test]
fn built_in_bytes_load_like_the_file() {
    let cfg = config("tiny");
    let dir = Scratch::new("weights-static");
    let entries: Vec<Entry> = synthetic(&cfg, 11).iter().map(|(k, s, d)| f32_entry(k, s, d)).collect();
    let path = write(&entries, dir.path("static.safetensors"));
    let from_file = Weights::load(&path, &cfg).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    // Once as read, once shifted by a byte (include_bytes! promises no alignment): f32 data that is
    // not 4-byte aligned is copied, never reinterpreted.
    for shift in [0, 1] {
        let mut buf = vec![0u8; shift];
        buf.extend(&bytes);
        let leaked: &'static [u8] = &Box::leak(buf.into_boxed_slice())[shift..];
        let w = Weights::from_static(leaked, "built-in test weights", &cfg).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(w.len(), from_file.len());
        for (key, _, _) in synthetic(&cfg, 11) {
            assert_eq!(w.get(&key).unwrap(), from_file.get(&key).unwrap(), "{key} (shift {shift})");
        }
    }
    // A truncated copy is refused with the name given, as a truncated file would be.
    let cut: &'static [u8] = Box::leak(bytes[..bytes.len() - 100].to_vec().into_boxed_slice());
    let err = Weights::from_static(cut, "built-in test weights", &cfg).unwrap_err().to_string();
    assert!(err.contains("built-in test weights") && err.contains("truncated"), "{err}");
}
