//! selective_scan (both variants: subgroup broadcast and workgroup staging) against
//! reference::selective_scan, the sequential recurrence in f64: lengths around the chunk length and
//! up to 100000 steps, the model's width, decays near 1 and near 0, with and without gate, bias and
//! softplus, every state size, several chunk lengths, strided views of the Mamba projections,
//! lengths below the capacity (host-set and read from a GPU counter), and bad inputs.
use crate::common;

use bevdilation::ops::selective_scan::{ScanConfig, ScanInputs, SelectiveScan, DEFAULT_CHUNK};
use bevdilation::ops::seq::{MatView, SeqLen};
use bevdilation::reference::selective_scan::{selective_scan, ScanProblem};
use bevdilation::reference::{Rng, Tol};
use bevdilation::{DType, Gpu, Tensor};
use common::{assert_close, gpu, gpu_without_subgroups};

/// The tolerance for a scan whose reference output is `want`.
///
/// rel: the f32 state carries relative rounding from at most T steps inside its chunk (each step's
/// decay exp2 is within about 1 ulp, 6e-8, and those errors compound) plus one rounding per chunk in
/// the carry pass (applied as expm1, so a decay just below 1 costs only that rounding): (T + L/T)·6e-8,
/// at most ~5.6e-5 for T = 128 and L = 1e5 if every rounding went the same way; measured ≤ 1e-5.
/// abs: y = C·h + D·x adds N + 1 = 17 terms that may cancel, so its error scales with the terms rather
/// than with y: ~N·6e-8 of the largest term, and the terms are of the order of max|y|, hence 1e-6·max|y|.
fn tol(want: &[f32]) -> Tol {
    let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    Tol { abs: 1e-6 * scale.max(1e-30), rel: 5e-5 }
}

/// Both variants where the device has subgroups, else the portable one.
const VARIANTS: [bool; 2] = [true, false];

fn cfg(subgroups: bool) -> ScanConfig {
    ScanConfig { subgroups, ..ScanConfig::default() }
}

struct Uploaded {
    x: Tensor,
    delta: Tensor,
    a: Tensor,
    b: Tensor,
    c: Tensor,
    d_skip: Tensor,
    z: Option<Tensor>,
    bias: Option<Tensor>,
    softplus: bool,
}

fn upload(gpu: &Gpu, pr: &ScanProblem) -> Uploaded {
    let (l, d, n) = (pr.l, pr.d, pr.n);
    let up = |v: &[f32], s: &[usize]| gpu.upload(v, s).unwrap();
    Uploaded {
        x: up(&pr.x, &[l, d]),
        delta: up(&pr.delta, &[l, d]),
        a: up(&pr.a, &[d, n]),
        b: up(&pr.b, &[l, n]),
        c: up(&pr.c, &[l, n]),
        d_skip: up(&pr.d_skip, &[d]),
        z: pr.z.as_ref().map(|z| up(z, &[l, d])),
        bias: pr.delta_bias.as_ref().map(|v| up(v, &[d])),
        softplus: pr.delta_softplus,
    }
}

impl Uploaded {
    fn inputs(&self) -> ScanInputs<'_> {
        ScanInputs {
            x: MatView::of(&self.x).unwrap(),
            delta: MatView::of(&self.delta).unwrap(),
            a: &self.a,
            b: MatView::of(&self.b).unwrap(),
            c: MatView::of(&self.c).unwrap(),
            d_skip: &self.d_skip,
            z: self.z.as_ref().map(|z| MatView::of(z).unwrap()),
            delta_bias: self.bias.as_ref(),
            delta_softplus: self.softplus,
        }
    }
}

/// Runs the scan of `pr` with `config` and checks it against the reference.
fn check(gpu: &Gpu, pr: &ScanProblem, config: ScanConfig, what: &str) {
    let t = upload(gpu, pr);
    let y = gpu.zeros(&[pr.l, pr.d], DType::F32).unwrap();
    let scan = SelectiveScan::new(gpu, &t.inputs(), MatView::of(&y).unwrap(), SeqLen::Fixed(pr.l), config).unwrap();
    gpu.run(&scan.kernels()).unwrap();
    let want = selective_scan(pr);
    let sg = if scan.uses_subgroups() { "subgroup" } else { "workgroup" };
    assert_close(gpu, &y, &want, tol(&want), &format!("{what} ({sg}, T={})", scan.chunk()));
}

