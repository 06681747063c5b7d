//! Rotation quaternions `[w, x, y, z]` as the nuScenes tables store them, with the operations the devkit
//! (pyquaternion) applies: Hamilton product, rotation matrix of the normalised quaternion, yaw.

pub type Quat = [f64; 4];

/// The rotation by `yaw` radians about +z (pyquaternion's `Quaternion(axis=[0, 0, 1], radians=yaw)`).
pub fn from_yaw(yaw: f64) -> Quat {
    let h = yaw / 2.0;
    [h.cos(), 0.0, 0.0, h.sin()]
}

/// The Hamilton product `a * b` (rotate by `b`, then by `a`).
pub fn mul(a: &Quat, b: &Quat) -> Quat {
    let [aw, ax, ay, az] = *a;
    let [bw, bx, by, bz] = *b;
    [
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ]
}

/// The 3x3 rotation matrix of `q / |q|` (pyquaternion normalises before building it).
pub fn rotation_matrix(q: &Quat) -> [[f64; 3]; 3] {
    let n = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
    let [w, x, y, z] = if n > 0.0 { [q[0] / n, q[1] / n, q[2] / n, q[3] / n] } else { *q };
    [
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)],
        [2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)],
        [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)],
    ]
}

/// `R(q) v`.
pub fn rotate(q: &Quat, v: [f64; 3]) -> [f64; 3] {
    let r = rotation_matrix(q);
    std::array::from_fn(|i| r[i][0] * v[0] + r[i][1] * v[1] + r[i][2] * v[2])
}

/// The devkit's `quaternion_yaw`: the heading of the rotated x axis in the xy plane, in `(-pi, pi]`.
pub fn yaw(q: &Quat) -> f64 {
    let r = rotation_matrix(q);
    r[1][0].atan2(r[0][0])
}

/// The unit quaternion of a rotation matrix (Shepperd's method: the largest of `w, x, y, z` is taken
/// from the diagonal, the others from off-diagonal sums, for accuracy), with `w >= 0`.
pub fn from_rotation_matrix(r: &[[f64; 3]; 3]) -> Quat {
    let trace = r[0][0] + r[1][1] + r[2][2];
    let q = if trace >= r[0][0].max(r[1][1]).max(r[2][2]) {
        let s = 2.0 * (1.0 + trace).sqrt();
        [s / 4.0, (r[2][1] - r[1][2]) / s, (r[0][2] - r[2][0]) / s, (r[1][0] - r[0][1]) / s]
    } else if r[0][0] >= r[1][1] && r[0][0] >= r[2][2] {
        let s = 2.0 * (1.0 + r[0][0] - r[1][1] - r[2][2]).sqrt();
        [(r[2][1] - r[1][2]) / s, s / 4.0, (r[0][1] + r[1][0]) / s, (r[0][2] + r[2][0]) / s]
    } else if r[1][1] >= r[2][2] {
        let s = 2.0 * (1.0 + r[1][1] - r[0][0] - r[2][2]).sqrt();
        [(r[0][2] - r[2][0]) / s, (r[0][1] + r[1][0]) / s, s / 4.0, (r[1][2] + r[2][1]) / s]
    } else {
        let s = 2.0 * (1.0 + r[2][2] - r[0][0] - r[1][1]).sqrt();
        [(r[1][0] - r[0][1]) / s, (r[0][2] + r[2][0]) / s, (r[1][2] + r[2][1]) / s, s / 4.0]
    };
    if q[0] < 0.0 {
        q.map(|v| -v)
    } else {
        q
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaw_round_trip_and_composition() {
        for &a in &[-3.0, -1.2, 0.0, 0.4, 2.9] {
            assert!((yaw(&from_yaw(a)) - a).abs() < 1e-12);
            let c = mul(&from_yaw(a), &from_yaw(0.1));
            assert!((yaw(&c) - (a + 0.1)).abs() < 1e-12 || (yaw(&c) - (a + 0.1 - std::f64::consts::TAU)).abs() < 1e-12);
        }
        let v = rotate(&from_yaw(std::f64::consts::FRAC_PI_2), [1.0, 0.0, 0.0]);
        assert!(v[0].abs() < 1e-12 && (v[1] - 1.0).abs() < 1e-12);
    }

    #[test]
    fn matrix_round_trip() {
        // Rotations of every branch: near identity, and near 180 degrees about x, y and z.
        let cases: [Quat; 6] = [
            [1.0, 0.01, -0.02, 0.03],
            [0.02, 1.0, 0.1, -0.05],
            [0.03, -0.1, 1.0, 0.2],
            [0.01, 0.2, -0.1, 1.0],
            [0.5, -0.5, 0.5, 0.5],
            [-0.3, 0.4, 0.7, -0.2],
        ];
        for q in cases {
            let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
            let want = q.map(|v| v / n * if q[0] < 0.0 { -1.0 } else { 1.0 });
            let got = from_rotation_matrix(&rotation_matrix(&q));
            for k in 0..4 {
                assert!((got[k] - want[k]).abs() < 1e-12, "{q:?}: {got:?} vs {want:?}");
            }
        }
    }
}
