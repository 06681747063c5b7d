//! permute.wgsl against reference::permute: gather and scatter by random permutations (forward and
//! reversed), their round trip, reversal, the inverse permutation, counts below capacity, N = 0 and 1,
//! sizes that are not a multiple of the workgroup, widths that are not a multiple of 4, i32/u32 data,
//! views, and bad input. Permutations move values without arithmetic: every comparison is exact.
use crate::common;

use bevdilation::ops::permute::{gather, invert, reverse, scatter};
use bevdilation::reference::{permute as reference, Rng};
use bevdilation::{DType, Gpu, Tensor};
use common::gpu;

fn download(gpu: &Gpu, t: &Tensor) -> Vec<f32> {
    gpu.download(t).unwrap()
}

/// Bitwise equality (so that -0.0 and NaN payloads count too).
fn assert_bits(got: &[f32], want: &[f32], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert_eq!(g.to_bits(), w.to_bits(), "{what}: element {i} is {g}, want {w}");
    }
}

/// Random features with a few special values mixed in.
fn features(rng: &mut Rng, n: usize) -> Vec<f32> {
    let mut x = rng.vec(n, -10.0, 10.0);
    for (i, v) in [-0.0, f32::NAN, f32::INFINITY, f32::MIN_POSITIVE / 2.0].into_iter().enumerate() {
        if i < n {
            x[i * 7 % n] = v;
        }
    }
    x
}

#[test]
fn gather_scatter_reverse_match_reference() {
    let gpu = gpu();
    let mut rng = Rng::new(1);
    for (n, c) in [(1usize, 1usize), (1, 7), (3, 192), (255, 1), (257, 3), (1000, 5), (300, 192), (100, 258)] {
        let x = features(&mut rng, n * c);
        let perm = reference::random_permutation(&mut rng, n);
        let (xt, pt) = (gpu.upload(&x, &[n, c]).unwrap(), gpu.upload(&perm, &[n]).unwrap());
        for rev in [false, true] {
            let out = gpu.zeros(&[n, c], DType::F32).unwrap();
            gpu.run(&[&gather(gpu, &xt, &pt, n, rev, &out).unwrap()]).unwrap();
            let mut want = vec![0.0; n * c];
            reference::gather(&x, &perm, n, c, rev, &mut want);
            assert_bits(&download(gpu, &out), &want, &format!("gather n={n} c={c} reverse={rev}"));

            let out = gpu.zeros(&[n, c], DType::F32).unwrap();
            gpu.run(&[&scatter(gpu, &xt, &pt, n, rev, &out).unwrap()]).unwrap();
            let mut want = vec![0.0; n * c];
            reference::scatter(&x, &perm, n, c, rev, &mut want);
            assert_bits(&download(gpu, &out), &want, &format!("scatter n={n} c={c} reverse={rev}"));
        }
        let out = gpu.zeros(&[n, c], DType::F32).unwrap();
        gpu.run(&[&reverse(gpu, &xt, n, &out).unwrap()]).unwrap();
        let mut want = vec![0.0; n * c];
        reference::reverse(&x, n, c, &mut want);
        assert_bits(&download(gpu, &out), &want, &format!("reverse n={n} c={c}"));
        // Independently of the reference: row i of the reversal is row n-1-i.
        assert_bits(&want[..c], &x[(n - 1) * c..], "reverse row 0");
    }
}

