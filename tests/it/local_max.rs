//! local_max.wgsl against reference::local_max: random maps of few levels (plateaus everywhere),
//! hand-checked plateaus, border cells and skipped classes, maps too small for an interior, grids past
//! one workgroup row, windows, bad input, and the golden case.
use crate::common;
use crate::golden;

use bevdilation::ops::local_max::{local_max, TOL};
use bevdilation::reference::{local_max as reference, Rng, Tol};
use bevdilation::DType;
use common::{assert_close, gpu};

fn check(heat: &[f32], shape: [usize; 3], skip: &[usize]) -> Vec<f32> {
    let gpu = gpu();
    let ht = gpu.upload(heat, &shape).unwrap();
    let out = gpu.upload(&vec![f32::NAN; heat.len()], &shape).unwrap();
    gpu.run(&[&local_max(gpu, &ht, skip, &out).unwrap()]).unwrap();
    let want = reference::local_max(heat, shape[0], shape[1], shape[2], skip);
    assert_close(gpu, &out, &want, TOL, &format!("{shape:?} skip {skip:?}"));
    want
}

#[test]
fn random_maps_with_plateaus() {
    let mut rng = Rng::new(1);
    for (shape, skip, levels) in [
        ([3, 7, 9], vec![1], 4),
        ([10, 33, 41], vec![8, 9], 6),
        ([2, 180, 181], vec![], 1000),
        ([40, 5, 3], vec![0, 39, 17], 3),
    ] {
        let n = shape.iter().product();
        let heat: Vec<f32> = (0..n).map(|_| rng.below(levels) as f32 / levels as f32).collect();
        let want = check(&heat, shape, &skip);
        assert!(want.iter().any(|&v| v > 0.0));
    }
    // Neighbours an ulp or two apart: only exact equality keeps a cell.
    let heat: Vec<f32> = (0..4 * 20 * 30).map(|_| f32::from_bits(0.5f32.to_bits() + rng.below(3) as u32)).collect();
    let want = check(&heat, [4, 20, 30], &[]);
    let kept = want.iter().filter(|&&v| v > 0.0).count();
    assert!(kept > 0 && kept < heat.len() / 2, "{kept}");
}

#[test]
fn hand_checked_plateau_border_and_skip() {
    // Two classes of 4x5; class 1 skipped.
    #[rustfmt::skip]
    let c0 = [
        0.1, 0.1, 0.1, 0.1, 0.95,
        0.1, 0.5, 0.5, 0.3, 0.1,
        0.1, 0.5, 0.2, 0.1, 0.1,
        0.1, 0.1, 0.1, 0.1, 0.6f32,
    ];
    #[rustfmt::skip]
    let c1 = [
        0.1, 0.1, 0.1, 0.1, 0.95,
        0.1, 0.5, 0.5, 0.3, 0.1,
        0.1, 0.5, 0.2, 0.1, 0.1,
        0.1, 0.1, 0.1, 0.1, 0.6f32,
    ];
    let heat: Vec<f32> = c0.iter().chain(&c1).copied().collect();
    let want = check(&heat, [2, 4, 5], &[1]);
    // Class 0: the three equal 0.5 maxima all survive; (1,3) = 0.3 is beaten by its 0.5 neighbour;
    // border cells (the 0.95 and 0.6 corners) are 0 however large, and suppress their interior neighbours.
    #[rustfmt::skip]
    let m0 = [
        0.0, 0.0, 0.0, 0.0, 0.0,
        0.0, 0.5, 0.5, 0.0, 0.0,
        0.0, 0.5, 0.0, 0.0, 0.0,
        0.0, 0.0, 0.0, 0.0, 0.0f32,
    ];
    assert_eq!(&want[..20], &m0);
    assert_eq!(&want[20..], &c1, "skipped class unchanged");
}

#[test]
fn maps_without_an_interior() {
    let mut rng = Rng::new(2);
    for shape in [[1, 1, 1], [3, 2, 7], [2, 9, 2], [1, 1, 300]] {
        let heat = rng.vec(shape.iter().product(), 0.0, 1.0);
        let want = check(&heat, shape, &[]);
        assert!(want.iter().all(|&v| v == 0.0), "{shape:?}: every cell is on the border");
        check(&heat, shape, &[0]);
    }
}

#[test]
fn windows_of_larger_buffers() {
    let gpu = gpu();
    let mut rng = Rng::new(3);
    let heat = rng.vec(3 * 11 * 13 + 5, 0.0, 1.0);
    let ht = gpu.upload(&heat, &[heat.len()]).unwrap();
    let ot = gpu.upload(&vec![2.0f32; 3 * 11 * 13 + 8], &[3 * 11 * 13 + 8]).unwrap();
    let k = local_max(gpu, &ht.view(5, &[3, 11, 13]).unwrap(), &[2], &ot.view(4, &[3, 11, 13]).unwrap()).unwrap();
    gpu.run(&[&k]).unwrap();
    let mut want = vec![2.0f32; 3 * 11 * 13 + 8];
    want[4..4 + 429].copy_from_slice(&reference::local_max(&heat[5..], 3, 11, 13, &[2]));
    assert_close(gpu, &ot, &want, TOL, "windows");
}

#[test]
fn bad_input_is_an_error() {
    let gpu = gpu();
    let h = gpu.zeros(&[10, 8, 8], DType::F32).unwrap();
    let out = gpu.zeros(&[10, 8, 8], DType::F32).unwrap();
    assert!(local_max(gpu, &h, &[8, 9], &out).is_ok());
    assert!(local_max(gpu, &h, &[10], &out).is_err(), "skip class out of range");
    assert!(local_max(gpu, &h, &[], &gpu.zeros(&[10, 8, 9], DType::F32).unwrap()).is_err(), "shape mismatch");
    let flat = gpu.zeros(&[640], DType::F32).unwrap();
    assert!(local_max(gpu, &flat, &[], &flat).is_err(), "not [classes, Y, X]");
    let empty = gpu.zeros(&[0, 8, 8], DType::F32).unwrap();
    assert!(local_max(gpu, &empty, &[], &empty).is_err(), "empty");
    let many = gpu.zeros(&[257, 1, 1], DType::F32).unwrap();
    assert!(local_max(gpu, &many, &[], &many).is_err(), "too many classes");
    let ints = gpu.zeros(&[10, 8, 8], DType::U32).unwrap();
    assert!(local_max(gpu, &ints, &[], &out).is_err(), "u32");
}

#[test]
fn golden_tiny_case() {
    let g = golden::Golden::open();
    let gpu = gpu();
    let (logits, shape) = g.f32("expected/head.dense_heatmap");
    let (want, _) = g.f32("expected/head.heatmap_nms_flat");
    let heat: Vec<f32> = logits.iter().map(|&x| (1.0 / (1.0 + (-(x as f64)).exp())) as f32).collect();
    let ht = gpu.upload(&heat, &shape).unwrap();
    let out = gpu.zeros(&shape, DType::F32).unwrap();
    // tiny config: nms_skip_classes [8, 9].
    gpu.run(&[&local_max(gpu, &ht, &[8, 9], &out).unwrap()]).unwrap();
    // Our sigmoid may differ from torch's by an ulp; the suppression pattern is exact.
    assert_close(gpu, &out, &want, Tol { abs: 1e-7, rel: 1e-6 }, "golden head.heatmap_nms_flat");
    let got: Vec<f32> = gpu.download(&out).unwrap();
    assert!(got.iter().zip(&want).all(|(a, b)| (*a == 0.0) == (*b == 0.0)), "same cells suppressed");
}