#[test]
fn lengths_around_the_chunk_length() {
    let gpu = gpu();
    let mut rng = Rng::new(1);
    let t = DEFAULT_CHUNK;
    for l in [1, 2, t - 1, t, t + 1, 2 * t + 1, 10007] {
        let pr = ScanProblem::random(&mut rng, l, 8, 16);
        for sg in VARIANTS {
            check(gpu, &pr, cfg(sg), &format!("L={l} D=8 N=16"));
        }
    }
}

#[test]
fn hundred_thousand_steps() {
    let gpu = gpu();
    let pr = ScanProblem::random(&mut Rng::new(2), 100_000, 8, 4);
    for sg in VARIANTS {
        check(gpu, &pr, cfg(sg), "L=100000 D=8 N=4");
    }
}

#[test]
fn model_width() {
    // d_inner = 384, d_state = 16 as in the nuScenes model; 700 steps = 6 chunks, the last partial.
    let gpu = gpu();
    let pr = ScanProblem::random(&mut Rng::new(3), 700, 384, 16);
    for sg in VARIANTS {
        check(gpu, &pr, cfg(sg), "L=700 D=384 N=16");
    }
}

#[test]
fn long_decays_keep_the_state_nearly_one() {
    // Steps of ~1e-5 and |A| in [0.1, 2]: each step's decay is 1 - 1e-6..2e-5 (within a few ulp of 1
    // in f32), yet over 1e5 steps the state decays by e^-0.1..e^-2, so ignoring or mis-rounding the
    // decay is visible. All-positive inputs make the state a long sum that keeps growing.
    let gpu = gpu();
    let mut rng = Rng::new(4);
    let (l, d, n) = (100_000, 8, 4);
    let mut pr = ScanProblem::random(&mut rng, l, d, n);
    pr.delta = rng.vec(l * d, 0.5e-5, 1.5e-5);
    pr.delta_bias = None;
    pr.delta_softplus = false;
    pr.a = (0..d * n).map(|_| -rng.uniform(0.1, 2.0)).collect();
    pr.x = rng.vec(l * d, 0.5, 1.0);
    pr.b = rng.vec(l * n, 0.5, 1.0);
    pr.c = rng.vec(l * n, 0.5, 1.0);
    pr.d_skip = vec![0.0; d];
    pr.z = None;
    // The test is sensitive: without any decay the last output would be at least 4% larger.
    let want = selective_scan(&pr);
    let mut undecayed = pr.clone();
    undecayed.a = vec![0.0; d * n];
    let flat = selective_scan(&undecayed);
    let last = (l - 1) * d;
    assert!((0..d).all(|i| flat[last + i] > 1.04 * want[last + i]), "decay too weak to matter");
    for sg in VARIANTS {
        check(gpu, &pr, cfg(sg), "tiny deltas, decay near 1");
    }
}

#[test]
fn huge_deltas_zero_the_state() {
    // softplus(10..60) = 10..60: every decay exp(-5..-960) is 0 or denormal in f32, h_t = dt*B*x.
    let gpu = gpu();
    let mut rng = Rng::new(5);
    let mut pr = ScanProblem::random(&mut rng, 3000, 8, 16);
    pr.delta = rng.vec(3000 * 8, 10.0, 60.0);
    for sg in VARIANTS {
        check(gpu, &pr, cfg(sg), "huge deltas");
    }
    // Steps log-uniform over 1e-6..50 mix both extremes within every chunk.
    pr.delta = (0..3000 * 8).map(|_| 10f32.powf(rng.uniform(-6.0, 1.7))).collect();
    pr.delta_bias = None;
    pr.delta_softplus = false;
    for sg in VARIANTS {
        check(gpu, &pr, cfg(sg), "log-uniform deltas");
    }
}

