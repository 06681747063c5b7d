//! Every shader parses and validates with naga, without a device.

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
fn generated_matmul_cores_match_their_generator() {
    // shaders/matmul_subgroup*.wgsl are written by tools/gen_matmul_subgroup.py: a hand edit (or a generator
    // edit without regenerating) fails here. Skips with a note where python3 is absent.
    let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = std::env::temp_dir().join(format!("bevdilation-gen-matmul-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for (rows, cols, file) in [
        (16, 64, "matmul_subgroup.wgsl"),
        (32, 64, "matmul_subgroup_tall.wgsl"),
        (64, 64, "matmul_subgroup_256.wgsl"),
        (16, 32, "matmul_subgroup_narrow.wgsl"),
    ] {
        let out = dir.join(file);
        let run = std::process::Command::new("python3")
            .arg(repo.join("tools/gen_matmul_subgroup.py"))
            .env("ROWS", rows.to_string())
            .env("COLS", cols.to_string())
            .env("OUT", &out)
            .output();
        let run = run.expect("python3 runs the shader generator (install python3)");
        assert!(
            run.status.success(),
            "gen_matmul_subgroup.py ROWS={rows} COLS={cols}: {}",
            String::from_utf8_lossy(&run.stderr)
        );
        let want = std::fs::read_to_string(&out).unwrap();
        let have = std::fs::read_to_string(repo.join("shaders").join(file)).unwrap();
        assert!(
            have == want,
            "shaders/{file} differs from what tools/gen_matmul_subgroup.py ROWS={rows} COLS={cols} writes"
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}
