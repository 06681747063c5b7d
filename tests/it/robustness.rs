//! Bad or extreme input, and outputs, as an adversarial user would try them: every case is a
//! clear error (or a skipped frame) naming what is wrong, never a panic, a wrapped size, a file written
//! outside the place asked for, a replaced FIFO or symlink, or half a file.
use crate::common;

use std::fs;
use std::io::Read;
use std::os::unix::fs::{FileTypeExt, OpenOptionsExt};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use bevdilation::detections::DetectionsFile;
use bevdilation::frame::FrameData;
use bevdilation::model::Config;
use bevdilation::Box3d;
use common::Scratch;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

const TINY: &str = "configs/bevdilation-tiny.json";
const TINY_WEIGHTS: &str = "configs/bevdilation-tiny-synth.safetensors";

fn tiny() -> Config {
    Config::load(root().join(TINY)).unwrap()
}

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_bevdilation")).args(args).output().expect("the binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// `detect` on the tiny config with its trained weights.
fn detect(args: &[&str]) -> Output {
    let (config, weights) = (root().join(TINY), root().join(TINY_WEIGHTS));
    let mut all = vec!["detect", "--config", s(&config), "--weights", s(&weights)];
    all.extend_from_slice(args);
    run(&all)
}

fn no_panic(o: &Output, what: &str) {
    let e = stderr(o);
    assert!(!e.contains("panicked") && !e.contains("RUST_BACKTRACE"), "{what}: a panic: {e}");
}

/// Writes the tiny config's synthetic scene `seed` as a frame directory.
fn write_synth_frame(dir: &Path, seed: u64) {
    let (frame, gt) = bevdilation::synth::scene_frame(&tiny(), seed).unwrap();
    bevdilation::synth::write_frame(dir, &frame, &gt).unwrap();
}

fn frame_json(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&fs::read_to_string(dir.join("frame.json")).unwrap()).unwrap()
}

fn set_frame_json(dir: &Path, v: &serde_json::Value) {
    fs::write(dir.join("frame.json"), serde_json::to_string_pretty(v).unwrap()).unwrap();
}

fn copy_tree(from: &Path, to: &Path) {
    fs::create_dir_all(to).unwrap();
    for e in fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        if e.file_type().unwrap().is_dir() {
            copy_tree(&e.path(), &to.join(e.file_name()));
        } else {
            fs::copy(e.path(), to.join(e.file_name())).unwrap();
        }
    }
}

fn one_box(score: f32) -> DetectionsFile {
    DetectionsFile {
        boxes: vec![Box3d {
            label: "car".into(),
            label_id: 0,
            score: Some(score),
            center: [1.0, 2.0, 0.0],
            size: [4.0, 2.0, 1.5],
            yaw: 0.3,
            velocity: [0.0, 0.0],
        }],
        ..Default::default()
    }
}

// ---------------------------------------------------------------------------------------------------
// Defect 2: one bad frame of --frames is skipped, the others run.

#[test]
fn frames_run_skips_a_malformed_frame_json_and_a_partial_points_file() {
    let tmp = Scratch::new("robust-frames-skip");
    let frames = tmp.path("frames");
    write_synth_frame(&frames.join("a-good"), 1);
    write_synth_frame(&frames.join("b-partial-row"), 2);
    let points = frames.join("b-partial-row/points.bin");
    let mut bytes = fs::read(&points).unwrap();
    bytes.truncate(bytes.len() - 3);
    fs::write(&points, bytes).unwrap();
    fs::create_dir_all(frames.join("c-malformed")).unwrap();
    fs::write(frames.join("c-malformed/frame.json"), "{\"points\": ").unwrap();
    let out = tmp.path("out");

    let o = detect(&["--frames", s(&frames), "--out-dir", s(&out)]);
    no_panic(&o, "--frames with bad frames");
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "exit 1 (some frames failed), not 2: {e}");
    DetectionsFile::read(&out.join("a-good.json")).expect("the good frame ran");
    assert!(!out.join("b-partial-row.json").exists() && !out.join("c-malformed.json").exists());
    assert!(e.contains("b-partial-row") && e.contains("not whole rows"), "names the partial file: {e}");
    assert!(e.contains("c-malformed") && e.contains("frame.json"), "names the malformed frame.json: {e}");
}

// ---------------------------------------------------------------------------------------------------
// Defects 3 and 5: outputs whole or absent; FIFOs written directly, symlinks followed.

