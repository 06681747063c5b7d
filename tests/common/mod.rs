//! Shared test setup: one GPU per test process, and GPU-vs-reference assertions.
#![allow(dead_code)]

use std::sync::OnceLock;

use bevdilation::reference::{compare, Tol};
use bevdilation::{Gpu, GpuOptions, Tensor};

/// The preferred adapter (lavapipe in CI), opened once per test binary.
pub fn gpu() -> &'static Gpu {
    static GPU: OnceLock<Gpu> = OnceLock::new();
    GPU.get_or_init(|| Gpu::new().expect("a GPU adapter (install mesa-vulkan-drivers for lavapipe)"))
}

/// The same adapter without subgroup operations, to exercise the portable kernels.
pub fn gpu_without_subgroups() -> &'static Gpu {
    static GPU: OnceLock<Gpu> = OnceLock::new();
    GPU.get_or_init(|| {
        Gpu::with_options(&GpuOptions { adapter: None, disable: wgpu::Features::SUBGROUP }).expect("a GPU adapter")
    })
}

/// Downloads `t` and asserts it matches `want` within `tol`, naming `what` on failure.
pub fn assert_close(gpu: &Gpu, t: &Tensor, want: &[f32], tol: Tol, what: &str) {
    let got: Vec<f32> = gpu.download(t).unwrap();
    let worst = compare(&got, want, tol).unwrap_or_else(|e| panic!("{what}: {e}"));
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
