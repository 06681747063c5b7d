//! Scratch probe (not a test): is SHADER_F16 arithmetic worth it on this adapter? Times a chain of
//! independent vec4 FMAs in f16 (`enable f16;`) against the same in f32, and the unpack that f16 weight
//! storage adds (`unpack2x16float` of loaded words, then f32 FMAs) against f32 loads, alternating in one
//! process. `cargo bench --bench f16_arith_probe -- [ROUNDS]`. Prints GFLOP/s per variant.
use std::time::Instant;

use bevdilation::gpu::Shader;
use bevdilation::{DType, Gpu};

const THREADS: usize = 64 * 256;
/// FMA steps per thread (below lavapipe's 65535 loop iterations).
const ITERS: u32 = 2048;

bevdilation::shader_params! {
    /// The probes' uniform.
    pub struct Params { pub iters: u32, pub pad0: u32, pub pad1: u32, pub pad2: u32 }
}

const ARITH_F32: Shader = Shader {
    name: "probe_f32",
    parts: &["
struct Params { iters: u32, pad0: u32, pad1: u32, pad2: u32 }
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read_write> out: array<vec4<f32>>;
@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let s = f32(gid.x & 7u) * 0.001;
    var x0 = vec4<f32>(s); var x1 = vec4<f32>(s + 0.1); var x2 = vec4<f32>(s + 0.2); var x3 = vec4<f32>(s + 0.3);
    var x4 = vec4<f32>(s + 0.4); var x5 = vec4<f32>(s + 0.5); var x6 = vec4<f32>(s + 0.6); var x7 = vec4<f32>(s + 0.7);
    let m = vec4<f32>(0.999);
    let a = vec4<f32>(0.001);
    for (var i = 0u; i < p.iters; i++) {
        x0 = fma(x0, m, a); x1 = fma(x1, m, a); x2 = fma(x2, m, a); x3 = fma(x3, m, a);
        x4 = fma(x4, m, a); x5 = fma(x5, m, a); x6 = fma(x6, m, a); x7 = fma(x7, m, a);
    }
    out[gid.x] = x0 + x1 + x2 + x3 + x4 + x5 + x6 + x7;
}
"],
};

const ARITH_F16: Shader = Shader {
    name: "probe_f16",
    parts: &["
enable f16;
struct Params { iters: u32, pad0: u32, pad1: u32, pad2: u32 }
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read_write> out: array<vec4<f32>>;
@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let s = f16(gid.x & 7u) * 0.001h;
    var x0 = vec4<f16>(s); var x1 = vec4<f16>(s + 0.1h); var x2 = vec4<f16>(s + 0.2h); var x3 = vec4<f16>(s + 0.3h);
    var x4 = vec4<f16>(s + 0.4h); var x5 = vec4<f16>(s + 0.5h); var x6 = vec4<f16>(s + 0.6h); var x7 = vec4<f16>(s + 0.7h);
    let m = vec4<f16>(0.999h);
    let a = vec4<f16>(0.001h);
    for (var i = 0u; i < p.iters; i++) {
        x0 = fma(x0, m, a); x1 = fma(x1, m, a); x2 = fma(x2, m, a); x3 = fma(x3, m, a);
        x4 = fma(x4, m, a); x5 = fma(x5, m, a); x6 = fma(x6, m, a); x7 = fma(x7, m, a);
    }
    out[gid.x] = vec4<f32>(x0 + x1 + x2 + x3 + x4 + x5 + x6 + x7);
}
"],
};

