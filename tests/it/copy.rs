//! copy.wgsl against reference::copy: writing into channel ranges, concatenation along every axis,
//! plain copies, u32/i32 tensors, fills, sizes not a multiple of the workgroup, views; bad arguments
//! are errors; transposes of tile-ragged shapes, views, both directions. Copies move bits: the comparison is exact.
use crate::common;

use bevdilation::ops::copy::{concat, copy, copy_into, fill, transpose};
use bevdilation::reference::{copy as reference, Rng, Tol};
use bevdilation::{DType, Kernel};
use common::{assert_close, gpu};

const EXACT: Tol = Tol { abs: 0.0, rel: 0.0 };

#[test]
fn into_a_channel_range_leaves_the_rest() {
    let gpu = gpu();
    let mut rng = Rng::new(1);
    let (c, ct, h, w) = (5, 12, 7, 9);
    let src = rng.vec(c * h * w, -1.0, 1.0);
    let init = rng.vec(ct * h * w, 5.0, 6.0);
    let st = gpu.upload(&src, &[c, h, w]).unwrap();
    let dt = gpu.upload(&init, &[ct, h, w]).unwrap();
    gpu.run(&[&copy_into(gpu, &st, &dt, 0, 4).unwrap()]).unwrap();
    let mut want = init.clone();
    reference::copy_into(&src, &[c, h, w], &mut want, &[ct, h, w], 0, 4);
    assert_close(gpu, &dt, &want, EXACT, "channels 4..9 of 12");
}

#[test]
fn concat_along_every_axis() {
    let gpu = gpu();
    let mut rng = Rng::new(2);
    let base = [3usize, 4, 5];
    for axis in 0..3 {
        let sizes = [2usize, 1, 3];
        let mut shapes = Vec::new();
        let mut srcs = Vec::new();
        for &s in &sizes {
            let mut sh = base.to_vec();
            sh[axis] = s;
            let v = rng.vec(sh.iter().product(), -1.0, 1.0);
            srcs.push(gpu.upload(&v, &sh).unwrap());
            shapes.push((sh, v));
        }
        let mut dshape = base.to_vec();
        dshape[axis] = sizes.iter().sum();
        let dt = gpu.zeros(&dshape, DType::F32).unwrap();
        let refs: Vec<_> = srcs.iter().collect();
        let ks = concat(gpu, &refs, &dt, axis).unwrap();
        gpu.run(&ks.iter().collect::<Vec<&Kernel>>()).unwrap();
        let mut want = vec![0.0; dt.numel()];
        let mut at = 0;
        for (sh, v) in &shapes {
            reference::copy_into(v, sh, &mut want, &dshape, axis, at);
            at += sh[axis];
        }
        assert_close(gpu, &dt, &want, EXACT, &format!("concat along axis {axis}"));
    }
}

#[test]
fn plain_copy_words_and_views() {
    let gpu = gpu();
    for n in [1usize, 255, 257, 1000] {
        let v: Vec<u32> = (0..n as u32).map(|i| i.wrapping_mul(2654435761)).collect();
        let st = gpu.upload(&v, &[n]).unwrap();
        let dt = gpu.zeros(&[n + 3], DType::U32).unwrap();
        gpu.run(&[&copy(gpu, &st, &dt.view(3, &[n]).unwrap()).unwrap()]).unwrap();
        let got: Vec<u32> = gpu.download(&dt).unwrap();
        assert_eq!(&got[..3], &[0, 0, 0]);
        assert_eq!(&got[3..], &v[..], "u32 copy of {n}");
    }
    // i32 into a range of a window, NaN bit patterns preserved for f32.
    let v = [-1i32, 7, i32::MIN, 3];
    let st = gpu.upload(&v, &[2, 2]).unwrap();
    let dt = gpu.zeros(&[12], DType::I32).unwrap();
    gpu.run(&[&copy_into(gpu, &st, &dt.view(2, &[2, 5]).unwrap(), 1, 3).unwrap()]).unwrap();
    let got: Vec<i32> = gpu.download(&dt).unwrap();
    assert_eq!(got, [0, 0, 0, 0, 0, -1, 7, 0, 0, 0, i32::MIN, 3]);
    let nan = f32::from_bits(0x7fc0_1234);
    let ft = gpu.upload(&[nan, 1.0], &[2]).unwrap();
    let fo = gpu.zeros(&[2], DType::F32).unwrap();
    gpu.run(&[&copy(gpu, &ft, &fo).unwrap()]).unwrap();
    assert_eq!(gpu.download::<f32>(&fo).unwrap()[0].to_bits(), 0x7fc0_1234);
}

