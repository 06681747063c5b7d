//! Scratch probe (not a test): the library GEMM against minimal kernels of the same design, checked vs unchecked
//! (`create_shader_module_trusted`) modules, storage buffers vs rgba32float textures, and other subgroup cores,
//! alternating in one process; prints wall and process CPU time (every thread's run time from /proc/self/task/*/schedstat) per op.
//! `cargo bench --bench gemm_probe -- N|MxNxK ROUNDS VARIANT...` with VARIANT one of `lib` (ops::gemm),
//! `lib-checked` / `lib-unchecked` (its source as a raw module), `lib-old` (the core in
//! /tmp/matmul_subgroup_old.wgsl, e.g. `git show 6ab68a1:shaders/matmul_subgroup.wgsl`), `PATH:TILE_ROWS`
//! or `PATH:TILE_ROWS:TILE_COLS` (any core file), `mini` / `mini-unchecked` / `mini2` (minimal kernel; mini2 broadcasts once per 4 k),
//! `tex` / `tex-unchecked` (the minimal kernel reading A and B through textureLoad). N a multiple of 128.
use std::sync::Arc;
use std::time::Instant;

use bevdilation::ops::gemm::{gemm, GemmDesc, SHADERS};
use bevdilation::ops::matmul::{Epilogue, MatmulCore};
use bevdilation::reference::Rng;
use bevdilation::{DType, Gpu};

/// CPU time of the whole process (lavapipe's worker threads included) in seconds, at nanosecond resolution:
/// the sum of each live thread's run time from /proc/self/task/*/schedstat.
fn cpu_s() -> f64 {
    let mut ns = 0u64;
    for t in std::fs::read_dir("/proc/self/task").unwrap().flatten() {
        if let Ok(s) = std::fs::read_to_string(t.path().join("schedstat")) {
            ns += s.split(' ').next().and_then(|v| v.parse::<u64>().ok()).unwrap_or(0);
        }
    }
    ns as f64 * 1e-9
}

fn mini(texture: bool, once: bool) -> String {
    let rows = 16;
    let mut s = String::new();
    s += "struct P { m: u32, n: u32, k: u32, pad: u32 }\n@group(0) @binding(0) var<uniform> p: P;\n";
    if texture {
        s += "@group(0) @binding(1) var ta: texture_2d<f32>;\n@group(0) @binding(2) var tb: texture_2d<f32>;\n";
    } else {
        s += "@group(0) @binding(1) var<storage, read> a: array<vec4<f32>>;\n@group(0) @binding(2) var<storage, read> b: array<vec4<f32>>;\n";
    }
    s += "@group(0) @binding(3) var<storage, read_write> c: array<vec4<f32>>;\n";
    s += "@compute @workgroup_size(64)\nfn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>, @builtin(local_invocation_index) t: u32, @builtin(subgroup_invocation_id) lane: u32) {\n";
    s += "  let tiles_n = p.n / 64u; let tile = wid.x + nwg.x * wid.y; let tn = tile % tiles_n; let tm = tile / tiles_n;\n";
    s += "  let row0 = tm * 64u + (t / 16u) * 16u; let col4 = tn * 16u + (t % 16u); let k4 = p.k / 4u; let n4 = p.n / 4u;\n";
    for r in 0..rows {
        s += &format!("  var c{r} = vec4<f32>(0.0);\n");
    }
    s += "  for (var k0 = 0u; k0 < p.k; k0 += 32u) {\n    let ka = k0 / 4u + lane;\n";
    for r in 0..rows {
        if texture {
            s += &format!("    let a{r} = textureLoad(ta, vec2<u32>(ka, row0 + {r}u), 0);\n");
        } else {
            s += &format!("    let a{r} = a[(row0 + {r}u) * k4 + ka];\n");
        }
    }
    if once {
        for j in 0..8 {
            for ci in 0..4 {
                let kk = 4 * j + ci;
                s += &format!("    let b{kk} = b[(k0 + {kk}u) * n4 + col4];\n");
            }
            for r in 0..rows {
                s += &format!("    let w{r}_{j} = subgroupBroadcast(a{r}, {j}u);\n");
                for (ci, comp) in "xyzw".chars().enumerate() {
                    s += &format!("    c{r} += w{r}_{j}.{comp} * b{};\n", 4 * j + ci);
                }
            }
        }
    }
    for j in 0..if once { 0 } else { 8 } {
        for (ci, comp) in "xyzw".chars().enumerate() {
            let kk = 4 * j + ci;
            if texture {
                s += &format!("    let b{kk} = textureLoad(tb, vec2<u32>(col4, k0 + {kk}u), 0);\n");
            } else {
                s += &format!("    let b{kk} = b[(k0 + {kk}u) * n4 + col4];\n");
            }
            for r in 0..rows {
                s += &format!("    c{r} += subgroupBroadcast(a{r}, {j}u).{comp} * b{kk};\n");
            }
        }
    }
    s += "  }\n";
    for r in 0..rows {
        s += &format!("  c[(row0 + {r}u) * n4 + col4] = c{r};\n");
    }
    s += "}\n";
    s
}