#[test]
fn gate_bias_and_softplus_options() {
    // D = 70 (not a multiple of the 64-thread workgroup), N = 5 (not a multiple of 4).
    let gpu = gpu();
    let mut rng = Rng::new(6);
    let base = ScanProblem::random(&mut rng, 300, 70, 5);
    for gate in [false, true] {
        for bias in [false, true] {
            for softplus in [false, true] {
                let mut pr = base.clone();
                if !gate {
                    pr.z = None;
                }
                if !bias {
                    pr.delta_bias = None;
                }
                pr.delta_softplus = softplus;
                if !softplus {
                    // Deltas must be positive without the softplus (and with a bias in [-1, 1)).
                    pr.delta = rng.vec(300 * 70, 1.0, 3.0);
                }
                check(gpu, &pr, cfg(true), &format!("gate {gate} bias {bias} softplus {softplus}"));
            }
        }
    }
}

#[test]
fn every_state_size() {
    let gpu = gpu();
    let mut rng = Rng::new(7);
    for n in [1, 3, 4, 8, 13, 16] {
        let pr = ScanProblem::random(&mut rng, 200, 20, n);
        for sg in VARIANTS {
            check(gpu, &pr, cfg(sg), &format!("N={n}"));
        }
    }
}

#[test]
fn chunk_and_stage_lengths() {
    let gpu = gpu();
    let pr = ScanProblem::random(&mut Rng::new(8), 1500, 16, 8);
    for chunk in [1, 7, 32, 100, 1024, 2000] {
        check(gpu, &pr, ScanConfig { chunk, ..cfg(true) }, "chunk");
        // The workgroup variant with a stage that does not divide the chunk.
        check(gpu, &pr, ScanConfig { chunk, stage: 5, subgroups: false }, "chunk, stage 5");
    }
}

#[test]
fn device_without_subgroups() {
    let gpu = gpu_without_subgroups();
    let pr = ScanProblem::random(&mut Rng::new(9), 1000, 96, 16);
    check(gpu, &pr, ScanConfig::default(), "no SUBGROUP feature");
}

#[test]
fn strided_views_of_the_mamba_projections() {
    // As in a Mamba block: x and z are the halves of in_proj's [L, 2D], dt, B, C the column ranges
    // [0, R), [R, R+N), [R+N, R+2N) of x_proj's [L, R + 2N] (R = 3: B and C start off a vec4 boundary),
    // y lands in columns 2..2+D of a wider [L, D + 5] buffer whose other columns must stay untouched.
    let gpu = gpu();
    let mut rng = Rng::new(10);
    let (l, d, n, r) = (333, 20, 16, 3);
    let pr = ScanProblem::random(&mut rng, l, d, n);
    let (mut xz, mut xdbl) = (vec![0.0f32; l * 2 * d], vec![0.0f32; l * (r + 2 * n)]);
    for t in 0..l {
        for c in 0..d {
            xz[t * 2 * d + c] = pr.x[t * d + c];
            xz[t * 2 * d + d + c] = pr.z.as_ref().unwrap()[t * d + c];
        }
        for j in 0..n {
            xdbl[t * (r + 2 * n) + r + j] = pr.b[t * n + j];
            xdbl[t * (r + 2 * n) + r + n + j] = pr.c[t * n + j];
        }
        for j in 0..r {
            xdbl[t * (r + 2 * n) + j] = 99.0; // never read
        }
    }
    let xz_t = gpu.upload(&xz, &[l, 2 * d]).unwrap();
    let xdbl_t = gpu.upload(&xdbl, &[l, r + 2 * n]).unwrap();
    // delta inside a bigger buffer too: a window starting at element 7.
    let mut dbuf = vec![5.0f32; 7 + l * d + 3];
    dbuf[7..7 + l * d].copy_from_slice(&pr.delta);
    let dbuf_t = gpu.upload(&dbuf, &[dbuf.len()]).unwrap();
    let delta_t = dbuf_t.view(7, &[l, d]).unwrap();
    let a = gpu.upload(&pr.a, &[d, n]).unwrap();
    let dsk = gpu.upload(&pr.d_skip, &[d]).unwrap();
    let bias = gpu.upload(pr.delta_bias.as_ref().unwrap(), &[d]).unwrap();
    let width = d + 5;
    let y = gpu.upload(&vec![-7.0f32; l * width], &[l, width]).unwrap();
    let inputs = ScanInputs {
        x: MatView::columns(&xz_t, 0, d).unwrap(),
        delta: MatView::of(&delta_t).unwrap(),
        a: &a,
        b: MatView::columns(&xdbl_t, r, n).unwrap(),
        c: MatView::columns(&xdbl_t, r + n, n).unwrap(),
        d_skip: &dsk,
        z: Some(MatView::columns(&xz_t, d, d).unwrap()),
        delta_bias: Some(&bias),
        delta_softplus: true,
    };
    let ys = selective_scan(&pr);
    let mut want = vec![-7.0f32; l * width];
    for t in 0..l {
        want[t * width + 2..t * width + 2 + d].copy_from_slice(&ys[t * d..(t + 1) * d]);
    }
    for sg in VARIANTS {
        gpu.write(&y, &vec![-7.0f32; l * width]).unwrap();
        let scan =
            SelectiveScan::new(gpu, &inputs, MatView::columns(&y, 2, d).unwrap(), SeqLen::Fixed(l), cfg(sg)).unwrap();
        gpu.run(&scan.kernels()).unwrap();
        assert_close(gpu, &y, &want, tol(&ys), &format!("strided views (subgroups {sg})"));
    }
}