#[test]
fn an_output_symlink_is_followed_not_replaced() {
    let tmp = Scratch::new("robust-symlink");
    let target = tmp.path("real.json");
    let link = tmp.path("link.json");
    std::os::unix::fs::symlink("real.json", &link).unwrap();
    // A dangling link: the file is created where it points.
    one_box(0.5).write(&link).unwrap();
    assert!(fs::symlink_metadata(&link).unwrap().file_type().is_symlink(), "the link stays a link");
    assert_eq!(DetectionsFile::read(&target).unwrap(), one_box(0.5));
    // An existing target: replaced whole, the link kept.
    one_box(0.25).write(&link).unwrap();
    assert!(fs::symlink_metadata(&link).unwrap().file_type().is_symlink());
    assert_eq!(DetectionsFile::read(&target).unwrap(), one_box(0.25));
    assert_eq!(tmp.files(), ["link.json", "real.json"], "no temporary file left");
}

#[test]
fn an_output_fifo_is_written_directly() {
    let tmp = Scratch::new("robust-fifo");
    let fifo = tmp.path("out.fifo");
    let made = Command::new("mkfifo").arg(&fifo).status().unwrap();
    assert!(made.success());
    // The read end, non-blocking (O_NONBLOCK), so that opening it waits for no writer.
    let mut reader = fs::OpenOptions::new().read(true).custom_flags(0o4000).open(&fifo).unwrap();
    one_box(0.5).write(&fifo).unwrap();
    let mut text = String::new();
    reader.read_to_string(&mut text).unwrap();
    assert_eq!(DetectionsFile::parse(text.as_bytes()).unwrap(), one_box(0.5), "the JSON came through the FIFO");
    assert!(fs::symlink_metadata(&fifo).unwrap().file_type().is_fifo(), "the FIFO was not replaced");
    assert_eq!(tmp.files(), ["out.fifo"]);
}

#[test]
fn a_failed_write_leaves_nothing_behind() {
    let tmp = Scratch::new("robust-failed-write");
    let path = tmp.path("out.bin");
    let fail = |w: &mut dyn std::io::Write| -> std::io::Result<()> {
        w.write_all(&[7; 100_000])?;
        Err(std::io::Error::other("disk full (simulated)"))
    };
    let e = bevdilation::files::write_atomic(&path, fail).unwrap_err().to_string();
    assert!(e.contains("out.bin") && e.contains("disk full"), "{e}");
    assert!(tmp.files().is_empty(), "neither the file nor a temporary: {:?}", tmp.files());
    // An existing file is kept as it was.
    fs::write(&path, b"old").unwrap();
    bevdilation::files::write_atomic(&path, fail).unwrap_err();
    assert_eq!(fs::read(&path).unwrap(), b"old");
    assert_eq!(tmp.files(), ["out.bin"]);
}

#[test]
fn an_unwritable_out_is_found_before_the_weights_and_the_gpu() {
    let tmp = Scratch::new("robust-unwritable-out");
    let frame = tmp.path("frame");
    write_synth_frame(&frame, 3);
    // A folder under a regular file can never be made; the weights do not exist either: the output is
    // checked first, so its error is the one reported.
    fs::write(tmp.path("file"), b"x").unwrap();
    let out = tmp.path("file/sub/out.json");
    let config = root().join(TINY);
    let o = run(&[
        "detect",
        "--config",
        s(&config),
        "--weights",
        s(&tmp.path("missing.safetensors")),
        "--frame",
        s(&frame),
        "--out",
        s(&out),
    ]);
    no_panic(&o, "unwritable --out");
    assert!(!o.status.success());
    assert!(stderr(&o).contains("file/sub"), "the error names the output: {}", stderr(&o));
    let o = run(&[
        "detect",
        "--config",
        s(&config),
        "--weights",
        s(&tmp.path("missing.safetensors")),
        "--frames",
        s(&tmp.path("")),
        "--out-dir",
        s(&tmp.path("file/dir")),
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("file/dir"), "the error names the output folder: {}", stderr(&o));
}

// ---------------------------------------------------------------------------------------------------
// Defect 4: names from data never leave the output folder; frame files stay in the frame folder.

#[test]
fn a_crafted_sample_token_cannot_write_outside_the_out_dir() {
    let tmp = Scratch::new("robust-token");
    let data = tmp.path("nuscenes");
    copy_tree(&root().join("tests/data/nuscenes-frames"), &data);
    let evil = "../../evil";
    for e in fs::read_dir(data.join("v1.0-mini")).unwrap() {
        let p = e.unwrap().path();
        let text = fs::read_to_string(&p).unwrap();
        fs::write(&p, text.replace("\"s0\"", &format!("\"{evil}\""))).unwrap();
    }
    let out = tmp.path("out/deep");
    let o = detect(&[
        "--nuscenes",
        s(&data),
        "--version",
        "v1.0-mini",
        "--split",
        "mini_val",
        "--sweeps",
        "1",
        "--out-dir",
        s(&out),
    ]);
    no_panic(&o, "crafted token");
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "the crafted sample fails alone: {e}");
    assert!(e.contains(evil), "the error names the token: {e}");
    assert!(!tmp.path("evil.json").exists() && !tmp.path("out/evil.json").exists(), "nothing written outside");
    DetectionsFile::read(&out.join("s1.json")).expect("the other sample ran");
}

