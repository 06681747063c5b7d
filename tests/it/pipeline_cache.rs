//! The persistent pipeline cache: saved, loaded by the next device, and a corrupt, truncated or
//! foreign file is ignored (results stay correct) and rewritten at the next save.
use crate::common;

use bevdilation::gpu::PipelineCacheSetting;
use bevdilation::ops::elementwise::{map, Act, BinaryOp};
use bevdilation::reference::{elementwise as reference, Rng, Tol};
use bevdilation::{DType, Gpu, GpuOptions};
use common::Scratch;

const TOL: Tol = Tol { abs: 2e-6, rel: 2e-6 };
const MAGIC: &[u8] = b"BEVDPC01";

fn open(dir: &std::path::Path) -> Gpu {
    let opts = GpuOptions { pipeline_cache: PipelineCacheSetting::Dir(dir.to_path_buf()), ..Default::default() };
    Gpu::with_options(&opts).expect("a GPU adapter")
}

/// Compiles and runs a few pipelines and checks them against the CPU reference.
fn run_and_check(gpu: &Gpu) {
    let x = Rng::new(7).vec(777, -5.0, 5.0);
    let xt = gpu.upload(&x, &[x.len()]).unwrap();
    for act in [Act::Silu, Act::Exp, Act::Relu] {
        let out = gpu.zeros(&[x.len()], DType::F32).unwrap();
        let k = map(gpu, act, &xt, &out).unwrap();
        gpu.run(&[&k]).unwrap();
        let want = reference::elementwise(BinaryOp::Left, act, &x, &x, 1);
        common::assert_close(gpu, &out, &want, TOL, &format!("{act:?}"));
    }
}

/// Opens a device on `dir` whose file was damaged by `damage`: the file is rejected, the results
/// are correct, and a save writes a valid file that the next device loads.
fn damaged_file_is_ignored_and_rewritten(dir: &std::path::Path, file: &std::path::Path, damage: &[u8]) {
    std::fs::write(file, damage).unwrap();
    let gpu = open(dir);
    let info = gpu.pipeline_cache().unwrap();
    assert_eq!(info.loaded_bytes, 0, "a damaged file is not handed to the driver");
    assert!(info.rejected.is_some(), "the damaged file is reported as ignored");
    run_and_check(&gpu);
    gpu.save_pipeline_cache().unwrap();
    let rewritten = std::fs::read(file).unwrap();
    assert!(rewritten.starts_with(MAGIC) && rewritten != damage, "the file is rewritten");
    let next = open(dir).pipeline_cache().unwrap();
    assert_eq!(next.rejected, None, "the rewritten file is accepted");
}

#[test]
fn cache_round_trips_and_damaged_files_are_ignored() {
    let scratch = Scratch::new("pipeline-cache");
    let gpu = open(scratch.dir());
    if gpu.info().backend != wgpu::Backend::Vulkan {
        // Only Vulkan has a pipeline cache in wgpu: the option must then be a no-op.
        assert!(gpu.pipeline_cache().is_none());
        assert_eq!(gpu.save_pipeline_cache().unwrap(), None);
        return run_and_check(&gpu);
    }
    let info = gpu.pipeline_cache().expect("Vulkan devices have a pipeline cache");
    assert_eq!((info.loaded_bytes, &info.rejected), (0, &None), "an empty folder starts empty");
    assert_eq!(info.path.parent(), Some(scratch.dir()));
    run_and_check(&gpu);
    let saved = gpu.save_pipeline_cache().unwrap().expect("Vulkan returns cache data");
    assert_eq!(scratch.files().len(), 1, "one file, no temporary left: {:?}", scratch.files());
    let file = info.path.clone();
    let good = std::fs::read(&file).unwrap();
    assert!(good.starts_with(MAGIC));

    let again = open(scratch.dir());
    let info2 = again.pipeline_cache().unwrap();
    assert_eq!((info2.loaded_bytes, &info2.rejected), (saved, &None), "the next device loads the saved data");
    run_and_check(&again);
    drop((gpu, again));

    // Garbage; a truncated file; a file for another engine version (one byte of the key changed);
    // valid header with the data changed (or extended, when the driver's data is empty).
    let key_byte = MAGIC.len() + 4 + "engine ".len();
    let mut foreign = good.clone();
    foreign[key_byte] ^= 0x01;
    let mut corrupt = good.clone();
    *corrupt.last_mut().unwrap() ^= 0x55;
    if saved == 0 {
        corrupt.push(0);
    }
    let cases: [(&str, Vec<u8>); 4] = [
        ("garbage", b"definitely not a pipeline cache".repeat(40)),
        ("truncated", good[..good.len() - 3].to_vec()),
        ("foreign", foreign),
        ("corrupt", corrupt),
    ];
    for (what, bytes) in cases {
        eprintln!("case {what}");
        damaged_file_is_ignored_and_rewritten(scratch.dir(), &file, &bytes);
    }
}

#[test]
fn cache_can_be_turned_off() {
    let opts = GpuOptions { pipeline_cache: PipelineCacheSetting::Off, ..Default::default() };
    let gpu = Gpu::with_options(&opts).unwrap();
    assert!(gpu.pipeline_cache().is_none());
    assert_eq!(gpu.save_pipeline_cache().unwrap(), None);
    run_and_check(&gpu);
}