#[test]
fn lengths_below_capacity() {
    // Prepared once for 1000 steps, run for 300, 1000 and 0 steps (host-set), then for lengths read
    // from a u32 tensor on the GPU (one above the capacity, clamped). Rows past L keep their old values.
    let gpu = gpu();
    let cap = 1000;
    let pr = ScanProblem::random(&mut Rng::new(11), cap, 24, 16);
    let full = selective_scan(&pr);
    let t = upload(gpu, &pr);
    let y = gpu.zeros(&[cap, 24], DType::F32).unwrap();
    let sentinel = vec![-3.0f32; cap * 24];
    let expect = |l: usize| {
        // The scan is causal: the first l rows of the full output are the output of the first l steps.
        let mut w = sentinel.clone();
        w[..l * 24].copy_from_slice(&full[..l * 24]);
        w
    };
    let scan = SelectiveScan::new(gpu, &t.inputs(), MatView::of(&y).unwrap(), SeqLen::Fixed(cap), cfg(true)).unwrap();
    assert_eq!(scan.capacity(), cap);
    for l in [300, cap, 0, 129] {
        gpu.write(&y, &sentinel).unwrap();
        scan.set_len(gpu, l).unwrap();
        gpu.run(&scan.kernels()).unwrap();
        assert_close(gpu, &y, &expect(l), tol(&full), &format!("host length {l}"));
    }
    assert!(scan.set_len(gpu, cap + 1).is_err(), "length above the capacity");

    let counter = gpu.upload(&[0u32, 457], &[2]).unwrap();
    let counter_view = counter.view(1, &[1]).unwrap();
    let scan =
        SelectiveScan::new(gpu, &t.inputs(), MatView::of(&y).unwrap(), SeqLen::Device(&counter_view), cfg(false))
            .unwrap();
    assert!(scan.set_len(gpu, 10).is_err(), "the length belongs to the GPU counter");
    for (l, used) in [(457u32, 457usize), (5000, cap)] {
        gpu.write(&y, &sentinel).unwrap();
        gpu.write(&counter_view, &[l]).unwrap();
        gpu.run(&scan.kernels()).unwrap();
        assert_close(gpu, &y, &expect(used), tol(&full), &format!("device length {l}"));
    }
}

