//! 3-D boxes seen by a camera: the eight corners of a box, the transform from the boxes' ego frame
//! to a camera, the pinhole projection onto its **source** image (`K` only: the test-time resize and
//! crop of the network input are not applied) and the clipping of box edges at a near plane.
//!
//! The boxes are in the frame the detector outputs them in (the points' ego frame: for nuScenes
//! frames the key ego pose, CAM_FRONT's); the camera's `sensor2ego` must map camera coordinates to
//! that frame, which is the engine's `sensor2keyego` ([`crate::model::camera::CameraRig::keyego`];
//! equal to the camera's own `sensor2ego` at identity ego poses). Camera coordinates are OpenCV's: x
//! right, y down, z forward.
//!
//! An edge is clipped at the plane `z = near` in camera coordinates before projecting: an edge wholly
//! behind the plane is dropped, one crossing it is cut at the plane, so nothing behind the camera
//! wraps around into the picture. This is the plain float64 CPU code the pictures use; the tests
//! check it against hand-computed pinhole results.

use crate::calib::{inverse_affine, named, Mat3, Mat4};
use crate::error::Result;

/// The near plane the pictures clip at, metres in front of the camera.
pub const NEAR_PLANE: f64 = 0.1;

/// The corners of a box `(x, y, z_bottom, dx, dy, dz, yaw, ..)`: the bottom face front-left,
/// front-right, back-right, back-left (front = `+dx / 2` along the heading, left = `+dy / 2`), then
/// the top face in the same order.
pub fn box_corners(bbox: &[f32]) -> [[f64; 3]; 8] {
    let [x, y, z, dx, dy, dz, yaw] = std::array::from_fn(|i| bbox[i] as f64);
    let (s, c) = yaw.sin_cos();
    let (hl, hw) = (dx / 2.0, dy / 2.0);
    let face = [(hl, hw), (hl, -hw), (-hl, -hw), (-hl, hw)];
    std::array::from_fn(|i| {
        let (l, w) = face[i % 4];
        [x + c * l - s * w, y + s * l + c * w, if i < 4 { z } else { z + dz }]
    })
}

/// The twelve edges of a box as corner pairs of [`box_corners`]: bottom face, top face, verticals.
pub const BOX_EDGES: [(usize, usize); 12] =
    [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7)];

/// The front face's two diagonals (a cross marking the heading), corner pairs of [`box_corners`].
pub const FRONT_CROSS: [(usize, usize); 2] = [(0, 5), (1, 4)];

/// A segment in source-image pixels `(column, row)`, continuous (pixel centres at `.5`).
pub type Segment = ([f64; 2], [f64; 2]);

/// Clips the camera-coordinate segment `a`–`b` to `z >= near`: `None` when both ends are behind,
/// else the part in front (an end behind the plane moved along the segment onto it).
pub fn clip_near(a: [f64; 3], b: [f64; 3], near: f64) -> Option<([f64; 3], [f64; 3])> {
    let (ina, inb) = (a[2] >= near, b[2] >= near);
    let on_plane = |p: [f64; 3], q: [f64; 3]| {
        // p behind, q in front: the point where z crosses `near`.
        let t = (near - p[2]) / (q[2] - p[2]);
        [p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1]), near]
    };
    match (ina, inb) {
        (true, true) => Some((a, b)),
        (false, false) => None,
        (false, true) => Some((on_plane(a, b), b)),
        (true, false) => Some((a, on_plane(b, a))),
    }
}

/// One camera for projecting ego-frame geometry onto its source image.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraProjection {
    /// Ego (the boxes' frame) to camera: the inverse of the camera's `sensor2ego`.
    pub ego2cam: Mat4,
    /// `K`: camera coordinates to source-image pixels.
    pub intrinsics: Mat3,
}

/// A box as one camera sees it: its visible edges and front cross after clipping, in pixels.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ProjectedBox {
    /// Up to 12 clipped edges (those wholly behind the near plane are missing).
    pub edges: Vec<Segment>,
    /// Up to 2 clipped diagonals of the front face.
    pub front_cross: Vec<Segment>,
}

impl ProjectedBox {
    /// Nothing of the box is in front of the camera.
    pub fn is_empty(&self) -> bool {
        self.edges.is_empty()
    }
}

impl CameraProjection {
    /// From `K` and camera-to-ego `sensor2ego` (rigid; an error when it cannot be inverted).
    pub fn new(intrinsics: Mat3, sensor2ego: &Mat4) -> Result<CameraProjection> {
        let ego2cam = inverse_affine(sensor2ego).map_err(|e| named(e, "sensor2ego"))?;
        Ok(CameraProjection { ego2cam, intrinsics })
    }

    /// An ego-frame point in camera coordinates.
    pub fn to_camera(&self, p: [f64; 3]) -> [f64; 3] {
        let m = &self.ego2cam;
        std::array::from_fn(|r| m[r][0] * p[0] + m[r][1] * p[1] + m[r][2] * p[2] + m[r][3])
    }

    /// A camera-coordinate point in front of the camera (`z > 0`) to pixels: `K p / p.z`.
    pub fn pixel(&self, p: [f64; 3]) -> Option<[f64; 2]> {
        if p[2] <= 0.0 || !p.iter().all(|v| v.is_finite()) {
            return None;
        }
        let k = &self.intrinsics;
        let h: [f64; 3] = std::array::from_fn(|r| k[r][0] * p[0] + k[r][1] * p[1] + k[r][2] * p[2]);
        Some([h[0] / h[2], h[1] / h[2]])
    }

    /// The ego-frame segment `a`–`b` clipped at `near` and projected; `None` when wholly behind.
    pub fn segment(&self, a: [f64; 3], b: [f64; 3], near: f64) -> Option<Segment> {
        let (a, b) = clip_near(self.to_camera(a), self.to_camera(b), near)?;
        Some((self.pixel(a)?, self.pixel(b)?))
    }

    /// The box `(x, y, z_bottom, dx, dy, dz, yaw, ..)` (ego frame) clipped at [`NEAR_PLANE`] and
    /// projected; empty when it is wholly behind the plane or not finite.
    pub fn project_box(&self, bbox: &[f32]) -> ProjectedBox {
        if bbox.len() < 7 || !bbox[..7].iter().all(|v| v.is_finite()) {
            return ProjectedBox::default();
        }
        let c = box_corners(bbox);
        let seg = |&(i, j): &(usize, usize)| self.segment(c[i], c[j], NEAR_PLANE);
        ProjectedBox {
            edges: BOX_EDGES.iter().filter_map(seg).collect(),
            front_cross: FRONT_CROSS.iter().filter_map(seg).collect(),
        }
    }
}
