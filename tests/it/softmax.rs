//! softmax.wgsl against reference::softmax: contiguous rows of every length class (one invocation,
//! a subgroup, several subgroups, a whole workgroup, streamed from memory), strided columns
//! (the depth net's channel softmax), channel ranges with the rest untouched, views, large inputs,
//! with and without subgroups; bad arguments are errors.
use crate::common;

use bevdilation::ops::softmax::{softmax, softmax_range};
use bevdilation::reference::{softmax as reference, Rng, Tol};
use bevdilation::{DType, Gpu};
use common::{assert_close, gpu, gpu_without_subgroups};

/// exp on the device is within a few ulp of the f64 reference (Vulkan allows 3 + 2|x| ulp); the f32
/// sum of the exponentials dominates: up to 5000 terms summed in sequence by one invocation in the
/// columns path (5.6e-6 relative measured on lavapipe; rows reduce in a tree, < 1e-6). 1e-5 relative,
/// with a tiny absolute floor for outputs that underflow towards 0.
const TOL: Tol = Tol { abs: 1e-9, rel: 1e-5 };

fn rows_case(gpu: &Gpu, rows: usize, len: usize, seed: u64) {
    let mut rng = Rng::new(seed);
    let x = rng.vec(rows * len, -12.0, 12.0);
    let xt = gpu.upload(&x, &[rows, len]).unwrap();
    let out = gpu.zeros(&[rows, len], DType::F32).unwrap();
    let k = softmax(gpu, &xt, 1, &out).unwrap();
    gpu.run(&[&k]).unwrap();
    let want = reference::softmax(&x, [rows, len, 1], 0..len);
    assert_close(gpu, &out, &want, TOL, &format!("{} rows of {len}", rows));
}

#[test]
fn rows_of_every_length() {
    // With subgroups of 8 and 32 values per invocation in registers: up to 16, one invocation per
    // row (DCNv3's 9); 17..256, a team of 8 (one subgroup); 300, 16; 1000, 32; 5000, the whole
    // workgroup of 256; 9000, streamed from memory. Without subgroups the same teams reduce in
    // workgroup memory. Each length is a pipeline compiled on first use: the portable variant gets
    // a subset.
    for (i, len) in [1usize, 5, 9, 16, 17, 100, 256, 300, 1000, 5000, 9000].into_iter().enumerate() {
        // Row counts that leave the last workgroup partly empty.
        let rows = if len >= 1000 { 3 } else { 67 };
        rows_case(gpu(), rows, len, 100 + i as u64);
        if [9, 100, 300, 5000, 9000].contains(&len) {
            rows_case(gpu_without_subgroups(), rows, len, 200 + i as u64);
        }
    }
}

#[test]
fn dcn_mask_softmax_over_nine_points() {
    // [H*W, G*9] channels-last, softmax over each group's 9 points: rows of 9.
    let (hw, g) = (23 * 17, 4);
    rows_case(gpu(), hw * g, 9, 7);
}

#[test]
fn depth_channels_range_of_a_map() {
    let gpu = gpu();
    let mut rng = Rng::new(3);
    // [C = D + context, H, W] with D = 37 of C = 45; H*W = 7*19 is not a multiple of the workgroup.
    let (c, d, h, w) = (45, 37, 7, 19);
    let x = rng.vec(c * h * w, -12.0, 12.0);
    let xt = gpu.upload(&x, &[c, h, w]).unwrap();
    let want = reference::softmax(&x, [1, c, h * w], 0..d);
    // Compact output.
    let compact = gpu.zeros(&[d, h, w], DType::F32).unwrap();
    gpu.run(&[&softmax_range(gpu, &xt, 0, 0..d, &compact).unwrap()]).unwrap();
    assert_close(gpu, &compact, &want, TOL, "compact depth softmax");
    // Full-size output: channels outside the range keep what was there.
    let init = rng.vec(c * h * w, 5.0, 6.0);
    let full = gpu.upload(&init, &[c, h, w]).unwrap();
    gpu.run(&[&softmax_range(gpu, &xt, 0, 0..d, &full).unwrap()]).unwrap();
    let mut want_full = init.clone();
    want_full[..d * h * w].copy_from_slice(&want);
    assert_close(gpu, &full, &want_full, TOL, "full-size depth softmax");
    // A range that starts inside the axis, on a batch of two maps: [2, C, H*W], channels 3..40.
    let x2 = rng.vec(2 * c * h * w, -12.0, 12.0);
    let x2t = gpu.upload(&x2, &[2, c, h * w]).unwrap();
    let full2 = gpu.upload(&vec![-1.0f32; x2.len()], &[2, c, h * w]).unwrap();
    gpu.run(&[&softmax_range(gpu, &x2t, 1, 3..40, &full2).unwrap()]).unwrap();
    let part = reference::softmax(&x2, [2, c, h * w], 3..40);
    let mut want2 = vec![-1.0f32; x2.len()];
    for o in 0..2 {
        let n = 37 * h * w;
        want2[(o * c + 3) * h * w..][..n].copy_from_slice(&part[o * n..][..n]);
    }
    assert_close(gpu, &full2, &want2, TOL, "range 3..40 of [2,45,133]");
}