#[test]
fn bad_inputs_are_errors() {
    let gpu = gpu();
    let pr = ScanProblem::random(&mut Rng::new(12), 50, 8, 4);
    let t = upload(gpu, &pr);
    let y = gpu.zeros(&[50, 8], DType::F32).unwrap();
    let yv = MatView::of(&y).unwrap();
    let new = |inputs: &ScanInputs, y: MatView, len: SeqLen, c: ScanConfig| SelectiveScan::new(gpu, inputs, y, len, c);
    let ok = t.inputs();
    assert!(new(&ok, yv, SeqLen::Fixed(50), ScanConfig::default()).is_ok());

    let err = |inputs: ScanInputs, what: &str| {
        let e = new(&inputs, yv, SeqLen::Fixed(50), ScanConfig::default()).expect_err(what).to_string();
        assert!(e.contains("selective_scan"), "{what}: {e}");
    };
    let a17 = gpu.zeros(&[8, 17], DType::F32).unwrap();
    let b17 = gpu.zeros(&[50, 17], DType::F32).unwrap();
    err(ScanInputs { a: &a17, b: MatView::of(&b17).unwrap(), c: MatView::of(&b17).unwrap(), ..ok }, "N = 17");
    let a_bad = gpu.zeros(&[7, 4], DType::F32).unwrap();
    err(ScanInputs { a: &a_bad, ..ok }, "A rows != D");
    let b5 = gpu.zeros(&[50, 5], DType::F32).unwrap();
    err(ScanInputs { b: MatView::of(&b5).unwrap(), ..ok }, "B has 5 columns for N = 4");
    let short = gpu.zeros(&[49, 8], DType::F32).unwrap();
    err(ScanInputs { delta: MatView::of(&short).unwrap(), ..ok }, "delta has fewer rows than x");
    let d7 = gpu.zeros(&[7], DType::F32).unwrap();
    err(ScanInputs { d_skip: &d7, ..ok }, "D of 7");
    err(ScanInputs { delta_bias: Some(&d7), ..ok }, "bias of 7");
    let ints = gpu.zeros(&[50, 8], DType::U32).unwrap();
    err(ScanInputs { z: Some(MatView::of(&ints).unwrap()), ..ok }, "u32 gate");
    // A hand-made view that runs past its tensor.
    let over = MatView { tensor: &t.x, rows: 50, cols: 8, col: 1, stride: 8 };
    err(ScanInputs { x: over, ..ok }, "view past the end");

    let e = new(&ok, MatView::of(&t.x).unwrap(), SeqLen::Fixed(50), ScanConfig::default()).unwrap_err().to_string();
    assert!(e.contains("share"), "y aliases x: {e}");
    assert!(new(&ok, yv, SeqLen::Fixed(51), ScanConfig::default()).is_err(), "length above the capacity");
    let f = gpu.zeros(&[1], DType::F32).unwrap();
    assert!(new(&ok, yv, SeqLen::Device(&f), ScanConfig::default()).is_err(), "f32 length tensor");
    assert!(new(&ok, yv, SeqLen::Fixed(50), ScanConfig { chunk: 0, ..ScanConfig::default() }).is_err(), "chunk 0");
    let empty = gpu.zeros(&[0, 8], DType::F32).unwrap();
    let e = new(&ScanInputs { x: MatView::of(&empty).unwrap(), ..ok }, yv, SeqLen::Fixed(0), ScanConfig::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("empty"), "{e}");
    // Capacity 40000 in chunks of 1 is 40000 chunks: over the bound that keeps lavapipe's loops whole.
    let big = gpu.zeros(&[40000, 8], DType::F32).unwrap();
    let bigv = MatView::of(&big).unwrap();
    let bign = gpu.zeros(&[40000, 4], DType::F32).unwrap();
    let bign_v = MatView::of(&bign).unwrap();
    let y_big = gpu.zeros(&[40000, 8], DType::F32).unwrap();
    let inputs = ScanInputs { x: bigv, delta: bigv, b: bign_v, c: bign_v, z: None, ..ok };
    let cfg1 = ScanConfig { chunk: 1, ..ScanConfig::default() };
    let e = new(&inputs, MatView::of(&y_big).unwrap(), SeqLen::Fixed(1), cfg1).unwrap_err().to_string();
    assert!(e.contains("chunks"), "{e}");
}