#[test]
fn round_trips_are_exact() {
    // scatter(gather(x)) == x, also for the reversed order (the backward Mamba branch); gather by the
    // inverse equals scatter; reverse twice is the identity; gather reversed == reverse after gather.
    let gpu = gpu();
    let mut rng = Rng::new(2);
    let (n, c) = (1234, 19);
    let x = features(&mut rng, n * c);
    let perm = reference::random_permutation(&mut rng, n);
    let (xt, pt) = (gpu.upload(&x, &[n, c]).unwrap(), gpu.upload(&perm, &[n]).unwrap());
    let z = || gpu.zeros(&[n, c], DType::F32).unwrap();
    for rev in [false, true] {
        let (mid, back) = (z(), z());
        let g = gather(gpu, &xt, &pt, n, rev, &mid).unwrap();
        let s = scatter(gpu, &mid, &pt, n, rev, &back).unwrap();
        gpu.run(&[&g, &s]).unwrap();
        assert_bits(&download(gpu, &back), &x, &format!("scatter(gather(x)), reverse={rev}"));
    }
    let inv = gpu.zeros(&[n], DType::U32).unwrap();
    let (a, b) = (z(), z());
    let kinv = invert(gpu, &pt, n, &inv).unwrap();
    let ga = gather(gpu, &xt, &inv, n, false, &a).unwrap();
    let sb = scatter(gpu, &xt, &pt, n, false, &b).unwrap();
    gpu.run(&[&kinv, &ga, &sb]).unwrap();
    assert_bits(&download(gpu, &a), &download(gpu, &b), "gather by inverse == scatter");
    let (r1, r2) = (z(), z());
    gpu.run(&[&reverse(gpu, &xt, n, &r1).unwrap(), &reverse(gpu, &r1, n, &r2).unwrap()]).unwrap();
    assert_bits(&download(gpu, &r2), &x, "reverse twice");
    let (g, gr, rg) = (z(), z(), z());
    let k1 = gather(gpu, &xt, &pt, n, false, &g).unwrap();
    let k2 = reverse(gpu, &g, n, &rg).unwrap();
    let k3 = gather(gpu, &xt, &pt, n, true, &gr).unwrap();
    gpu.run(&[&k1, &k2, &k3]).unwrap();
    assert_bits(&download(gpu, &gr), &download(gpu, &rg), "gather reversed == reverse(gather)");
}

#[test]
fn inverse_permutation() {
    let gpu = gpu();
    let mut rng = Rng::new(3);
    for n in [1usize, 2, 255, 256, 257, 5000] {
        let perm = reference::random_permutation(&mut rng, n);
        let pt = gpu.upload(&perm, &[n]).unwrap();
        let inv = gpu.zeros(&[n], DType::U32).unwrap();
        gpu.run(&[&invert(gpu, &pt, n, &inv).unwrap()]).unwrap();
        let got: Vec<u32> = gpu.download(&inv).unwrap();
        let mut want = vec![0; n];
        reference::invert(&perm, n, &mut want);
        assert_eq!(got, want, "n = {n}");
        for i in 0..n {
            assert_eq!(got[perm[i] as usize] as usize, i, "n = {n}: inv[perm[{i}]]");
        }
    }
}

#[test]
fn counts_below_capacity_and_views() {
    // Tensors at capacity 400, count 333: rows from 333 on stay as they were, and a permutation of
    // 0..333 only reads rows below 333.
    let gpu = gpu();
    let mut rng = Rng::new(4);
    let (cap, n, c) = (400, 333, 6);
    let x = features(&mut rng, cap * c);
    let mut perm = reference::random_permutation(&mut rng, n);
    perm.extend((n as u32..cap as u32).rev());
    let (xt, pt) = (gpu.upload(&x, &[cap, c]).unwrap(), gpu.upload(&perm, &[cap]).unwrap());
    let init = vec![5.5f32; cap * c];
    for (name, rev) in [("gather", false), ("gather", true), ("scatter", false), ("scatter", true), ("reverse", false)]
    {
        let out = gpu.upload(&init, &[cap, c]).unwrap();
        let k = match name {
            "gather" => gather(gpu, &xt, &pt, n, rev, &out),
            "scatter" => scatter(gpu, &xt, &pt, n, rev, &out),
            _ => reverse(gpu, &xt, n, &out),
        };
        gpu.run(&[&k.unwrap()]).unwrap();
        let mut want = init.clone();
        match name {
            "gather" => reference::gather(&x, &perm, n, c, rev, &mut want),
            "scatter" => reference::scatter(&x, &perm, n, c, rev, &mut want),
            _ => reference::reverse(&x, n, c, &mut want),
        }
        assert_bits(&download(gpu, &out), &want, &format!("{name} reverse={rev} count {n} of {cap}"));
        assert!(want[n * c..].iter().all(|&v| v == 5.5));
    }
    let inv = gpu.upload(&vec![77u32; cap], &[cap]).unwrap();
    gpu.run(&[&invert(gpu, &pt, n, &inv).unwrap()]).unwrap();
    let mut want = vec![77u32; cap];
    reference::invert(&perm, n, &mut want);
    assert_eq!(gpu.download::<u32>(&inv).unwrap(), want);

    // N = 0: kernels that do nothing.
    let out = gpu.upload(&init, &[cap, c]).unwrap();
    let ks = [
        gather(gpu, &xt, &pt, 0, false, &out).unwrap(),
        scatter(gpu, &xt, &pt, 0, true, &out).unwrap(),
        reverse(gpu, &xt, 0, &out).unwrap(),
        invert(gpu, &pt, 0, &inv).unwrap(),
    ];
    gpu.run(&ks.iter().collect::<Vec<_>>()).unwrap();
    assert_bits(&download(gpu, &out), &init, "count 0");
    let (e, ep) = (gpu.zeros(&[0, c], DType::F32).unwrap(), gpu.zeros(&[0], DType::U32).unwrap());
    let e2 = gpu.zeros(&[0, c], DType::F32).unwrap();
    gpu.run(&[&gather(gpu, &e, &ep, 0, false, &e2).unwrap()]).unwrap();

    // Windows: rows 2..12 of x, perm from element 4, written to rows 1..11 of a [15, c] output.
    let m = 10;
    let p = reference::random_permutation(&mut rng, m);
    let mut pbig = vec![99u32; 4];
    pbig.extend(&p);
    let pbt = gpu.upload(&pbig, &[pbig.len()]).unwrap();
    let out = gpu.upload(&vec![1.0f32; 15 * c], &[15, c]).unwrap();
    let (src, pv, ov) = (xt.view(2 * c, &[m, c]).unwrap(), pbt.view(4, &[m]).unwrap(), out.view(c, &[m, c]).unwrap());
    gpu.run(&[&gather(gpu, &src, &pv, m, true, &ov).unwrap()]).unwrap();
    let mut want = vec![1.0f32; 15 * c];
    reference::gather(&x[2 * c..12 * c], &p, m, c, true, &mut want[c..11 * c]);
    assert_bits(&download(gpu, &out), &want, "views");
}

