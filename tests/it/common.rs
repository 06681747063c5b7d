//! Shared test setup: one GPU per test process, and GPU-vs-reference assertions.
#![allow(dead_code)]

use std::sync::{Arc, OnceLock};

use bevdilation::reference::{compare, Tol};
use bevdilation::{Gpu, GpuOptions, Tensor};

/// The preferred adapter (lavapipe in CI), opened once per test binary.
pub fn gpu() -> &'static Gpu {
    shared_gpu()
}

/// [`gpu`] as the shared handle a `Detector` holds.
pub fn shared_gpu() -> &'static Arc<Gpu> {
    static GPU: OnceLock<Arc<Gpu>> = OnceLock::new();
    GPU.get_or_init(|| Arc::new(Gpu::new().expect("a GPU adapter (install mesa-vulkan-drivers for lavapipe)")))
}

/// The same adapter without subgroup operations, to exercise the portable kernels.
pub fn gpu_without_subgroups() -> &'static Gpu {
    static GPU: OnceLock<Gpu> = OnceLock::new();
    GPU.get_or_init(|| {
        Gpu::with_options(&GpuOptions { disable: wgpu::Features::SUBGROUP, ..Default::default() })
            .expect("a GPU adapter")
    })
}

/// Downloads `t` and asserts it matches `want` within `tol`, naming `what` on failure.
pub fn assert_close(gpu: &Gpu, t: &Tensor, want: &[f32], tol: Tol, what: &str) {
    let got: Vec<f32> = gpu.download(t).unwrap();
    assert_slices_close(&got, want, tol, what);
}

/// A tolerance relative to the tensor's scale: `abs = frac * max|want|`, `rel` as given (golden
/// comparisons, where elements near zero have no relative precision of their own).
pub fn scaled_tol(want: &[f32], frac: f32, rel: f32) -> Tol {
    let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    Tol { abs: frac * scale, rel }
}

/// Compares `got` with `want`, prints the worst error, and records a failure in `failures` instead of
/// panicking, so that one run reports every name.
pub fn check_into(got: &[f32], want: &[f32], tol: Tol, what: &str, failures: &mut Vec<String>) {
    match compare(got, want, tol) {
        Ok(m) => {
            eprintln!("{what}: max |err| {:.3e}, {:.3} of the tolerance", m.max_abs_err, m.ratio);
            if m.ratio > 1.0 {
                failures.push(format!("{what}: element {} is {} but expected {} ({tol:?})", m.index, m.got, m.want));
            }
        }
        Err(e) => failures.push(format!("{what}: {e}")),
    }
}

/// Asserts host values `got` match `want` within `tol`, printing the worst error.
pub fn assert_slices_close(got: &[f32], want: &[f32], tol: Tol, what: &str) {
    let worst = compare(got, want, tol).unwrap_or_else(|e| panic!("{what}: {e}"));
    eprintln!("{what}: max |err| {:.3e}, {:.3} of the tolerance", worst.max_abs_err, worst.ratio);
    assert!(
        worst.ratio <= 1.0,
        "{what}: element {} is {} but the reference says {} (|err| = {}, {:.2}x the tolerance {tol:?})",
        worst.index,
        worst.got,
        worst.want,
        (worst.got - worst.want).abs(),
        worst.ratio
    );
}

/// A scratch folder for one test (tests run in parallel, so the name carries the process and the test),
/// emptied when made and removed when dropped.
pub struct Scratch(std::path::PathBuf);

impl Scratch {
    pub fn new(test: &str) -> Scratch {
        let dir = std::env::temp_dir().join(format!("bevdilation-{test}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        Scratch(dir)
    }
    pub fn dir(&self) -> &std::path::Path {
        &self.0
    }
    pub fn path(&self, name: &str) -> std::path::PathBuf {
        self.0.join(name)
    }
    /// Every file name in the folder, sorted.
    pub fn files(&self) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(&self.0)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