/// Weight loads: each step reads one vec4 of words (f32 bitcast, or 8 halves of which 4 are used, as
/// packed_weights.wgsl's packed_value4 does) and does 8 vec4 FMAs with it.
const LOADS: Shader = Shader {
    name: "probe_loads",
    parts: &["
override HALF: bool = false;
struct Params { iters: u32, pad0: u32, pad1: u32, pad2: u32 }
@group(0) @binding(0) var<uniform> p: Params;
@group(0) @binding(1) var<storage, read_write> out: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> w: array<vec4<u32>>;
@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let s = f32(gid.x & 7u) * 0.001;
    var x0 = vec4<f32>(s); var x1 = vec4<f32>(s + 0.1); var x2 = vec4<f32>(s + 0.2); var x3 = vec4<f32>(s + 0.3);
    var x4 = vec4<f32>(s + 0.4); var x5 = vec4<f32>(s + 0.5); var x6 = vec4<f32>(s + 0.6); var x7 = vec4<f32>(s + 0.7);
    let a = vec4<f32>(0.001);
    let n = arrayLength(&w);
    for (var i = 0u; i < p.iters; i++) {
        let e = (i * 4u + (gid.x & 63u) * 4u) % (n * 4u);
        var m: vec4<f32>;
        if (HALF) {
            let v = w[(e >> 3u) % n];
            let upper = (e & 4u) != 0u;
            m = vec4<f32>(unpack2x16float(select(v.x, v.z, upper)), unpack2x16float(select(v.y, v.w, upper)));
        } else {
            m = bitcast<vec4<f32>>(w[e >> 2u]);
        }
        x0 = fma(x0, m, a); x1 = fma(x1, m, a); x2 = fma(x2, m, a); x3 = fma(x3, m, a);
        x4 = fma(x4, m, a); x5 = fma(x5, m, a); x6 = fma(x6, m, a); x7 = fma(x7, m, a);
    }
    out[gid.x] = x0 + x1 + x2 + x3 + x4 + x5 + x6 + x7;
}
"],
};

fn main() {
    let rounds: usize = std::env::args().filter(|a| a != "--bench").nth(1).and_then(|s| s.parse().ok()).unwrap_or(5);
    let gpu = Gpu::new().expect("a GPU adapter");
    let has_f16 = gpu.features().contains(wgpu::Features::SHADER_F16);
    println!("{} — SHADER_F16 {has_f16}", gpu.info().name);
    let out = gpu.zeros(&[THREADS * 4], DType::F32).unwrap();
    let words: Vec<u32> = (0..4096u32).map(|i| (0.999f32 + i as f32 * 1e-7).to_bits()).collect();
    let halves: Vec<half::f16> = (0..8192).map(|i| half::f16::from_f32(0.999 + (i % 8) as f32 * 1e-4)).collect();
    let (w32, w16) = (gpu.upload(&words, &[4096]).unwrap(), gpu.upload(&halves, &[8192]).unwrap());
    let params = Params { iters: ITERS, pad0: 0, pad1: 0, pad2: 0 };
    let grid = || gpu.grid((THREADS / 64) as u64).unwrap();
    let mut variants = vec![];
    let k = |shader: &Shader, consts: &[(&str, f64)], tensors: &[&bevdilation::Tensor]| {
        let pl = gpu.pipeline(shader, "main", consts).unwrap();
        gpu.kernel(shader.name, pl, &params, tensors, grid()).unwrap()
    };
    variants.push(("f32 arithmetic", k(&ARITH_F32, &[], &[&out])));
    if has_f16 {
        variants.push(("f16 arithmetic", k(&ARITH_F16, &[], &[&out])));
    }
    variants.push(("f32 loads + f32 FMAs", k(&LOADS, &[("HALF", 0.0)], &[&out, &w32])));
    variants.push(("f16 loads (unpack) + f32 FMAs", k(&LOADS, &[("HALF", 1.0)], &[&out, &w16])));
    let flop = (THREADS as u64 * ITERS as u64 * 8 * 4 * 2) as f64;
    let mut best = vec![f64::INFINITY; variants.len()];
    for _ in 0..rounds {
        for (i, (_, kern)) in variants.iter().enumerate() {
            let t = Instant::now();
            gpu.run(&[kern]).unwrap();
            gpu.sync().unwrap();
            best[i] = best[i].min(t.elapsed().as_secs_f64());
        }
    }
    for ((name, _), t) in variants.iter().zip(best) {
        println!("{name:<32} {:8.2} ms  {:7.2} GFLOP/s", t * 1e3, flop / t * 1e-9);
    }
}
