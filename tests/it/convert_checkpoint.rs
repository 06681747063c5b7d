//! tools/convert_checkpoint.py (run with the system `python3`, no torch) on the fixtures of
//! tools/make_checkpoint_fixture.py: the output must equal, tensor by tensor and byte for byte, what torch and
//! safetensors themselves wrote from the same tensors (`checkpoint-small-expected.safetensors`: `keep/` for the
//! default, `f32/`, `f16/`, `bf16/` for `--dtype`, converted by torch's round-to-nearest-even). Bad inputs must
//! give a clear error, exit code 2 and leave nothing at the output path. Skips (with a note) without `python3`.

use crate::common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use common::Scratch;
use safetensors::SafeTensors;

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn data(name: &str) -> PathBuf {
    repo().join("tests/data").join(name)
}

/// The converter needs only python3; its absence fails the test rather than skipping it.
fn require_python() {
    let ok = Command::new("python3").arg("--version").output().is_ok_and(|o| o.status.success());
    assert!(ok, "the checkpoint converter tests need python3 on PATH");
}

/// Runs the converter in `cwd` with `args`.
fn convert(cwd: &Path, args: &[&std::ffi::OsStr]) -> Output {
    let out = Command::new("python3")
        .arg(repo().join("tools/convert_checkpoint.py"))
        .args(args)
        .current_dir(cwd)
        .output()
        .expect("running python3");
    eprintln!(
        "convert_checkpoint.py {:?}: {}\nstdout:\n{}stderr:\n{}",
        args,
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// `got` must hold exactly the tensors of `expected` under `prefix`, same dtype, shape and bytes.
fn assert_matches(got_path: &Path, prefix: &str) {
    let (got_bytes, want_bytes) =
        (std::fs::read(got_path).unwrap(), std::fs::read(data("checkpoint-small-expected.safetensors")).unwrap());
    let got = SafeTensors::deserialize(&got_bytes).expect("the converter's output is valid safetensors");
    let want = SafeTensors::deserialize(&want_bytes).unwrap();
    let mut want_names: Vec<String> =
        want.names().into_iter().filter_map(|n| n.strip_prefix(prefix)).map(str::to_string).collect();
    let mut got_names: Vec<String> = got.names().into_iter().map(str::to_string).collect();
    want_names.sort();
    got_names.sort();
    assert_eq!(got_names, want_names, "tensor names ({prefix})");
    assert_eq!(got_names.len(), 12, "the fixture's 12 kept tensors");
    let mut failures = Vec::new();
    for name in &want_names {
        let (g, w) = (got.tensor(name).unwrap(), want.tensor(&format!("{prefix}{name}")).unwrap());
        if g.dtype() != w.dtype() || g.shape() != w.shape() {
            failures.push(format!("{name}: {:?} {:?}, want {:?} {:?}", g.dtype(), g.shape(), w.dtype(), w.shape()));
        } else if g.data() != w.data() {
            let first = g.data().iter().zip(w.data()).position(|(a, b)| a != b);
            failures.push(format!("{name}: bytes differ (first at byte {first:?})"));
        }
    }
    assert!(failures.is_empty(), "{prefix}: {} tensors differ:\n{}", failures.len(), failures.join("\n"));
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn converts_the_zip_checkpoint_bit_exactly_in_every_dtype() {
    require_python();
    let s = Scratch::new("convert-dtypes");
    for (flag, prefix) in [(None, "keep/"), (Some("f32"), "f32/"), (Some("f16"), "f16/"), (Some("bf16"), "bf16/")] {
        let out = s.path(&format!("{prefix}safetensors").replace('/', "."));
        let mut args = vec![data("checkpoint-small.pth").into_os_string(), out.clone().into_os_string()];
        if let Some(d) = flag {
            args.extend(["--dtype".into(), d.into()]);
        }
        let args: Vec<&std::ffi::OsStr> = args.iter().map(|a| a.as_os_str()).collect();
        let o = convert(s.dir(), &args);
        assert!(o.status.success(), "conversion failed");
        let text = stdout(&o);
        assert!(
            text.contains("dropped 2 training-only tensors (1 `*.num_batches_tracked`, 1 `auxiliary_heads.*`)"),
            "the dropped count: {text}"
        );
        assert!(text.contains("stripped `module.` from 14 keys"), "{text}");
        assert!(text.contains("meta, optimizer"), "names the entries it does not convert: {text}");
        assert!(text.contains("not checked"), "says it did not check without --config: {text}");
        assert_matches(&out, prefix);
    }
    // Only the outputs are left: no temporary files.
    assert_eq!(s.files(), ["bf16.safetensors", "f16.safetensors", "f32.safetensors", "keep.safetensors"]);
}

#[test]
fn converts_the_legacy_format() {
    require_python();
    let s = Scratch::new("convert-legacy");
    let out = s.path("out.safetensors");
    let o =
        convert(s.dir(), &[data("checkpoint-small-legacy.pth").as_os_str(), out.as_os_str(), "--no-check".as_ref()]);
    assert!(o.status.success());
    assert_matches(&out, "keep/");
}

#[test]
fn runs_the_weights_check_and_fails_when_it_fails() {
    require_python();
    // The fixture is a handful of tensors, not a whole model: the engine's check must reject it, and the
    // converter must say so with exit code 1 and keep the file for inspection.
    let s = Scratch::new("convert-check");
    let out = s.path("out.safetensors");
    let args = [
        data("checkpoint-small.pth").into_os_string(),
        out.clone().into_os_string(),
        "--config".into(),
        repo().join("configs/bevdilation-tiny.json").into_os_string(),
        "--bevdilation".into(),
        env!("CARGO_BIN_EXE_bevdilation").into(),
    ];
    let o = convert(s.dir(), &args.iter().map(|a| a.as_os_str()).collect::<Vec<_>>());
    assert_eq!(o.status.code(), Some(1), "a failed check exits 1");
    let text = stdout(&o);
    assert!(text.contains("checking:") && text.contains("missing"), "runs the check and shows its report: {text}");
    assert!(stderr(&o).contains("the check FAILED"), "{}", stderr(&o));
    assert!(out.exists(), "the converted file is kept when only the check fails");
}

/// `input` must be refused with exit code 2 and an error containing `what`; an existing file at the output
/// path stays untouched and no temporary file is left; nothing runs (the evil fixture would create
/// `converter-pwned` in the working directory).
fn assert_refused(test: &str, input: &Path, what: &str) {
    let s = Scratch::new(&format!("convert-{test}"));
    let out = s.path("out.safetensors");
    std::fs::write(&out, b"previous contents").unwrap();
    let o = convert(s.dir(), &[input.as_os_str(), out.as_os_str(), "--no-check".as_ref()]);
    assert_eq!(o.status.code(), Some(2), "{test}: exit code");
    let err = stderr(&o);
    assert!(err.starts_with("error: ") && err.contains(what), "{test}: want an error about {what:?}, got {err:?}");
    assert_eq!(err.trim_end().lines().count(), 1, "{test}: a one-line error, not a traceback: {err}");
    assert_eq!(std::fs::read(&out).unwrap(), b"previous contents", "{test}: the output was overwritten");
    let files = s.files();
    assert!(files.iter().all(|f| f == "out.safetensors" || f.starts_with("input")), "{test}: left {files:?}");
}

#[test]
fn refuses_a_pickle_that_calls_os_system() {
    require_python();
    assert_refused("evil", &data("checkpoint-evil.pth"), "refusing to load: the pickle references `posix.system`");
}

#[test]
fn refuses_a_view_claiming_terabytes() {
    require_python();
    assert_refused("huge", &data("checkpoint-huge-view.pth"), "x: shape [1048576, 1048576] is implausibly large");
}

#[test]
fn refuses_truncated_and_foreign_files() {
    require_python();
    let s = Scratch::new("convert-inputs");
    let good = std::fs::read(data("checkpoint-small.pth")).unwrap();
    let legacy = std::fs::read(data("checkpoint-small-legacy.pth")).unwrap();
    let plain_pickle = b"\x80\x02]q\x00(K\x01K\x02e.".to_vec(); // pickle.dumps([1, 2], 2)
    let cases: [(&str, Vec<u8>, &str); 6] = [
        ("input-truncated-zip", good[..good.len() / 2].to_vec(), "damaged or truncated zip archive"),
        ("input-zip-without-end", good[..good.len() - 30].to_vec(), "damaged or truncated zip archive"),
        ("input-truncated-legacy", legacy[..legacy.len() - 100].to_vec(), "truncated legacy checkpoint"),
        ("input-text", b"{\"not\": \"a checkpoint\"}\n".to_vec(), "not a PyTorch checkpoint"),
        ("input-plain-pickle", plain_pickle, "not a PyTorch checkpoint"),
        ("input-empty", Vec::new(), "not a PyTorch checkpoint"),
    ];
    for (name, bytes, what) in cases {
        let input = s.path(name);
        std::fs::write(&input, bytes).unwrap();
        assert_refused(name, &input, what);
    }
    assert_refused("missing", &s.path("no-such-file.pth"), "No such file");
    // A safetensors file is not a checkpoint either.
    assert_refused("safetensors", &data("checkpoint-small-expected.safetensors"), "not a PyTorch checkpoint");
}