#[test]
fn vec4_and_scalar_paths() {
    // Rows of a multiple of 4 words at 4-word offsets move as vec4s; any other window falls back to words.
    let gpu = gpu();
    let mut rng = Rng::new(6);
    let (rows, m) = (40, 29);
    for (c, src_off, out_off, vec4) in
        [(8, 16, 8, true), (4, 4, 0, true), (8, 2, 8, false), (8, 16, 3, false), (12, 0, 0, true)]
    {
        let x = features(&mut rng, rows * c);
        let p = reference::random_permutation(&mut rng, m);
        let (xt, pt) = (gpu.upload(&x, &[rows * c]).unwrap(), gpu.upload(&p, &[m]).unwrap());
        let src = xt.view(src_off, &[m, c]).unwrap();
        for (name, rev) in [("gather", false), ("gather", true), ("scatter", true), ("reverse", false)] {
            let out = gpu.upload(&vec![3.0f32; rows * c], &[rows * c]).unwrap();
            let ov = out.view(out_off, &[m, c]).unwrap();
            let k = match name {
                "gather" => gather(gpu, &src, &pt, m, rev, &ov),
                "scatter" => scatter(gpu, &src, &pt, m, rev, &ov),
                _ => reverse(gpu, &src, m, &ov),
            }
            .unwrap();
            assert_eq!(k.label.ends_with(".vec4"), vec4, "{}", k.label);
            gpu.run(&[&k]).unwrap();
            let mut want = vec![3.0f32; rows * c];
            let (xs, ws) = (&x[src_off..src_off + m * c], &mut want[out_off..out_off + m * c]);
            match name {
                "gather" => reference::gather(xs, &p, m, c, rev, ws),
                "scatter" => reference::scatter(xs, &p, m, c, rev, ws),
                _ => reference::reverse(xs, m, c, ws),
            }
            assert_bits(&download(gpu, &out), &want, &format!("{} c={c} src_off={src_off} out_off={out_off}", k.label));
        }
    }
}