struct Raw {
    pipeline: wgpu::ComputePipeline,
    bg: wgpu::BindGroup,
    wgs: u32,
}

fn module(gpu: &Gpu, src: &str, unchecked: bool) -> wgpu::ShaderModule {
    let desc = wgpu::ShaderModuleDescriptor { label: None, source: wgpu::ShaderSource::Wgsl(src.into()) };
    if unchecked {
        unsafe { gpu.device.create_shader_module_trusted(desc, wgpu::ShaderRuntimeChecks::unchecked()) }
    } else {
        gpu.device.create_shader_module(desc)
    }
}

fn pipeline(gpu: &Gpu, m: &wgpu::ShaderModule, consts: &[(&str, f64)]) -> wgpu::ComputePipeline {
    gpu.device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
        label: None,
        layout: None,
        module: m,
        entry_point: Some("main"),
        compilation_options: wgpu::PipelineCompilationOptions {
            constants: consts,
            zero_initialize_workgroup_memory: false,
        },
        cache: None,
    })
}

fn run_raw(gpu: &Gpu, r: &Raw) {
    let mut enc = gpu.device.create_command_encoder(&Default::default());
    {
        let mut pass = enc.begin_compute_pass(&Default::default());
        pass.set_pipeline(&r.pipeline);
        pass.set_bind_group(0, &r.bg, &[]);
        pass.dispatch_workgroups(r.wgs, 1, 1);
    }
    gpu.queue.submit([enc.finish()]);
    gpu.sync().unwrap();
}

fn texture(gpu: &Gpu, data: &[f32], w4: u32, h: u32) -> wgpu::TextureView {
    let tex = gpu.device.create_texture(&wgpu::TextureDescriptor {
        label: None,
        size: wgpu::Extent3d { width: w4, height: h, depth_or_array_layers: 1 },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format: wgpu::TextureFormat::Rgba32Float,
        usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
        view_formats: &[],
    });
    gpu.queue.write_texture(
        tex.as_image_copy(),
        bytemuck::cast_slice(data),
        wgpu::TexelCopyBufferLayout { offset: 0, bytes_per_row: Some(w4 * 16), rows_per_image: None },
        wgpu::Extent3d { width: w4, height: h, depth_or_array_layers: 1 },
    );
    tex.create_view(&Default::default())
}

