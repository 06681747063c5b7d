//! The shader registry: every file in shaders/ is part of a registered shader, every registered shader
//! parses and validates with naga and is compiled by some self-check, and every generated shader matches its
//! generator.

use crate::common;

use std::collections::BTreeSet;
use std::path::Path;

fn repo() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

/// The `.wgsl` files of shaders/ as (file name, contents), sorted by name.
fn shader_files() -> Vec<(String, String)> {
    let mut files: Vec<(String, String)> = std::fs::read_dir(repo().join("shaders"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "wgsl"))
        .map(|p| (p.file_name().unwrap().to_string_lossy().into_owned(), std::fs::read_to_string(&p).unwrap()))
        .collect();
    files.sort();
    files
}

#[test]
fn every_shader_file_is_part_of_a_registered_shader() {
    let shaders = bevdilation::ops::shaders();
    let files = shader_files();
    assert!(files.len() > 40, "{} files in shaders/", files.len());
    let missing: Vec<&str> = files
        .iter()
        .filter(|(_, text)| !shaders.iter().any(|s| s.parts.contains(&text.as_str())))
        .map(|(name, _)| name.as_str())
        .collect();
    assert!(missing.is_empty(), "shaders/ files in no shader of ops::shaders(): {missing:?}");
}

#[test]
fn registered_shader_names_are_unique() {
    // The pipeline cache keys compiled modules by name.
    let mut seen = BTreeSet::new();
    let twice: Vec<&str> = bevdilation::ops::shaders().iter().map(|s| s.name).filter(|n| !seen.insert(*n)).collect();
    assert!(twice.is_empty(), "shader names registered twice: {twice:?}");
}

#[test]
fn every_shader_validates_with_naga() {
    let shaders = bevdilation::ops::shaders();
    assert!(!shaders.is_empty());
    for shader in shaders {
        let src = shader.source();
        let module = naga::front::wgsl::parse_str(&src)
            .unwrap_or_else(|e| panic!("{}: {}", shader.name, e.emit_to_string(&src)));
        let mut validator =
            naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::all());
        validator
            .subgroup_stages(naga::valid::ShaderStages::COMPUTE)
            .subgroup_operations(naga::valid::SubgroupOperationSet::all());
        validator.validate(&module).unwrap_or_else(|e| panic!("{}: {}", shader.name, e.emit_to_string(&src)));
    }
}

#[test]
fn self_checks_pass_and_cover_every_shader_file() {
    // `bevdilation devices` runs checks::self_checks(); run them on the adapter as it is and without subgroups
    // (the portable variants): every file of shaders/ must be part of a shader one of them compiled. The
    // subgroup kernels need 8-lane subgroups (lavapipe's, as in CI).
    let mut compiled = BTreeSet::new();
    let mut failed = Vec::new();
    for gpu in [common::gpu(), common::gpu_without_subgroups()] {
        for check in bevdilation::checks::self_checks() {
            let c = check(gpu).unwrap();
            if !c.passed {
                failed.push(format!("{} ({:?}): max |err| {} over {:?}", c.op, gpu.features(), c.max_abs_err, c.tol));
            }
        }
        compiled.extend(gpu.compiled_shaders());
    }
    assert!(failed.is_empty(), "self-checks failed: {failed:#?}");
    let shaders = bevdilation::ops::shaders();
    let checked: Vec<_> = shaders.iter().filter(|s| compiled.contains(s.name)).collect();
    let unchecked: Vec<String> = shader_files()
        .into_iter()
        .filter(|(_, text)| !checked.iter().any(|s| s.parts.contains(&text.as_str())))
        .map(|(name, _)| name)
        .collect();
    assert!(unchecked.is_empty(), "shaders/ files in no shader a self-check compiles: {unchecked:?}");
}

/// Runs `tools/<script>` with `env` and `OUT` set to a scratch file and asserts it writes `shaders/<file>`
/// byte for byte: a hand edit of a generated shader (or a generator edit without regenerating) fails here.
fn assert_generated(scratch: &common::Scratch, script: &str, env: &[(&str, &str)], file: &str) {
    let out = scratch.path(file);
    let run = std::process::Command::new("python3")
        .arg(repo().join("tools").join(script))
        .envs(env.iter().copied())
        .env("OUT", &out)
        .output()
        .unwrap_or_else(|e| panic!("running python3 tools/{script} (python3 is needed): {e}"));
    assert!(run.status.success(), "tools/{script} {env:?}: {}", String::from_utf8_lossy(&run.stderr));
    let want = std::fs::read_to_string(&out).unwrap();
    let have = std::fs::read_to_string(repo().join("shaders").join(file)).unwrap();
    assert!(have == want, "shaders/{file} differs from what tools/{script} {env:?} writes");
}

/// A generated shader: the generator in tools/, its environment, the file of shaders/ it writes.
struct Generated {
    script: &'static str,
    env: &'static [(&'static str, &'static str)],
    file: &'static str,
}

const GENERATED: &[Generated] = &[
    Generated {
        script: "gen_matmul_subgroup.py",
        env: &[("ROWS", "16"), ("COLS", "64")],
        file: "matmul_subgroup.wgsl",
    },
    Generated {
        script: "gen_matmul_subgroup.py",
        env: &[("ROWS", "32"), ("COLS", "64")],
        file: "matmul_subgroup_tall.wgsl",
    },
    Generated {
        script: "gen_matmul_subgroup.py",
        env: &[("ROWS", "64"), ("COLS", "64")],
        file: "matmul_subgroup_256.wgsl",
    },
    Generated {
        script: "gen_matmul_subgroup.py",
        env: &[("ROWS", "16"), ("COLS", "32")],
        file: "matmul_subgroup_narrow.wgsl",
    },
    Generated { script: "gen_conv2d_row3.py", env: &[], file: "conv2d_row3.wgsl" },
];

#[test]
fn generated_shaders_match_their_generators() {
    let scratch = common::Scratch::new("gen-shaders");
    for g in GENERATED {
        assert_generated(&scratch, g.script, g.env, g.file);
    }
}

#[test]
fn every_generated_shader_is_checked_against_its_generator() {
    // A file that says it is generated must be in GENERATED, with the generator it names.
    for (name, text) in shader_files() {
        let Some(at) = text.find("GENERATED by tools/") else { continue };
        let script = text[at + "GENERATED by tools/".len()..].split_whitespace().next().unwrap();
        assert!(
            GENERATED.iter().any(|g| g.file == name && g.script == script),
            "shaders/{name} is generated by tools/{script} but not checked against it (GENERATED in tests/it/shaders.rs)"
        );
    }
}