#[test]
fn safe_file_names() {
    use bevdilation::files::safe_file_name;
    for ok in ["s0", "3e5d0a9c7b", "000-first", "scene_1.frame-2"] {
        assert_eq!(safe_file_name(ok, "token").unwrap(), ok);
    }
    for bad in ["", ".", "..", "../x", "a/b", "/abs", ".hidden", "a\\b", "a b", "nul\0", &"x".repeat(201)] {
        let e = safe_file_name(bad, "sample token").unwrap_err().to_string();
        assert!(e.contains("sample token"), "{bad:?}: {e}");
    }
}

#[test]
fn frame_image_and_points_paths_stay_inside_the_frame_folder() {
    let tmp = Scratch::new("robust-frame-paths");
    let cfg = tiny();
    let dir = tmp.path("f");
    write_synth_frame(&dir, 4);
    let cam0 = cfg.camera.names[0].clone();
    // A copy of a valid image outside the frame folder: reading it would succeed.
    fs::copy(dir.join(format!("{cam0}.png")), tmp.path("outside.png")).unwrap();
    let outside = tmp.path("outside.png");
    std::os::unix::fs::symlink(&outside, dir.join("link.png")).unwrap();
    let original = frame_json(&dir);
    for (image, why) in [
        ("../outside.png".to_string(), "`..`"),
        (s(&outside).to_string(), "absolute"),
        ("link.png".to_string(), "symlink out"),
    ] {
        let mut v = original.clone();
        v["cameras"][0]["image"] = serde_json::json!(image);
        set_frame_json(&dir, &v);
        let e = FrameData::read(&dir, &cfg).map(|_| ()).unwrap_err().to_string();
        assert!(e.contains("image") && e.contains(&image), "{why}: {e}");
    }
    let mut v = original.clone();
    v["points"] = serde_json::json!("../points.bin");
    fs::copy(dir.join("points.bin"), tmp.path("points.bin")).unwrap();
    set_frame_json(&dir, &v);
    let e = FrameData::read(&dir, &cfg).map(|_| ()).unwrap_err().to_string();
    assert!(e.contains("points") && e.contains("../points.bin"), "{e}");
    assert!(FrameData::count_points(&dir, cfg.lidar.point_features).is_err());
    // A symlink inside the folder to a file inside it is fine.
    std::os::unix::fs::symlink(format!("{cam0}.png"), dir.join("inside.png")).unwrap();
    let mut v = original.clone();
    v["cameras"][0]["image"] = serde_json::json!("inside.png");
    set_frame_json(&dir, &v);
    FrameData::read(&dir, &cfg).unwrap();
}

#[test]
fn a_camera_name_that_is_no_file_name_writes_nothing() {
    let tmp = Scratch::new("robust-camera-name");
    let (mut frame, _) = bevdilation::synth::scene_frame(&tiny(), 5).unwrap();
    frame.cameras[1].name = "../escaped".into();
    let e = frame.write(&tmp.path("f")).unwrap_err().to_string();
    assert!(e.contains("../escaped"), "{e}");
    assert!(tmp.files().is_empty() && !tmp.path("escaped.png").exists());
}

// ---------------------------------------------------------------------------------------------------
// Defect 6 and item 3: configured sizes go through limits and checked arithmetic.

/// A change to a config's JSON.
type Edit = Box<dyn FnOnce(&mut serde_json::Value)>;

