//! Scratch probe (not a test): conv2d at the model's shapes, the previous generic implicit-GEMM kernel ("old", raw
//! pipeline of conv2d.wgsl on the subgroup core with the im2col weight) against the current launcher
//! ("new"), and the row3 kernel as a raw pipeline ("row3-64"), alternating in one process; wall and process CPU
//! time (user + sys from /proc/self/stat) per op.
//! `cargo bench --bench conv_probe -- ROUNDS`
use std::time::Instant;

use bevdilation::ops::conv2d::{Conv2d, Conv2dDesc, Params, ROW3_SHADER, SHADERS};
use bevdilation::ops::matmul::Epilogue;
use bevdilation::reference::Rng;
use bevdilation::{DType, Gpu};

fn cpu_s() -> f64 {
    let s = std::fs::read_to_string("/proc/self/stat").unwrap();
    let rest = &s[s.rfind(')').unwrap() + 2..];
    let f: Vec<&str> = rest.split(' ').collect();
    (f[11].parse::<f64>().unwrap() + f[12].parse::<f64>().unwrap()) / 100.0
}

/// A named measurement: (label, FLOPs per op, run one op and wait).
type Run = (String, f64, Box<dyn Fn()>);

fn main() {
    let rounds: usize = std::env::args().filter(|a| a != "--bench").nth(1).map(|s| s.parse().unwrap()).unwrap_or(3);
    let gpu: &'static Gpu = Box::leak(Box::new(Gpu::new().unwrap()));
    let shapes = [(256usize, 256usize, 3usize, 180usize, 180usize), (64, 64, 3, 112, 200), (256, 1024, 1, 112, 200)];
    let mut runs: Vec<Run> = vec![];
    for (cin, cout, k, h, w) in shapes {
        let mut rng = Rng::new(cin as u64);
        let d = Conv2dDesc::square(cin, cout, k, 1, k / 2);
        let xh = rng.vec(cin * h * w, -1.0, 1.0);
        let x = gpu.upload(&xh, &[cin, h, w]).unwrap();
        let out = gpu.zeros(&[cout, h, w], DType::F32).unwrap();
        let wt = rng.vec(cout * cin * k * k, -1.0, 1.0);
        let flops = 2.0 * (cin * cout * k * k * h * w) as f64;
        // old: im2col weight [cout, kp], k = tap * cin + ci
        let kp = (k * k * cin).next_multiple_of(4);
        let mut t = vec![0.0f32; cout * kp];
        for co in 0..cout {
            for ci in 0..cin {
                for tap in 0..k * k {
                    t[co * kp + tap * cin + ci] = wt[(co * cin + ci) * k * k + tap];
                }
            }
        }
        let wtt = gpu.upload(&t, &[cout, kp]).unwrap();
        let consts =
            [("A_VEC4", 1.0), ("WT_ROW3", 0.0), ("ACT", 0.0), ("HAS_BIAS", 0.0), ("RES", 0.0), ("HAS_POST", 0.0)];
        let pl = gpu.pipeline(&SHADERS.subgroup, "main", &consts).unwrap();
        let u = |v: usize| v as u32;
        let p = Params {
            cin: u(cin),
            h: u(h),
            w: u(w),
            cout: u(cout),
            ho: u(h),
            wo: u(w),
            kh: u(k),
            kw: u(k),
            sh: 1,
            sw: 1,
            ph: u(k / 2),
            pw: u(k / 2),
            dh: 1,
            dw: 1,
            groups: 1,
            x_off: 0,
            out_off: 0,
            res_off: 0,
        };
        let dummy = gpu.zeros(&[4], DType::F32).unwrap();
        let tiles = cout.div_ceil(64) * (h * w).div_ceil(64);
        let old = gpu
            .kernel("old", pl, &p, &[&wtt, &x, &out, &dummy, &dummy, &dummy, &dummy], gpu.grid(tiles as u64).unwrap())
            .unwrap();
        let conv = Conv2d::new(gpu, d, &wt, None).unwrap();
        let new = conv.kernel(gpu, &x, &out, &Epilogue::default()).unwrap();
        let name = format!("{cin}-{cout}-k{k}-{h}x{w}");
        // Check both against each other on a few outputs.
        let mut res = vec![];
        for kern in [&old, &new] {
            gpu.run(&[kern]).unwrap();
            gpu.sync().unwrap();
            res.push(gpu.download::<f32>(&out).unwrap());
        }
        let diff = res[0].iter().zip(&res[1]).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        eprintln!("{name}: new vs old max diff {diff:.2e} ({})", new.label);
        let (gp, go) = (gpu, gpu);
        if k == 3 {
            // The 64-channel row3 tile (new picks the 128-channel one where cout % 128 == 0).
            let cgp = cin.next_multiple_of(8);
            let mut t = vec![0.0f32; cout * k * cgp * 4];
            for co in 0..cout {
                for ci in 0..cin {
                    for ky in 0..k {
                        for kx in 0..3 {
                            t[((co * k + ky) * cgp + ci) * 4 + kx] = wt[((co * cin + ci) * k + ky) * 3 + kx];
                        }
                    }
                }
            }
            let w3 = gpu.upload(&t, &[t.len()]).unwrap();
            let consts = [("ACT", 0.0), ("HAS_BIAS", 0.0), ("RES", 0.0), ("HAS_POST", 0.0)];
            let pl = gpu.pipeline(&ROW3_SHADER, "main", &consts).unwrap();
            let grid = gpu.grid((cout.div_ceil(64) * (h * w).div_ceil(64)) as u64).unwrap();
            let r64 = gpu.kernel("row3-64", pl, &p, &[&w3, &x, &out, &dummy, &dummy, &dummy, &dummy], grid).unwrap();
            gpu.run(&[&r64]).unwrap();
            let o: Vec<f32> = gpu.download(&out).unwrap();
            let diff = o.iter().zip(&res[1]).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
            eprintln!("{name}: row3-64 vs new max diff {diff:.2e}");
            let run = move || {
                gpu.run(&[&r64]).unwrap();
                gpu.sync().unwrap();
            };
            runs.push((format!("row3-64 {name}"), flops, Box::new(run)));
        }
        runs.push((
            format!("old {name}"),
            flops,
            Box::new(move || {
                go.run(&[&old]).unwrap();
                go.sync().unwrap();
            }),
        ));
        runs.push((
            format!("new {name}"),
            flops,
            Box::new(move || {
                gp.run(&[&new]).unwrap();
                gp.sync().unwrap();
            }),
        ));
    }
    let mut best = vec![(f64::MAX, f64::MAX); runs.len()];
    for round in 0..rounds {
        for (i, (name, flops, f)) in runs.iter().enumerate() {
            let (c0, t0) = (cpu_s(), Instant::now());
            f();
            let (wall, cpu) = (t0.elapsed().as_secs_f64(), cpu_s() - c0);
            best[i].0 = best[i].0.min(wall);
            best[i].1 = best[i].1.min(cpu);
            println!("round {round} {name}: {:.2} GFLOP/s wall, cpu {:.2}s", flops / wall * 1e-9, cpu);
        }
    }
    for (i, (name, flops, _)) in runs.iter().enumerate() {
        println!(
            "best {name}: wall {:.2} GFLOP/s, cpu-time {:.2} GFLOP/s per 2 cores",
            flops / best[i].0 * 1e-9,
            flops / (best[i].1 / 2.0) * 1e-9
        );
    }
}