#[test]
fn integer_rows_and_out_of_range_entries() {
    // The model also reorders [N, 4] int32 coordinates; entries >= count give zero rows (gather) or are
    // dropped (scatter, invert).
    let gpu = gpu();
    let mut rng = Rng::new(5);
    let n = 50;
    let coords: Vec<i32> = (0..4 * n).map(|_| rng.below(2000) as i32 - 1000).collect();
    let mut perm = reference::random_permutation(&mut rng, n);
    perm[3] = n as u32;
    perm[10] = u32::MAX;
    let (ct, pt) = (gpu.upload(&coords, &[n, 4]).unwrap(), gpu.upload(&perm, &[n]).unwrap());
    let out = gpu.upload(&vec![-1i32; 4 * n], &[n, 4]).unwrap();
    gpu.run(&[&gather(gpu, &ct, &pt, n, false, &out).unwrap()]).unwrap();
    let mut want = vec![-1i32; 4 * n];
    reference::gather(&coords, &perm, n, 4, false, &mut want);
    assert_eq!(gpu.download::<i32>(&out).unwrap(), want);
    assert_eq!(&want[12..16], &[0; 4]);
    let out = gpu.upload(&vec![-1i32; 4 * n], &[n, 4]).unwrap();
    gpu.run(&[&scatter(gpu, &ct, &pt, n, true, &out).unwrap()]).unwrap();
    let mut want = vec![-1i32; 4 * n];
    reference::scatter(&coords, &perm, n, 4, true, &mut want);
    assert_eq!(gpu.download::<i32>(&out).unwrap(), want);
    let inv = gpu.upload(&vec![7u32; n], &[n]).unwrap();
    gpu.run(&[&invert(gpu, &pt, n, &inv).unwrap()]).unwrap();
    let mut want = vec![7u32; n];
    reference::invert(&perm, n, &mut want);
    assert_eq!(gpu.download::<u32>(&inv).unwrap(), want);
    // u32 rows of width 1 (e.g. keys) given as [N].
    let keys: Vec<u32> = (0..n as u32).map(|i| i * 3 + 1).collect();
    let kt = gpu.upload(&keys, &[n]).unwrap();
    let out = gpu.zeros(&[n], DType::U32).unwrap();
    gpu.run(&[&reverse(gpu, &kt, n, &out).unwrap()]).unwrap();
    assert_eq!(gpu.download::<u32>(&out).unwrap(), keys.iter().rev().copied().collect::<Vec<_>>());
}

#[test]
fn grid_beyond_65535_workgroups() {
    // 65536 * 256 + 3 one-word rows need 65537 workgroups: the grid splits over y.
    let gpu = gpu();
    let n = 65536 * 256 + 3;
    let x: Vec<u32> = (0..n as u32).map(|i| i.wrapping_mul(2654435761)).collect();
    let xt = gpu.upload(&x, &[n]).unwrap();
    let out = gpu.zeros(&[n], DType::U32).unwrap();
    let k = reverse(gpu, &xt, n, &out).unwrap();
    assert!(matches!(k.grid(), bevdilation::gpu::Grid::Direct([_, y, _]) if *y > 1), "{:?}", k.grid());
    gpu.run(&[&k]).unwrap();
    let got: Vec<u32> = gpu.download(&out).unwrap();
    assert!(got.iter().zip(x.iter().rev()).all(|(a, b)| a == b), "reversed rows");
}

#[test]
fn bad_input_is_an_error() {
    let gpu = gpu();
    let x = gpu.zeros(&[10, 3], DType::F32).unwrap();
    let out = gpu.zeros(&[10, 3], DType::F32).unwrap();
    let perm = gpu.zeros(&[10], DType::U32).unwrap();
    assert!(gather(gpu, &x, &perm, 11, false, &out).is_err(), "count above capacity");
    assert!(gather(gpu, &x, &gpu.zeros(&[9], DType::U32).unwrap(), 10, false, &out).is_err(), "short perm");
    assert!(gather(gpu, &x, &gpu.zeros(&[10], DType::I32).unwrap(), 10, false, &out).is_err(), "i32 perm");
    assert!(gather(gpu, &x, &perm, 10, false, &gpu.zeros(&[10, 4], DType::F32).unwrap()).is_err(), "widths");
    assert!(gather(gpu, &x, &perm, 10, false, &gpu.zeros(&[10, 3], DType::I32).unwrap()).is_err(), "dtypes");
    assert!(gather(gpu, &x, &perm, 10, false, &gpu.zeros(&[10, 3], DType::F16).unwrap()).is_err(), "f16");
    assert!(gather(gpu, &x, &perm, 10, false, &gpu.zeros(&[10, 0], DType::F32).unwrap()).is_err(), "C = 0");
    assert!(gather(gpu, &x, &perm, 10, false, &gpu.zeros(&[2, 5, 3], DType::F32).unwrap()).is_err(), "3-D");
    let err = scatter(gpu, &x, &perm, 10, false, &x).unwrap_err().to_string();
    assert!(err.contains("share a buffer"), "{err}");
    assert!(scatter(gpu, &x, &perm, 10, false, &x.view(0, &[10, 3]).unwrap()).is_err(), "views of one buffer");
    assert!(reverse(gpu, &x, 11, &out).is_err(), "reverse count");
    assert!(invert(gpu, &perm, 10, &perm).is_err(), "invert in place");
    assert!(invert(gpu, &perm, 10, &gpu.zeros(&[5], DType::U32).unwrap()).is_err(), "short inv");
    assert!(invert(gpu, &perm, 10, &gpu.zeros(&[10], DType::F32).unwrap()).is_err(), "f32 inv");
}