/// The tiny config's JSON with `edit` applied.
fn tiny_with(edit: impl FnOnce(&mut serde_json::Value)) -> String {
    let mut v: serde_json::Value = serde_json::from_str(&fs::read_to_string(root().join(TINY)).unwrap()).unwrap();
    edit(&mut v);
    v.to_string()
}

/// The config error for `text`, a panic being a failure.
fn config_error(text: &str) -> String {
    match std::panic::catch_unwind(|| Config::from_json(text).map(|_| ())) {
        Ok(Ok(())) => panic!("accepted"),
        Ok(Err(e)) => e.to_string(),
        Err(_) => panic!("Config::from_json panicked"),
    }
}

#[test]
fn config_sizes_beyond_their_limits_are_errors_naming_field_and_limit() {
    let cases: Vec<(&str, Edit)> = vec![
        ("svdb.mamba.expand", Box::new(|v| v["svdb"]["mamba"]["expand"] = serde_json::json!(1u64 << 62))),
        ("camera.depth_bins", Box::new(|v| v["camera"]["depth_bins"][2] = serde_json::json!(1e-300))),
        ("lidar.voxel_size", Box::new(|v| v["lidar"]["voxel_size"][0] = serde_json::json!(1e-30))),
        ("lidar.max_voxels", Box::new(|v| v["lidar"]["max_voxels"] = serde_json::json!(u64::MAX))),
        (
            "camera.backbone.base_width",
            Box::new(|v| v["camera"]["backbone"]["base_width"] = serde_json::json!(u64::MAX)),
        ),
        ("camera.input_size_hw", Box::new(|v| v["camera"]["input_size_hw"][1] = serde_json::json!(u64::MAX))),
        ("sbdb.dcn_groups", Box::new(|v| v["sbdb"]["dcn_groups"] = serde_json::json!(u64::MAX))),
        ("sbdb.mlp_ratio", Box::new(|v| v["sbdb"]["mlp_ratio"] = serde_json::json!(u64::MAX))),
        ("head.num_proposals", Box::new(|v| v["head"]["num_proposals"] = serde_json::json!(u64::MAX))),
        ("svdb.mamba.d_state", Box::new(|v| v["svdb"]["mamba"]["d_state"] = serde_json::json!(u64::MAX))),
        ("camera.bev_grid.x", Box::new(|v| v["camera"]["bev_grid"]["x"][2] = serde_json::json!(1e-300))),
    ];
    for (field, edit) in cases {
        let e = config_error(&tiny_with(edit));
        assert!(e.contains(field) && e.contains("limit"), "{field}: {e}");
    }
}

#[test]
fn config_values_must_stay_finite_as_float32() {
    for (field, edit) in [
        (
            "camera.mean_rgb",
            Box::new(|v: &mut serde_json::Value| v["camera"]["mean_rgb"][0] = serde_json::json!(1e300)) as Edit,
        ),
        ("camera.std_rgb", Box::new(|v| v["camera"]["std_rgb"][1] = serde_json::json!(1e-300))),
        ("head.post_center_range", Box::new(|v| v["head"]["post_center_range"][3] = serde_json::json!(1e39))),
        ("svdb.mamba.rms_norm_eps", Box::new(|v| v["svdb"]["mamba"]["rms_norm_eps"] = serde_json::json!(1e-50))),
    ] {
        let e = config_error(&tiny_with(edit));
        assert!(e.contains(field), "{field}: {e}");
    }
}

#[test]
fn tensor_sizes_that_overflow_are_errors() {
    let gpu = common::gpu();
    let e = gpu.zeros(&[usize::MAX, 5], bevdilation::DType::F32).unwrap_err().to_string();
    assert!(e.contains("2^64"), "{e}");
    assert!(gpu.upload(&[0.0f32; 4], &[usize::MAX, 2, 2]).is_err());
}

// ---------------------------------------------------------------------------------------------------
// Defect 7 and flag-derived sizes.

