//! elementwise.wgsl against reference::elementwise: every activation, add/mul with broadcasting,
//! sizes that are not a multiple of the workgroup, one element, grids past 65535 workgroups.
use crate::common;

use bevdilation::ops::elementwise::{binary, map, Act, BinaryOp};
use bevdilation::reference::{elementwise as reference, Rng, Tol};
use bevdilation::DType;
use common::{assert_close, gpu};

/// f32 evaluation of exp/erf differs from the f64 reference by a few ulp; GELU's erfc fit adds ~1.2e-7 relative.
const TOL: Tol = Tol { abs: 2e-6, rel: 2e-6 };

#[test]
fn every_activation_matches_reference() {
    let gpu = gpu();
    let mut rng = Rng::new(1);
    // Wide range, plus the edges: zero, the softplus threshold, values where exp over/underflows.
    let mut x = rng.vec(1000, -30.0, 30.0);
    x.extend([0.0, -0.0, 20.0, 20.0001, 19.999, -20.0, 1e-8, -1e-8, 88.0, -88.0, -100.0, 5.0, -5.0]);
    let xt = gpu.upload(&x, &[x.len()]).unwrap();
    for act in Act::ALL {
        let out = gpu.zeros(&[x.len()], DType::F32).unwrap();
        let k = map(gpu, act, &xt, &out).unwrap();
        gpu.run(&[&k]).unwrap();
        let want = reference::elementwise(BinaryOp::Left, act, &x, &x, 1);
        assert_close(gpu, &out, &want, TOL, &format!("{act:?}"));
    }
}

#[test]
fn add_and_mul_broadcast_per_channel() {
    let gpu = gpu();
    let mut rng = Rng::new(2);
    // [N=2, C=3, H*W=7*5]: per-channel vector with b_inner = 35; and same shape.
    let (c, hw) = (3, 35);
    let a = rng.vec(2 * c * hw, -2.0, 2.0);
    let ch = rng.vec(c, -2.0, 2.0);
    let full = rng.vec(a.len(), -2.0, 2.0);
    let at = gpu.upload(&a, &[2, c, hw]).unwrap();
    for (op, act) in [(BinaryOp::Add, Act::Relu), (BinaryOp::Mul, Act::None), (BinaryOp::Add, Act::Silu)] {
        for (b, inner) in [(&ch, hw), (&full, 1)] {
            let bt = gpu.upload(b, &[b.len()]).unwrap();
            let out = gpu.zeros(&[a.len()], DType::F32).unwrap();
            gpu.run(&[&binary(gpu, op, act, &at, &bt, inner, &out).unwrap()]).unwrap();
            let want = reference::elementwise(op, act, &a, b, inner);
            assert_close(gpu, &out, &want, TOL, &format!("{op:?} {act:?} inner {inner}"));
        }
    }
}

#[test]
fn odd_sizes_and_views() {
    let gpu = gpu();
    let mut rng = Rng::new(3);
    for n in [1usize, 255, 257, 1000] {
        let x = rng.vec(n, -3.0, 3.0);
        let xt = gpu.upload(&x, &[n]).unwrap();
        let out = gpu.zeros(&[n], DType::F32).unwrap();
        gpu.run(&[&map(gpu, Act::Gelu, &xt, &out).unwrap()]).unwrap();
        assert_close(gpu, &out, &reference::elementwise(BinaryOp::Left, Act::Gelu, &x, &x, 1), TOL, &format!("n={n}"));
    }
    // Windows into larger buffers: read elements 5..15, write elements 3..13 of a 20-element tensor.
    let x = rng.vec(20, -3.0, 3.0);
    let xt = gpu.upload(&x, &[20]).unwrap();
    let out = gpu.zeros(&[20], DType::F32).unwrap();
    let k = map(gpu, Act::Relu, &xt.view(5, &[10]).unwrap(), &out.view(3, &[10]).unwrap()).unwrap();
    gpu.run(&[&k]).unwrap();
    let mut want = vec![0.0; 20];
    for i in 0..10 {
        want[3 + i] = x[5 + i].max(0.0);
    }
    assert_close(gpu, &out, &want, TOL, "views");
}

#[test]
fn grid_beyond_65535_workgroups() {
    let gpu = gpu();
    // 65536 * 256 + 3 elements need 65537 workgroups: the grid splits over y.
    let n = 65536 * 256 + 3;
    let mut rng = Rng::new(4);
    let a = rng.vec(n, -1.0, 1.0);
    let b = rng.vec(n, -1.0, 1.0);
    let (at, bt) = (gpu.upload(&a, &[n]).unwrap(), gpu.upload(&b, &[n]).unwrap());
    let out = gpu.zeros(&[n], DType::F32).unwrap();
    let k = binary(gpu, BinaryOp::Add, Act::None, &at, &bt, 1, &out).unwrap();
    assert!(matches!(k.grid(), bevdilation::gpu::Grid::Direct([_, y, _]) if *y > 1), "{:?}", k.grid());
    gpu.run(&[&k]).unwrap();
    let want = reference::elementwise(BinaryOp::Add, Act::None, &a, &b, 1);
    assert_close(gpu, &out, &want, Tol { abs: 0.0, rel: 0.0 }, "split grid");
}

#[test]
fn bad_shapes_are_errors() {
    let gpu = gpu();
    let a = gpu.zeros(&[10], DType::F32).unwrap();
    let b = gpu.zeros(&[3], DType::F32).unwrap();
    let out = gpu.zeros(&[10], DType::F32).unwrap();
    assert!(binary(gpu, BinaryOp::Add, Act::None, &a, &b, 1, &out).is_err(), "3 does not tile 10");
    assert!(map(gpu, Act::Relu, &a, &b).is_err(), "output size differs");
    let empty = gpu.zeros(&[0, 4], DType::F32).unwrap();
    let err = map(gpu, Act::Relu, &empty, &empty).unwrap_err().to_string();
    assert!(err.contains("empty"), "{err}");
    let ints = gpu.zeros(&[10], DType::U32).unwrap();
    assert!(map(gpu, Act::Relu, &ints, &out).is_err(), "u32 input");
}