#[test]
fn contiguous_range_and_views() {
    let gpu = gpu();
    let mut rng = Rng::new(4);
    // Rows of 30 in a 50-element buffer window; softmax over columns 4..24 of each row, into a
    // window of another buffer (compact [rows, 20]).
    let (rows, a) = (11, 30);
    let buf = rng.vec(rows * a + 20, -12.0, 12.0);
    let bt = gpu.upload(&buf, &[buf.len()]).unwrap();
    let x = bt.view(7, &[rows, a]).unwrap();
    let ob = gpu.zeros(&[rows * 20 + 9], DType::F32).unwrap();
    let out = ob.view(9, &[rows, 20]).unwrap();
    gpu.run(&[&softmax_range(gpu, &x, 1, 4..24, &out).unwrap()]).unwrap();
    let want = reference::softmax(&buf[7..7 + rows * a], [rows, a, 1], 4..24);
    let mut want_all = vec![0.0; 9];
    want_all.extend(want);
    assert_close(gpu, &ob, &want_all, TOL, "windows");
}

#[test]
fn large_inputs_are_stable() {
    // Without the true maximum subtracted, exp overflows: this also checks the team maximum (the
    // result does not otherwise depend on the constant subtracted).
    for gpu in [gpu(), gpu_without_subgroups()] {
        large_inputs_case(gpu);
    }
}

fn large_inputs_case(gpu: &Gpu) {
    let mut rng = Rng::new(5);
    for (len, inner) in [(9, 1), (300, 1), (5000, 1), (9000, 1), (50, 13)] {
        let x: Vec<f32> = rng.vec(4 * len * inner, -1.0, 1.0).iter().map(|v| v * 500.0 + 1000.0).collect();
        let xt = gpu.upload(&x, &[4, len, inner]).unwrap();
        let out = gpu.zeros(&[4, len, inner], DType::F32).unwrap();
        gpu.run(&[&softmax(gpu, &xt, 1, &out).unwrap()]).unwrap();
        let want = reference::softmax(&x, [4, len, inner], 0..len);
        assert_close(gpu, &out, &want, TOL, &format!("x ~ 1000 +- 500, len {len} inner {inner}"));
        // One spike 300 above the rest of its line, at a random place.
        let mut x = rng.vec(4 * len * inner, -5.0, 5.0);
        for line in 0..4 * inner {
            let k = rng.below(len as u64) as usize;
            x[(line / inner * len + k) * inner + line % inner] += 300.0;
        }
        let xt = gpu.upload(&x, &[4, len, inner]).unwrap();
        gpu.run(&[&softmax(gpu, &xt, 1, &out).unwrap()]).unwrap();
        let want = reference::softmax(&x, [4, len, inner], 0..len);
        assert_close(gpu, &out, &want, TOL, &format!("spikes, len {len} inner {inner}"));
    }
}

#[test]
fn one_element() {
    let gpu = gpu();
    let xt = gpu.upload(&[3.5f32], &[1]).unwrap();
    let out = gpu.zeros(&[1], DType::F32).unwrap();
    gpu.run(&[&softmax(gpu, &xt, 0, &out).unwrap()]).unwrap();
    assert_close(gpu, &out, &[1.0], Tol { abs: 0.0, rel: 0.0 }, "one element");
}

#[test]
fn bad_arguments_are_errors() {
    let gpu = gpu();
    let x = gpu.zeros(&[4, 10], DType::F32).unwrap();
    let out = gpu.zeros(&[4, 10], DType::F32).unwrap();
    assert!(softmax(gpu, &x, 2, &out).is_err(), "axis out of range");
    assert!(softmax_range(gpu, &x, 1, 3..3, &out).is_err(), "empty range");
    assert!(softmax_range(gpu, &x, 1, 5..11, &out).is_err(), "range past the axis");
    let odd = gpu.zeros(&[4, 7], DType::F32).unwrap();
    assert!(softmax_range(gpu, &x, 1, 0..5, &odd).is_err(), "output neither full nor compact");
    assert!(softmax(gpu, &x, 1, &x).is_err(), "aliasing");
    let empty = gpu.zeros(&[0, 10], DType::F32).unwrap();
    let err = softmax(gpu, &empty, 1, &empty).unwrap_err().to_string();
    assert!(err.contains("empty"), "{err}");
    let ints = gpu.zeros(&[4, 10], DType::U32).unwrap();
    assert!(softmax(gpu, &ints, 1, &out).is_err(), "u32 input");
}