#[test]
fn huge_sweeps_are_an_error_with_the_limit() {
    let data = root().join("tests/data/nuscenes-frames");
    let tmp = Scratch::new("robust-sweeps");
    for sweeps in ["18446744073709551615", "1000000000"] {
        let o = detect(&[
            "--nuscenes",
            s(&data),
            "--version",
            "v1.0-mini",
            "--split",
            "mini_val",
            "--sweeps",
            sweeps,
            "--out-dir",
            s(&tmp.path("out")),
        ]);
        no_panic(&o, sweeps);
        assert_eq!(o.status.code(), Some(2), "{sweeps}: {}", stderr(&o));
        assert!(stderr(&o).contains("sweeps") && stderr(&o).contains("limit 100"), "{}", stderr(&o));
    }
    let nusc = bevdilation::nuscenes::NuScenes::load(&data, "v1.0-mini").unwrap();
    let sample = &nusc.sample[0];
    assert!(bevdilation::nuscenes::frames::count_points(&nusc, &data, sample, usize::MAX).is_err());
    assert!(bevdilation::nuscenes::frames::build_frame(&nusc, &data, sample, &tiny(), usize::MAX).is_err());
}

#[test]
fn synth_and_max_points_flags_are_bounded() {
    let tmp = Scratch::new("robust-flags");
    let config = root().join(TINY);
    let o = run(&["synth", "--config", s(&config), "--out", s(&tmp.path("o")), "--sweeps", "18446744073709551615"]);
    no_panic(&o, "synth --sweeps");
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("limit"), "{}", stderr(&o));
    let frame = tmp.path("frame");
    write_synth_frame(&frame, 6);
    let o = detect(&["--frame", s(&frame), "--max-points", "18446744073709551615"]);
    no_panic(&o, "--max-points");
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("max_points") && stderr(&o).contains("limit"), "{}", stderr(&o));
}

#[test]
fn a_points_file_over_the_limit_is_refused_before_it_is_read() {
    let tmp = Scratch::new("robust-big-points");
    let path = tmp.path("points.bin");
    // A sparse file: no disk space, but its size says 2^24 + 1 rows of 5 values.
    let f = fs::File::create(&path).unwrap();
    f.set_len(((bevdilation::frame::MAX_POINTS + 1) * 20) as u64).unwrap();
    let e = bevdilation::frame::read_points(&path, 5).unwrap_err().to_string();
    assert!(e.contains("limit"), "{e}");
}

// ---------------------------------------------------------------------------------------------------
// Defect 8 and item 4: values checked where they become float32 / f16.

#[test]
fn a_calibration_beyond_float32_is_an_error_naming_the_camera() {
    let tmp = Scratch::new("robust-calib");
    let cfg = tiny();
    let dir = tmp.path("f");
    write_synth_frame(&dir, 7);
    let mut v = frame_json(&dir);
    v["cameras"][1]["sensor2ego"][0][3] = serde_json::json!(1e300);
    let name = v["cameras"][1]["name"].as_str().unwrap().to_string();
    set_frame_json(&dir, &v);
    let e = FrameData::read(&dir, &cfg).map(|_| ()).unwrap_err().to_string();
    assert!(e.contains(&name) && e.contains("sensor2ego") && e.contains("float32"), "{e}");

    // The same in memory: the detector's rig refuses it.
    let (mut frame, _) = bevdilation::synth::scene_frame(&cfg, 7).unwrap();
    frame.cameras[1].sensor2ego[1][3] = 1e300;
    let e = bevdilation::model::detector::Detector::rig_for(&cfg, &frame).unwrap_err().to_string();
    assert!(e.contains(&frame.cameras[1].name) && e.contains("float32"), "{e}");
    // Finite in float32 itself, but its projection K * inverse(sensor2ego) is not.
    let (mut frame, _) = bevdilation::synth::scene_frame(&cfg, 7).unwrap();
    frame.cameras[0].sensor2ego[0][3] = 3e38;
    let rig = bevdilation::model::detector::Detector::rig_for(&cfg, &frame).unwrap();
    let e = bevdilation::ops::depth_map::DepthMap::new(&rig.own, cfg.camera.input_size_hw, [1.0, 60.0])
        .map(|_| ())
        .unwrap_err()
        .to_string();
    assert!(e.contains("camera 0") && e.contains("float32"), "{e}");
}