fn main() {
    let args: Vec<String> = std::env::args().filter(|a| a != "--bench").collect();
    // N (a square product) or MxNxK (the lib and core-file variants only).
    let dims: Vec<usize> =
        args.get(1).map(|s| s.split('x').map(|v| v.parse().unwrap()).collect()).unwrap_or(vec![1024]);
    let (m, nc, kd) = if dims.len() == 3 { (dims[0], dims[1], dims[2]) } else { (dims[0], dims[0], dims[0]) };
    let n = m;
    let square = m == nc && nc == kd;
    let rounds: usize = args.get(2).map(|s| s.parse().unwrap()).unwrap_or(3);
    let variants: Vec<String> = args[3..].to_vec();
    let gpu = Gpu::new().unwrap();
    let mut rng = Rng::new(1);
    let ah = rng.vec(m * kd, -1.0, 1.0);
    let bh = rng.vec(kd * nc, -1.0, 1.0);
    let a = gpu.upload(&ah, &[m, kd]).unwrap();
    let b = gpu.upload(&bh, &[kd, nc]).unwrap();
    let out = gpu.zeros(&[m, nc], DType::F32).unwrap();
    let flops = 2.0 * (m * nc * kd) as f64;
    let params = [n as u32, n as u32, n as u32, 0u32];
    let uniform = gpu.device.create_buffer(&wgpu::BufferDescriptor {
        label: None,
        size: 16,
        usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    gpu.queue.write_buffer(&uniform, 0, bytemuck::cast_slice(&params));
    let (ta, tb) = if square {
        (texture(&gpu, &ah, n as u32 / 4, n as u32), texture(&gpu, &bh, n as u32 / 4, n as u32))
    } else {
        (texture(&gpu, &[0.0; 64], 1, 16), texture(&gpu, &[0.0; 64], 1, 16))
    };
    let mut runs: Vec<(String, Box<dyn Fn()>)> = vec![];
    let gpu = Arc::new(gpu);
    for v in &variants {
        // `PATH:TILE_ROWS` or `PATH:TILE_ROWS:TILE_COLS` (64 columns when left out).
        let (v, core_file, tm, tn) = match v.split(':').collect::<Vec<_>>()[..] {
            [file, tm] => (&"lib-old".to_string(), Some(file.to_string()), tm.parse::<usize>().unwrap(), 64),
            [file, tm, tn] => {
                (&"lib-old".to_string(), Some(file.to_string()), tm.parse::<usize>().unwrap(), tn.parse().unwrap())
            }
            _ => (v, None, 64, 64),
        };
        let label = core_file.clone().unwrap_or(v.clone());
        match v.as_str() {
            "lib" => {
                let k = gemm(
                    &gpu,
                    &a,
                    &b,
                    &out,
                    &GemmDesc { core: Some(MatmulCore::Subgroup), ..Default::default() },
                    &Epilogue::default(),
                )
                .unwrap();
                let g = gpu.clone();
                runs.push((
                    v.clone(),
                    Box::new(move || {
                        g.run(&[&k]).unwrap();
                        g.sync().unwrap();
                    }),
                ));
            }
            "lib-unchecked" | "lib-checked" | "lib-old" => {
                let src = if v == "lib-old" {
                    let parts = SHADERS.subgroup.parts;
                    let old = std::fs::read_to_string(core_file.as_deref().unwrap_or("/tmp/matmul_subgroup_old.wgsl"))
                        .unwrap();
                    parts[..parts.len() - 1].concat() + &old
                } else {
                    SHADERS.subgroup.source()
                };
                let sm = module(&gpu, &src, v == "lib-unchecked");
                let consts = [
                    ("CH_AXIS", 1.0),
                    ("B_VEC4", 1.0),
                    ("A_VEC4", 1.0),
                    ("ACT", 0.0),
                    ("HAS_BIAS", 0.0),
                    ("RES", 0.0),
                    ("HAS_POST", 0.0),
                ];
                let pl = pipeline(&gpu, &sm, &consts);
                let p = [m, nc, kd, 1, 0, m * kd, kd, 1, 0, 0, nc, 1, 0, 0].map(|x| x as u32);
                let mut words = p.to_vec();
                words.resize(16, 0);
                let ub = gpu.device.create_buffer(&wgpu::BufferDescriptor {
                    label: None,
                    size: 64,
                    usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                    mapped_at_creation: false,
                });
                gpu.queue.write_buffer(&ub, 0, bytemuck::cast_slice(&words));
                let dummy = gpu.zeros(&[4], DType::F32).unwrap();
                let layout = pl.get_bind_group_layout(0);
                let mut entries = vec![wgpu::BindGroupEntry { binding: 0, resource: ub.as_entire_binding() }];
                for (i, t) in [&a, &b, &out, &dummy, &dummy, &dummy, &dummy].iter().enumerate() {
                    entries
                        .push(wgpu::BindGroupEntry { binding: i as u32 + 1, resource: t.buffer().as_entire_binding() });
                }
                let bg = gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
                    label: None,
                    layout: &layout,
                    entries: &entries,
                });
                let r = Raw { pipeline: pl, bg, wgs: (m.div_ceil(tm) * nc.div_ceil(tn)) as u32 };
                let g = gpu.clone();
                runs.push((label, Box::new(move || run_raw(&g, &r))));
            }
            "mini" | "mini-unchecked" | "tex" | "tex-unchecked" | "mini2" => {
                assert!(square, "{v} needs a square product");
                let tex = v.starts_with("tex");
                let sm = module(&gpu, &mini(tex, v == "mini2"), v.ends_with("unchecked"));
                let pl = pipeline(&gpu, &sm, &[]);
                let layout = pl.get_bind_group_layout(0);
                let entries = if tex {
                    vec![
                        wgpu::BindGroupEntry { binding: 0, resource: uniform.as_entire_binding() },
                        wgpu::BindGroupEntry { binding: 1, resource: wgpu::BindingResource::TextureView(&ta) },
                        wgpu::BindGroupEntry { binding: 2, resource: wgpu::BindingResource::TextureView(&tb) },
                        wgpu::BindGroupEntry { binding: 3, resource: out.buffer().as_entire_binding() },
                    ]
                } else {
                    vec![
                        wgpu::BindGroupEntry { binding: 0, resource: uniform.as_entire_binding() },
                        wgpu::BindGroupEntry { binding: 1, resource: a.buffer().as_entire_binding() },
                        wgpu::BindGroupEntry { binding: 2, resource: b.buffer().as_entire_binding() },
                        wgpu::BindGroupEntry { binding: 3, resource: out.buffer().as_entire_binding() },
                    ]
                };
                let bg = gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
                    label: None,
                    layout: &layout,
                    entries: &entries,
                });
                let r = Raw { pipeline: pl, bg, wgs: ((n / 64) * (n / 64)) as u32 };
                let g = gpu.clone();
                runs.push((v.clone(), Box::new(move || run_raw(&g, &r))));
            }
            other => panic!("unknown variant {other}"),
        }
    }
    // Warm up (JIT) and check each against a few reference entries.
    for (name, f) in &runs {
        gpu.write(&out, &vec![0.0f32; m * nc]).unwrap();
        f();
        let o: Vec<f32> = gpu.download(&out).unwrap();
        let mut err = 0.0f64;
        for &(i, j) in &[(0usize, 0usize), (m - 1, nc - 1), (m / 3, nc / 2 + 1), (17, nc - 5)] {
            let want: f64 = (0..kd).map(|k| ah[i * kd + k] as f64 * bh[k * nc + j] as f64).sum();
            err = err.max((o[i * nc + j] as f64 - want).abs());
        }
        eprintln!("{name}: max err at probes {err:.2e}");
    }
    let mut best: Vec<(f64, f64)> = vec![(f64::MAX, f64::MAX); runs.len()];
    let mut all: Vec<Vec<(f64, f64)>> = vec![vec![]; runs.len()];
    for round in 0..rounds {
        let mut line = format!("round {round}:");
        for (i, (name, f)) in runs.iter().enumerate() {
            let (c0, t0) = (cpu_s(), Instant::now());
            f();
            let (wall, cpu) = (t0.elapsed().as_secs_f64(), cpu_s() - c0);
            best[i].0 = best[i].0.min(wall);
            best[i].1 = best[i].1.min(cpu);
            all[i].push((wall, cpu));
            line += &format!("  {name} {:.1} GF/s (cpu {:.3}s)", flops / wall * 1e-9, cpu);
        }
        println!("{line}");
    }
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        (v[(v.len() - 1) / 2] + v[v.len() / 2]) / 2.0
    };
    for (i, (name, _)) in runs.iter().enumerate() {
        let (wall, cpu) = (median(all[i].iter().map(|x| x.0).collect()), median(all[i].iter().map(|x| x.1).collect()));
        println!(
            "{name}: best wall {:.1} GFLOP/s, cpu-time {:.1} GFLOP/s per 2 cores; median wall {:.1}, cpu-time {:.1}",
            flops / best[i].0 * 1e-9,
            flops / (best[i].1 / 2.0) * 1e-9,
            flops / wall * 1e-9,
            flops / (cpu / 2.0) * 1e-9
        );
    }
}
