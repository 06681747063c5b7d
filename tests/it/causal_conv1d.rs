//! causal_conv1d against reference::causal_conv1d (direct f64 sum): the model's k = 4 with SiLU,
//! other kernel widths, sequences shorter than the kernel and of one step, widths that are not a
//! multiple of the workgroup, a strided input (the x half of in_proj's output) and output window,
//! lengths below the capacity, and bad inputs.
use crate::common;

use bevdilation::ops::causal_conv1d::CausalConv1d;
use bevdilation::ops::elementwise::Act;
use bevdilation::ops::seq::{MatView, SeqLen};
use bevdilation::reference::{causal_conv1d as reference, Rng, Tol};
use bevdilation::DType;
use common::{assert_close, gpu};

/// Inputs of order 1 (|x| <= 2, |w|, |bias| <= 0.5): the f32 sum of k + 1 <= 9 terms errs by at most
/// ~9 ulp of their magnitude sum (<= 9.5, so ~5e-6 worst case, ~1e-6 typical), and the SiLU's exp by a
/// few ulp relative.
const TOL: Tol = Tol { abs: 2e-6, rel: 2e-6 };

fn case(l: usize, d: usize, k: usize, act: Act, seed: u64) {
    let gpu = gpu();
    let mut rng = Rng::new(seed);
    let x = rng.vec(l * d, -2.0, 2.0);
    let w = rng.vec(d * k, -0.5, 0.5);
    let b = rng.vec(d, -0.5, 0.5);
    let xt = gpu.upload(&x, &[l, d]).unwrap();
    let wt = gpu.upload(&w, &[d, 1, k]).unwrap();
    let bt = gpu.upload(&b, &[d]).unwrap();
    let out = gpu.zeros(&[l, d], DType::F32).unwrap();
    let conv =
        CausalConv1d::new(gpu, MatView::of(&xt).unwrap(), &wt, &bt, MatView::of(&out).unwrap(), SeqLen::Fixed(l), act)
            .unwrap();
    gpu.run(&[conv.kernel()]).unwrap();
    let want = reference::causal_conv1d(&x, &w, &b, l, d, k, act);
    assert_close(gpu, &out, &want, TOL, &format!("L={l} D={d} k={k} {act:?}"));
}

#[test]
fn mamba_conv_k4_silu() {
    // 1000 steps = 62.5 blocks of 16 steps per thread; D = 384 (the model) and 70 (a partial workgroup).
    case(1000, 384, 4, Act::Silu, 1);
    case(1000, 70, 4, Act::Silu, 2);
}

#[test]
fn short_sequences() {
    // L = 1 and L < k: only the last taps see data; L = 17 crosses a 16-step block edge.
    for l in [1, 2, 3, 4, 5, 17] {
        case(l, 9, 4, Act::Silu, 10 + l as u64);
    }
}

#[test]
fn other_widths_and_no_activation() {
    for k in [1, 2, 3, 8] {
        case(100, 5, k, Act::Silu, 20 + k as u64);
    }
    case(100, 33, 4, Act::None, 30);
    case(1, 1, 4, Act::None, 31);
}

#[test]
fn strided_input_and_output_window() {
    // x = columns [0, D) of in_proj's [L, 2D] output (z in the other half is never read); the output
    // goes to columns 1..1+D of a [L, D + 3] buffer whose other columns keep their values.
    let gpu = gpu();
    let mut rng = Rng::new(40);
    let (l, d, k) = (77, 12, 4);
    let xz = rng.vec(l * 2 * d, -2.0, 2.0);
    let x: Vec<f32> = (0..l * d).map(|i| xz[(i / d) * 2 * d + i % d]).collect();
    let w = rng.vec(d * k, -0.5, 0.5);
    let b = rng.vec(d, -0.5, 0.5);
    let xzt = gpu.upload(&xz, &[l, 2 * d]).unwrap();
    let wt = gpu.upload(&w, &[d, k]).unwrap();
    let bt = gpu.upload(&b, &[d]).unwrap();
    let width = d + 3;
    let out = gpu.upload(&vec![9.0f32; l * width], &[l, width]).unwrap();
    let conv = CausalConv1d::new(
        gpu,
        MatView::columns(&xzt, 0, d).unwrap(),
        &wt,
        &bt,
        MatView::columns(&out, 1, d).unwrap(),
        SeqLen::Fixed(l),
        Act::Silu,
    )
    .unwrap();
    gpu.run(&[conv.kernel()]).unwrap();
    let ys = reference::causal_conv1d(&x, &w, &b, l, d, k, Act::Silu);
    let mut want = vec![9.0f32; l * width];
    for t in 0..l {
        want[t * width + 1..t * width + 1 + d].copy_from_slice(&ys[t * d..(t + 1) * d]);
    }
    assert_close(gpu, &out, &want, TOL, "strided");
}