#[test]
fn a_weight_beyond_f16_is_an_error_naming_the_tensor() {
    use bevdilation::model::dump::{write_safetensors, HostTensor};
    use bevdilation::model::weights::{table, Layout};
    let tmp = Scratch::new("robust-f16");
    let cfg = tiny();
    let w = bevdilation::model::Weights::random(&cfg, 0);
    let specs: Vec<_> = table(&cfg).into_iter().filter(|s| !s.training_only()).collect();
    let key = specs.iter().find(|s| s.layout == Layout::Linear).unwrap().key.clone();
    let tensors: Vec<HostTensor> = specs
        .iter()
        .map(|spec| {
            let mut data = w.get(&spec.key).unwrap().to_vec();
            if spec.key == key {
                data[3] = 1e38;
            }
            HostTensor::f32(spec.key.clone(), w.shape(&spec.key).unwrap().to_vec(), data)
        })
        .collect();
    let weights = tmp.path("w.safetensors");
    write_safetensors(&weights, &tensors).unwrap();
    let frame = tmp.path("frame");
    write_synth_frame(&frame, 8);
    let config = root().join(TINY);
    let o = run(&["detect", "--config", s(&config), "--weights", s(&weights), "--frame", s(&frame), "--f16-weights"]);
    no_panic(&o, "--f16-weights");
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains(&key) && stderr(&o).contains("f16"), "names `{key}`: {}", stderr(&o));

    // The upload itself refuses an overflow too (a folded BatchNorm can overflow where the raw tensor
    // did not); f32 storage keeps the value.
    let gpu = common::gpu();
    use bevdilation::ops::matmul::WeightStorage;
    assert!(WeightStorage::F16.upload(gpu, &[1.0, 7e4], &[2]).is_err());
    assert!(WeightStorage::F16.upload(gpu, &[1.0, 6.5e4, f32::NAN], &[3]).is_ok(), "NaN passes: load checks it");
    assert!(WeightStorage::F32.upload(gpu, &[1.0, 7e4], &[2]).is_ok());
}

/// The compaction counts proposals whose box or score is not finite, kept or not (a NaN centre fails
/// the range test: it would vanish), and the report says the outputs are not finite.
#[test]
fn non_finite_gpu_outputs_are_counted_in_the_report() {
    use bevdilation::ops::box_decode::{det_words, BoxDecode, DecodeTensors, Detections, REG, ROW};
    use bevdilation::reference::box_decode::Geometry;
    use bevdilation::DType;
    let gpu = common::gpu();
    let (n, ncls, nx, ny) = (64, 3, 8, 8);
    let geometry = Geometry {
        nx,
        ny,
        scale: 8.0,
        voxel: [0.2, 0.2],
        min: [-6.4, -6.4],
        range: [-50.0, -50.0, -9.0, 50.0, 50.0, 9.0],
    };
    let bd = BoxDecode::new(n, ncls, geometry).unwrap();
    let mut rng = bevdilation::reference::Rng::new(5);
    let top: Vec<u32> = (0..n as u32).map(|i| i * 3 % (ncls * nx * ny) as u32).collect();
    let mut reg = rng.vec(n * REG, -0.5, 0.5);
    let mut logits = rng.vec(n * ncls, -1.0, 1.0);
    let heat = rng.vec(ncls * nx * ny, 0.1, 0.9);
    reg[3 * REG] = f32::NAN; // proposal 3: NaN x, dropped by the range test
    reg[10 * REG + 3] = 200.0; // proposal 10: exp(200) = inf size, kept
    logits[20 * ncls + (top[20] as usize / (nx * ny))] = f32::NAN; // proposal 20: NaN score
    let up = |v: &[f32], shape: &[usize]| gpu.upload(v, shape).unwrap();
    let (top_t, reg_t, logits_t, heat_t) =
        (gpu.upload(&top, &[n]).unwrap(), up(&reg, &[n, REG]), up(&logits, &[n, ncls]), up(&heat, &[ncls, ny, nx]));
    let z = |shape: &[usize], d: DType| gpu.zeros(shape, d).unwrap();
    let (prop, onehot, rows, qhs, det) = (
        z(&[2, n], DType::U32),
        z(&[n, ncls], DType::F32),
        z(&[n, ROW], DType::U32),
        z(&[n, ncls], DType::F32),
        z(&[det_words(n)], DType::U32),
    );
    let t = DecodeTensors { prop: &prop, reg: &reg_t, logits: &logits_t, heat: &heat_t, rows: &rows, qhs: &qhs };
    let ks = [
        bd.split(gpu, &top_t, &prop, &onehot).unwrap(),
        bd.decode(gpu, t).unwrap(),
        bd.compact(gpu, &rows, &det).unwrap(),
    ];
    gpu.run(&ks.iter().collect::<Vec<_>>()).unwrap();
    let d = Detections::from_words(&gpu.download::<u32>(&det).unwrap()).unwrap();
    assert_eq!(d.report.non_finite_outputs, 3);
    assert!(d.report.warnings().iter().any(|w| w.contains("3 proposals") && w.contains("not finite")));
    let kept_non_finite =
        d.boxes.iter().zip(&d.scores).filter(|(b, s)| !s.is_finite() || b.iter().any(|v| !v.is_finite()));
    assert_eq!(kept_non_finite.count(), 2, "the inf size and the NaN score are kept, the NaN centre is not");
}