#[test]
fn fills() {
    let gpu = gpu();
    let t = gpu.upload(&[1.0f32; 300], &[300]).unwrap();
    gpu.run(&[&fill(gpu, &t.view(10, &[257]).unwrap(), -2.5f32).unwrap()]).unwrap();
    let mut want = vec![1.0f32; 300];
    want[10..267].fill(-2.5);
    assert_close(gpu, &t, &want, EXACT, "f32 fill of a window");
    let u = gpu.zeros(&[5], DType::U32).unwrap();
    gpu.run(&[&fill(gpu, &u, 0xdead_beefu32).unwrap()]).unwrap();
    assert_eq!(gpu.download::<u32>(&u).unwrap(), [0xdead_beef; 5]);
}

#[test]
fn bad_arguments_are_errors() {
    let gpu = gpu();
    let a = gpu.zeros(&[3, 4], DType::F32).unwrap();
    let d = gpu.zeros(&[5, 4], DType::F32).unwrap();
    assert!(copy_into(gpu, &a, &d, 0, 2).is_ok());
    assert!(copy_into(gpu, &a, &d, 0, 3).is_err(), "past the end of the axis");
    assert!(copy_into(gpu, &a, &d, 1, 0).is_err(), "other dims differ");
    assert!(copy_into(gpu, &a, &d, 2, 0).is_err(), "axis out of range");
    assert!(copy_into(gpu, &a, &gpu.zeros(&[5, 4, 1], DType::F32).unwrap(), 0, 0).is_err(), "rank");
    assert!(copy(gpu, &a, &d).is_err(), "sizes differ");
    assert!(copy(gpu, &a, &a).is_err(), "aliasing");
    assert!(copy(gpu, &a, &gpu.zeros(&[3, 4], DType::U32).unwrap()).is_err(), "types differ");
    assert!(copy(gpu, &gpu.zeros(&[4], DType::F16).unwrap(), &gpu.zeros(&[4], DType::F16).unwrap()).is_err(), "f16");
    assert!(concat(gpu, &[&a, &a], &gpu.zeros(&[7, 4], DType::F32).unwrap(), 0).is_err(), "3 + 3 != 7");
    assert!(fill(gpu, &a, 1u32).is_err(), "u32 value into f32");
    let empty = gpu.zeros(&[0, 4], DType::F32).unwrap();
    let err = copy(gpu, &empty, &empty).unwrap_err().to_string();
    assert!(err.contains("empty"), "{err}");
    assert!(fill(gpu, &empty, 0.0f32).is_err(), "empty fill");
}

#[test]
fn transposes_ragged_tiles_and_views() {
    let gpu = gpu();
    let mut rng = Rng::new(7);
    // Shapes below, at and past one 16x16 tile, and thin ones.
    for (rows, cols) in [(1, 1), (1, 37), (29, 1), (16, 16), (17, 33), (45, 24), (256, 81)] {
        let src = rng.vec(rows * cols, -1.0, 1.0);
        // The source sits at an offset inside a larger buffer; the destination is a view too.
        let big = [vec![9.0; 5], src.clone(), vec![9.0; 3]].concat();
        let st = gpu.upload(&big, &[big.len()]).unwrap().view(5, &[rows, cols]).unwrap();
        let dbig = gpu.upload(&vec![7.0f32; rows * cols + 10], &[rows * cols + 10]).unwrap();
        let dt = dbig.view(6, &[cols, rows]).unwrap();
        gpu.run(&[&transpose(gpu, &st, &dt, rows, cols).unwrap()]).unwrap();
        let want = reference::transpose(&src, rows, cols);
        let full = [vec![7.0; 6], want.clone(), vec![7.0; 4]].concat();
        assert_close(gpu, &dbig, &full, EXACT, &format!("transpose {rows}x{cols} (and the guards)"));
        // And back.
        let back = gpu.zeros(&[rows, cols], DType::F32).unwrap();
        gpu.run(&[&transpose(gpu, &dt, &back, cols, rows).unwrap()]).unwrap();
        assert_close(gpu, &back, &src, EXACT, &format!("transpose back {cols}x{rows}"));
    }
    let a = gpu.zeros(&[3, 4], DType::F32).unwrap();
    assert!(transpose(gpu, &a, &gpu.zeros(&[4, 3], DType::F32).unwrap(), 3, 5).is_err(), "rows*cols != numel");
    assert!(transpose(gpu, &a, &a, 3, 4).is_err(), "aliasing");
}
