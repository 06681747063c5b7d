//! Scratch probe (not a test): the convolutions whose operand loads and stores were made branch-free and
//! division-free (CHANGELOG.md, "Dense kernels"), at nuScenes-frame shapes: the generic conv2d path (strided), the
//! deconvolutions (and a small one, where the branches cost most), and the few-output-channel convs that left
//! the direct kernel. Process CPU seconds per op (lavapipe's threads included, so other load matters less),
//! best of 5. Build it before and after a shader change and run the two alternately.
//! `cargo bench --bench branch_probe`
use bevdilation::ops::conv2d::{Conv2d, Conv2dDesc};
use bevdilation::ops::conv_transpose2d::ConvTranspose2d;
use bevdilation::ops::matmul::Epilogue;
use bevdilation::reference::Rng;
use bevdilation::{DType, Gpu, Kernel};
fn cpu_s() -> f64 {
    let s = std::fs::read_to_string("/proc/self/stat").unwrap();
    let rest = &s[s.rfind(')').unwrap() + 2..];
    let f: Vec<&str> = rest.split(' ').collect();
    (f[11].parse::<f64>().unwrap() + f[12].parse::<f64>().unwrap()) / 100.0
}
fn time(gpu: &Gpu, k: &Kernel, fl: f64) {
    gpu.run(&[k]).unwrap();
    gpu.sync().unwrap();
    let mut best = f64::MAX;
    for _ in 0..5 {
        let c = cpu_s();
        gpu.run(&[k]).unwrap();
        gpu.sync().unwrap();
        best = best.min(cpu_s() - c);
    }
    println!("{}: {:.3} CPU s, {:.2} GFLOP per CPU s", k.label, best, fl / (best * 1e9));
}
fn main() {
    let gpu = Gpu::new().unwrap();
    let mut rng = Rng::new(1);
    for &(cin, cout, k, s, pad, h, w) in &[
        (128usize, 128usize, 3usize, 2usize, 1usize, 112usize, 200usize),
        (256, 512, 1, 2, 0, 112, 200),
        (64, 64, 3, 2, 1, 90, 90),
        (256, 10, 3, 1, 1, 180, 180),
    ] {
        let d = Conv2dDesc::square(cin, cout, k, s, pad);
        let c = Conv2d::new(&gpu, d, &rng.vec(cout * cin * k * k, -1.0, 1.0), None).unwrap();
        let x = gpu.upload(&rng.vec(cin * h * w, -1.0, 1.0), &[cin, h, w]).unwrap();
        let (ho, wo) = ((h + 2 * pad - k) / s + 1, (w + 2 * pad - k) / s + 1);
        let out = gpu.zeros(&[cout, ho, wo], DType::F32).unwrap();
        let kn = c.kernel(&gpu, &x, &out, &Epilogue::default()).unwrap();
        time(&gpu, &kn, 2.0 * (cin * cout * k * k * ho * wo) as f64);
    }
    for &(cin, cout, s, h, w) in
        &[(256usize, 256usize, 2usize, 90usize, 90usize), (256, 256, 4, 45, 45), (32, 32, 2, 8, 8)]
    {
        let d = ConvTranspose2d::new(&gpu, cin, cout, s, &rng.vec(cin * cout * s * s, -1.0, 1.0), None).unwrap();
        let x = gpu.upload(&rng.vec(cin * h * w, -1.0, 1.0), &[cin, h, w]).unwrap();
        let out = gpu.zeros(&[cout, h * s, w * s], DType::F32).unwrap();
        let kn = d.kernel(&gpu, &x, &out, &Epilogue::default()).unwrap();
        time(&gpu, &kn, 2.0 * (cin * cout * s * s * h * w) as f64);
    }
}