// ---------------------------------------------------------------------------------------------------
// Defect 9: detections files are checked as float32.

#[test]
fn eval_frames_refuses_a_score_beyond_float32() {
    let tmp = Scratch::new("robust-eval-score");
    let frames = tmp.path("frames");
    write_synth_frame(&frames.join("000000"), 9);
    let dets = tmp.path("dets");
    fs::create_dir_all(&dets).unwrap();
    let text = one_box(0.5).to_json().replace("\"score\":0.5", "\"score\":1e39");
    assert!(text.contains("1e39"));
    fs::write(dets.join("000000.json"), &text).unwrap();
    let cfg = bevdilation::eval::DetectionConfig::cvpr_2019();
    let e = bevdilation::eval::frames::evaluate(&frames, &dets, &cfg).map(|_| ()).unwrap_err().to_string();
    assert!(e.contains("000000.json") && e.contains("box 0") && e.contains("score"), "{e}");
    // A score outside [0, 1] likewise.
    fs::write(dets.join("000000.json"), text.replace("1e39", "1.5")).unwrap();
    let e = bevdilation::eval::frames::evaluate(&frames, &dets, &cfg).map(|_| ()).unwrap_err().to_string();
    assert!(e.contains("box 0") && e.contains("1.5"), "{e}");
}

// ---------------------------------------------------------------------------------------------------
// The smaller ones: zero quaternions and non-rigid sensor2ego.

#[test]
fn a_zero_quaternion_is_an_error_in_frame_json_and_in_nuscenes_tables() {
    let tmp = Scratch::new("robust-quaternion");
    let data = tmp.path("nuscenes");
    copy_tree(&root().join("tests/data/nuscenes-frames"), &data);
    for (table, token) in [("calibrated_sensor", "cs-LIDAR_TOP"), ("ego_pose", "")] {
        let path = data.join(format!("v1.0-mini/{table}.json"));
        let original = fs::read_to_string(&path).unwrap();
        let mut v: serde_json::Value = serde_json::from_str(&original).unwrap();
        v[0]["rotation"] = serde_json::json!([0.0, 0.0, 0.0, 0.0]);
        let token = if token.is_empty() { v[0]["token"].as_str().unwrap().to_string() } else { token.to_string() };
        fs::write(&path, v.to_string()).unwrap();
        let e = bevdilation::nuscenes::NuScenes::load(&data, "v1.0-mini").map(|_| ()).unwrap_err().to_string();
        assert!(e.contains(table) && e.contains(&token) && e.contains("quaternion"), "{e}");
        fs::write(&path, original).unwrap();
    }
    bevdilation::nuscenes::NuScenes::load(&data, "v1.0-mini").unwrap();

    let cfg = tiny();
    let dir = tmp.path("f");
    write_synth_frame(&dir, 10);
    let mut v = frame_json(&dir);
    v["cameras"][0]["sensor2ego"] =
        serde_json::json!({"translation": [0.0, 0.0, 1.5], "rotation": [0.0, 0.0, 0.0, 0.0]});
    set_frame_json(&dir, &v);
    let e = FrameData::read(&dir, &cfg).map(|_| ()).unwrap_err().to_string();
    assert!(e.contains("quaternion"), "{e}");
}