#[test]
fn lengths_below_capacity() {
    let gpu = gpu();
    let mut rng = Rng::new(50);
    let (cap, d, k) = (200, 16, 4);
    let x = rng.vec(cap * d, -2.0, 2.0);
    let w = rng.vec(d * k, -0.5, 0.5);
    let b = rng.vec(d, -0.5, 0.5);
    let full = reference::causal_conv1d(&x, &w, &b, cap, d, k, Act::Silu);
    let xt = gpu.upload(&x, &[cap, d]).unwrap();
    let wt = gpu.upload(&w, &[d, 1, k]).unwrap();
    let bt = gpu.upload(&b, &[d]).unwrap();
    let out = gpu.zeros(&[cap, d], DType::F32).unwrap();
    let sentinel = vec![-1.0f32; cap * d];
    let expect = |l: usize| {
        let mut e = sentinel.clone();
        e[..l * d].copy_from_slice(&full[..l * d]);
        e
    };
    let (xv, ov) = (MatView::of(&xt).unwrap(), MatView::of(&out).unwrap());
    let conv = CausalConv1d::new(gpu, xv, &wt, &bt, ov, SeqLen::Fixed(cap), Act::Silu).unwrap();
    assert_eq!(conv.capacity(), cap);
    for l in [3, 57, cap, 0] {
        gpu.write(&out, &sentinel).unwrap();
        conv.set_len(gpu, l).unwrap();
        gpu.run(&[conv.kernel()]).unwrap();
        assert_close(gpu, &out, &expect(l), TOL, &format!("host length {l}"));
    }
    assert!(conv.set_len(gpu, cap + 1).is_err());
    let counter = gpu.upload(&[101u32], &[1]).unwrap();
    let conv = CausalConv1d::new(gpu, xv, &wt, &bt, ov, SeqLen::Device(&counter), Act::Silu).unwrap();
    assert!(conv.set_len(gpu, 5).is_err(), "the length belongs to the GPU counter");
    for (l, used) in [(101u32, 101usize), (1000, cap)] {
        gpu.write(&out, &sentinel).unwrap();
        gpu.write(&counter, &[l]).unwrap();
        gpu.run(&[conv.kernel()]).unwrap();
        assert_close(gpu, &out, &expect(used), TOL, &format!("device length {l}"));
    }
}

#[test]
fn bad_inputs_are_errors() {
    let gpu = gpu();
    let x = gpu.zeros(&[10, 6], DType::F32).unwrap();
    let out = gpu.zeros(&[10, 6], DType::F32).unwrap();
    let w = gpu.zeros(&[6, 1, 4], DType::F32).unwrap();
    let b = gpu.zeros(&[6], DType::F32).unwrap();
    let (xv, ov) = (MatView::of(&x).unwrap(), MatView::of(&out).unwrap());
    let new = |x: MatView, w, b, o: MatView, len| CausalConv1d::new(gpu, x, w, b, o, len, Act::Silu);
    assert!(new(xv, &w, &b, ov, SeqLen::Fixed(10)).is_ok());
    let w9 = gpu.zeros(&[6, 1, 9], DType::F32).unwrap();
    assert!(new(xv, &w9, &b, ov, SeqLen::Fixed(10)).is_err(), "k = 9");
    let w5 = gpu.zeros(&[5, 1, 4], DType::F32).unwrap();
    assert!(new(xv, &w5, &b, ov, SeqLen::Fixed(10)).is_err(), "weight for 5 channels");
    let w2 = gpu.zeros(&[6, 2, 4], DType::F32).unwrap();
    assert!(new(xv, &w2, &b, ov, SeqLen::Fixed(10)).is_err(), "not depthwise");
    let b5 = gpu.zeros(&[5], DType::F32).unwrap();
    assert!(new(xv, &w, &b5, ov, SeqLen::Fixed(10)).is_err(), "bias of 5");
    let o7 = gpu.zeros(&[10, 7], DType::F32).unwrap();
    assert!(new(xv, &w, &b, MatView::of(&o7).unwrap(), SeqLen::Fixed(10)).is_err(), "out width 7");
    let e = new(xv, &w, &b, xv, SeqLen::Fixed(10)).unwrap_err().to_string();
    assert!(e.contains("share"), "{e}");
    assert!(new(xv, &w, &b, ov, SeqLen::Fixed(11)).is_err(), "length above the capacity");
    let empty = gpu.zeros(&[0, 6], DType::F32).unwrap();
    let e = new(MatView::of(&empty).unwrap(), &w, &b, ov, SeqLen::Fixed(0)).unwrap_err().to_string();
    assert!(e.contains("empty"), "{e}");
    let ints = gpu.zeros(&[10, 6], DType::U32).unwrap();
    assert!(new(MatView::of(&ints).unwrap(), &w, &b, ov, SeqLen::Fixed(10)).is_err(), "u32 input");
}