#[test]
fn a_non_rigid_sensor2ego_is_an_error_naming_the_camera() {
    let tmp = Scratch::new("robust-rigid");
    let cfg = tiny();
    let dir = tmp.path("f");
    write_synth_frame(&dir, 11);
    let original = frame_json(&dir);
    let name = original["cameras"][1]["name"].as_str().unwrap().to_string();
    for (why, edit) in [
        (
            "scaled",
            Box::new(|m: &mut serde_json::Value| {
                for r in 0..3 {
                    m[r][0] = serde_json::json!(m[r][0].as_f64().unwrap() * 2.0);
                }
            }) as Box<dyn Fn(&mut serde_json::Value)>,
        ),
        ("sheared", Box::new(|m| m[0][1] = serde_json::json!(m[0][1].as_f64().unwrap() + 0.3))),
        (
            "reflected",
            Box::new(|m| {
                for r in 0..3 {
                    m[r][0] = serde_json::json!(-m[r][0].as_f64().unwrap());
                }
            }),
        ),
    ] {
        let mut v = original.clone();
        edit(&mut v["cameras"][1]["sensor2ego"]);
        set_frame_json(&dir, &v);
        let e = FrameData::read(&dir, &cfg).map(|_| ()).unwrap_err().to_string();
        assert!(e.contains(&name) && e.contains("rigid"), "{why}: {e}");
    }
    // Rounding to 6 decimals stays within the tolerance.
    let mut v = original.clone();
    for r in 0..3 {
        for c in 0..4 {
            let x = v["cameras"][1]["sensor2ego"][r][c].as_f64().unwrap();
            v["cameras"][1]["sensor2ego"][r][c] = serde_json::json!((x * 1e6).round() / 1e6);
        }
    }
    set_frame_json(&dir, &v);
    FrameData::read(&dir, &cfg).unwrap();
}

// ---------------------------------------------------------------------------------------------------
// Item 7: operators whose path depends on the subgroup size, at subgroups disabled (the rest have such
// tests in their own files: gemm, conv2d, sparse_conv, f16_weights, layer_norm, rms_norm, softmax,
// scan, compact, radix_sort, selective_scan).

#[test]
fn conv_transpose2d_without_subgroups() {
    use bevdilation::ops::conv_transpose2d::ConvTranspose2d;
    use bevdilation::ops::matmul::{Epilogue, MatmulCore};
    use bevdilation::reference::conv_transpose2d::conv_transpose2d;
    use bevdilation::reference::Tol;
    let gpu = common::gpu_without_subgroups();
    assert_eq!(MatmulCore::for_gpu(gpu), MatmulCore::Tiled);
    for (cin, cout, s, h, w) in [(16, 8, 2, 5, 7), (10, 6, 4, 3, 3), (8, 64, 2, 3, 3)] {
        let mut rng = bevdilation::reference::Rng::new((cin * cout + s) as u64);
        let x = rng.vec(cin * h * w, -1.0, 1.0);
        let wt = rng.vec(cin * cout * s * s, -1.0, 1.0);
        let b = rng.vec(cout, -1.0, 1.0);
        let de = ConvTranspose2d::new(gpu, cin, cout, s, &wt, Some(&b)).unwrap();
        let xt = gpu.upload(&x, &[cin, h, w]).unwrap();
        let out = gpu.zeros(&[cout, h * s, w * s], bevdilation::DType::F32).unwrap();
        gpu.run(&[&de.kernel(gpu, &xt, &out, &Epilogue::default()).unwrap()]).unwrap();
        let want = conv_transpose2d(&x, cin, h, w, &wt, cout, s, Some(&b));
        // An f32 dot product of cin terms in [-1, 1] (plus the bias).
        let tol = Tol { abs: 1e-5 * (cin as f32 + 1.0), rel: 1e-5 };
        common::assert_close(gpu, &out, &want, tol, &format!("portable deconv {cin}->{cout} s{s} {h}x{w}"));
    }
}

/// A link to a pipe (as `/dev/stdout` is, through `/proc/self/fd/1`) is written directly: the data comes
/// out of the pipe and the link stays. (A link in a scratch folder, so a regression replaces nothing of
/// the system's.)
#[test]
fn an_output_link_to_stdout_writes_into_the_pipe() {
    let tmp = Scratch::new("robust-stdout");
    let link = tmp.path("stdout");
    std::os::unix::fs::symlink("/proc/self/fd/1", &link).unwrap();
    let config = root().join(TINY);
    let o = run(&["weights", "--config", s(&config), "--write-random", s(&link)]);
    assert!(o.status.success(), "{}", stderr(&o));
    let n = u64::from_le_bytes(o.stdout[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&o.stdout[8..8 + n]).unwrap();
    assert!(header.as_object().unwrap().len() > 10, "a safetensors header came through the pipe");
    assert!(fs::symlink_metadata(&link).unwrap().file_type().is_symlink());
    assert_eq!(tmp.files(), ["stdout"]);
}
