//! Random scenes: nuScenes-class boxes on a flat ground plane around an ego vehicle at the origin.
//!
//! Frame: the ego frame (x forward, y left, z up), ground at `z = GROUND_Z = 0` (nuScenes' ego frame
//! sits on the ground). A box is `(x, y, z_bottom, dx, dy, dz, yaw, vx, vy)` as the detector outputs
//! it (docs/model.md §6): `dx` runs along the heading `(cos yaw, sin yaw)`, the velocity is along
//! the heading for moving classes and zero for the static ones.

use std::f64::consts::PI;

use crate::error::{Error, Result};
use crate::model::config::Config;
use crate::types::Rng;

/// Height of the ground plane in the ego frame.
pub const GROUND_Z: f64 = 0.0;

/// What the generator knows about one nuScenes class.
#[derive(Clone, Copy, Debug)]
pub struct ClassInfo {
    pub name: &'static str,
    /// Mean `[length dx, width dy, height dz]` in metres: nuScenes' per-class mean box sizes (the
    /// anchor sizes MMDetection3D computes from the nuScenes train split, `[w, l, h]` there).
    pub mean_size: [f64; 3],
    /// Relative frequency in a scene (nuScenes' frequencies flattened so rare classes appear).
    pub weight: f64,
    /// Probability that an instance moves, and its speed range in m/s when it does.
    pub moving_prob: f64,
    pub speed: [f64; 2],
    /// Base colour in the camera images (distinct hues, so a class is recognisable by colour).
    pub colour: [f64; 3],
    /// LiDAR intensity (0..255) at normal incidence.
    pub reflectivity: f64,
}

/// The ten nuScenes detection classes.
pub const CLASSES: [ClassInfo; 10] = [
    ClassInfo {
        name: "car",
        mean_size: [4.61, 1.95, 1.72],
        weight: 0.30,
        moving_prob: 0.5,
        speed: [1.0, 12.0],
        colour: [200.0, 30.0, 30.0],
        reflectivity: 40.0,
    },
    ClassInfo {
        name: "truck",
        mean_size: [6.74, 2.46, 2.73],
        weight: 0.08,
        moving_prob: 0.4,
        speed: [1.0, 10.0],
        colour: [230.0, 140.0, 20.0],
        reflectivity: 35.0,
    },
    ClassInfo {
        name: "construction_vehicle",
        mean_size: [6.38, 2.73, 3.13],
        weight: 0.05,
        moving_prob: 0.2,
        speed: [0.5, 2.0],
        colour: [220.0, 210.0, 30.0],
        reflectivity: 50.0,
    },
    ClassInfo {
        name: "bus",
        mean_size: [11.19, 2.94, 3.47],
        weight: 0.05,
        moving_prob: 0.5,
        speed: [1.0, 10.0],
        colour: [30.0, 60.0, 200.0],
        reflectivity: 45.0,
    },
    ClassInfo {
        name: "trailer",
        mean_size: [12.01, 2.87, 3.82],
        weight: 0.05,
        moving_prob: 0.3,
        speed: [1.0, 8.0],
        colour: [120.0, 70.0, 30.0],
        reflectivity: 30.0,
    },
    ClassInfo {
        name: "barrier",
        mean_size: [0.49, 2.49, 0.98],
        weight: 0.10,
        moving_prob: 0.0,
        speed: [0.0, 0.0],
        colour: [240.0, 240.0, 240.0],
        reflectivity: 80.0,
    },
    ClassInfo {
        name: "motorcycle",
        mean_size: [2.10, 0.76, 1.44],
        weight: 0.06,
        moving_prob: 0.5,
        speed: [1.0, 10.0],
        colour: [140.0, 40.0, 190.0],
        reflectivity: 35.0,
    },
    ClassInfo {
        name: "bicycle",
        mean_size: [1.68, 0.60, 1.27],
        weight: 0.06,
        moving_prob: 0.5,
        speed: [1.0, 6.0],
        colour: [20.0, 200.0, 210.0],
        reflectivity: 25.0,
    },
    ClassInfo {
        name: "pedestrian",
        mean_size: [0.73, 0.66, 1.76],
        weight: 0.15,
        moving_prob: 0.7,
        speed: [0.5, 1.8],
        colour: [30.0, 170.0, 50.0],
        reflectivity: 15.0,
    },
    ClassInfo {
        name: "traffic_cone",
        mean_size: [0.40, 0.40, 1.06],
        weight: 0.10,
        moving_prob: 0.0,
        speed: [0.0, 0.0],
        colour: [240.0, 80.0, 170.0],
        reflectivity: 120.0,
    },
];

/// The generator's entry for a class name.
pub fn class_info(name: &str) -> Option<&'static ClassInfo> {
    CLASSES.iter().find(|c| c.name == name)
}

/// One object: a box on the ground in the ego frame at the frame's timestamp.
#[derive(Clone, Debug, PartialEq)]
pub struct SceneBox {
    /// Index into the config's `classes`.
    pub label_id: usize,
    pub label: String,
    /// `[x, y, z_bottom]`.
    pub center: [f64; 3],
    /// `[dx, dy, dz]`.
    pub size: [f64; 3],
    pub yaw: f64,
    /// `[vx, vy]` in m/s.
    pub velocity: [f64; 2],
}

impl SceneBox {
    /// The box at time `dt` seconds from the frame's timestamp (negative: earlier), moving at
    /// constant velocity.
    pub fn at_time(&self, dt: f64) -> SceneBox {
        let mut b = self.clone();
        b.center[0] += self.velocity[0] * dt;
        b.center[1] += self.velocity[1] * dt;
        b
    }

    /// Whether `p` lies inside the box grown by `margin` on every side.
    pub fn contains(&self, p: [f64; 3], margin: f64) -> bool {
        let (s, c) = self.yaw.sin_cos();
        let (x, y) = (p[0] - self.center[0], p[1] - self.center[1]);
        let (lx, ly) = (c * x + s * y, -s * x + c * y);
        let lz = p[2] - self.center[2];
        lx.abs() <= self.size[0] / 2.0 + margin
            && ly.abs() <= self.size[1] / 2.0 + margin
            && lz >= -margin
            && lz <= self.size[2] + margin
    }

    /// The eight corners in the ego frame.
    pub fn corners(&self) -> [[f64; 3]; 8] {
        let (s, c) = self.yaw.sin_cos();
        std::array::from_fn(|i| {
            let lx = if i & 1 == 0 { -0.5 } else { 0.5 } * self.size[0];
            let ly = if i & 2 == 0 { -0.5 } else { 0.5 } * self.size[1];
            let lz = if i & 4 == 0 { 0.0 } else { self.size[2] };
            [self.center[0] + c * lx - s * ly, self.center[1] + s * lx + c * ly, self.center[2] + lz]
        })
    }
}

/// A scene: the boxes at the frame's timestamp.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    pub boxes: Vec<SceneBox>,
}

/// How [`Scene::random`] fills a scene.
#[derive(Clone, Debug)]
pub struct SceneParams {
    /// Number of boxes `[min, max]` (uniform); `None`: from the range's area, about one box per
    /// 80 m² of the range's x/y area (3 to 10 for the tiny config, 30 to 90 for nuScenes').
    pub num_boxes: Option<[usize; 2]>,
    /// Each box dimension is its class mean times `1 + u`, `u` uniform in `[-size_jitter, size_jitter]`.
    pub size_jitter: f64,
    /// Free space kept between box footprints (metres).
    pub clearance: f64,
    /// Box centres stay this far inside the point-cloud range's x/y bounds.
    pub range_margin: f64,
    /// The ego vehicle's footprint `[x_min, y_min, x_max, y_max]`, kept free of boxes (nuScenes'
    /// Renault Zoe around its rear-axle origin, plus a margin).
    pub ego_footprint: [f64; 4],
    /// Earliest time (seconds, positive) at which the sweeps see the scene: moving boxes must not
    /// overlap anything along their path back to it.
    pub history: f64,
}

impl Default for SceneParams {
    fn default() -> Self {
        SceneParams {
            num_boxes: None,
            size_jitter: 0.1,
            clearance: 0.3,
            range_margin: 1.0,
            ego_footprint: [-1.5, -1.5, 4.5, 1.5],
            history: 0.45,
        }
    }
}

/// A rotated rectangle in the ground plane: centre, unit axis along `half[0]`, half extents.
#[derive(Clone, Copy)]
struct Footprint {
    center: [f64; 2],
    axis: [f64; 2],
    half: [f64; 2],
}

impl Footprint {
    /// The footprint swept by `b` from `-history` seconds to now, grown by `grow` on every side.
    fn swept(b: &SceneBox, history: f64, grow: f64) -> Footprint {
        let axis = [b.yaw.cos(), b.yaw.sin()];
        // Velocity is along the heading (or zero), so the swept footprint is still a rectangle.
        let travel = (b.velocity[0] * axis[0] + b.velocity[1] * axis[1]) * history;
        Footprint {
            center: [b.center[0] - axis[0] * travel / 2.0, b.center[1] - axis[1] * travel / 2.0],
            axis,
            half: [b.size[0] / 2.0 + travel.abs() / 2.0 + grow, b.size[1] / 2.0 + grow],
        }
    }

    /// Separating-axis test for two rectangles.
    fn overlaps(&self, other: &Footprint) -> bool {
        let axes = |f: &Footprint| [f.axis, [-f.axis[1], f.axis[0]]];
        let d = [other.center[0] - self.center[0], other.center[1] - self.center[1]];
        let radius = |f: &Footprint, n: [f64; 2]| {
            let [a, b] = axes(f);
            f.half[0] * (a[0] * n[0] + a[1] * n[1]).abs() + f.half[1] * (b[0] * n[0] + b[1] * n[1]).abs()
        };
        axes(self).into_iter().chain(axes(other)).all(|n| {
            let dist = (d[0] * n[0] + d[1] * n[1]).abs();
            dist <= radius(self, n) + radius(other, n)
        })
    }
}

/// Uniform in `[lo, hi)` in float64 (the shared test-input generator draws 24-bit floats).
pub(crate) fn uniform(rng: &mut Rng, lo: f64, hi: f64) -> f64 {
    let u = (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
    lo + (hi - lo) * u
}

impl Scene {
    /// A random scene for `cfg`'s classes (each must be a nuScenes class) and point-cloud range,
    /// from `seed`: the same seed gives the same scene. Boxes are placed by rejection sampling
    /// (up to 50 tries per box), so a crowded range may hold fewer boxes than drawn.
    pub fn random(cfg: &Config, params: &SceneParams, seed: u64) -> Result<Scene> {
        let classes: Vec<&ClassInfo> = cfg
            .classes
            .iter()
            .map(|name| {
                class_info(name).ok_or_else(|| {
                    Error::Invalid(format!("synth: config class `{name}` is not a nuScenes class the generator knows"))
                })
            })
            .collect::<Result<_>>()?;
        if classes.is_empty() {
            return Err(Error::Invalid("synth: the config has no classes".into()));
        }
        let r = cfg.lidar.point_cloud_range;
        let m = params.range_margin;
        let (x0, y0, x1, y1) = (r[0] + m, r[1] + m, r[3] - m, r[4] - m);
        if x0 >= x1 || y0 >= y1 {
            return Err(Error::Invalid(format!("synth: point_cloud_range {r:?} leaves no room for boxes")));
        }
        let mut rng = Rng::new(seed);
        let [lo, hi] = params.num_boxes.unwrap_or_else(|| {
            let expected = ((x1 - x0) * (y1 - y0) / 80.0).clamp(4.0, 60.0);
            [(expected * 0.5) as usize, (expected * 1.5) as usize]
        });
        let n = lo + rng.below((hi.max(lo) - lo + 1) as u64) as usize;
        let total_weight: f64 = classes.iter().map(|c| c.weight).sum();
        let e = params.ego_footprint;
        let ego = Footprint {
            center: [(e[0] + e[2]) / 2.0, (e[1] + e[3]) / 2.0],
            axis: [1.0, 0.0],
            half: [(e[2] - e[0]) / 2.0, (e[3] - e[1]) / 2.0],
        };
        let mut boxes: Vec<SceneBox> = Vec::with_capacity(n);
        let mut footprints: Vec<Footprint> = Vec::with_capacity(n);
        for _ in 0..n {
            // Class by weight.
            let mut pick = uniform(&mut rng, 0.0, total_weight);
            let mut label_id = classes.len() - 1;
            for (i, c) in classes.iter().enumerate() {
                if pick < c.weight {
                    label_id = i;
                    break;
                }
                pick -= c.weight;
            }
            let info = classes[label_id];
            let j = params.size_jitter;
            let size = info.mean_size.map(|s| s * (1.0 + uniform(&mut rng, -j, j)));
            let moving = uniform(&mut rng, 0.0, 1.0) < info.moving_prob;
            let speed = if moving { uniform(&mut rng, info.speed[0], info.speed[1]) } else { 0.0 };
            for _try in 0..50 {
                let yaw = uniform(&mut rng, -PI, PI);
                let b = SceneBox {
                    label_id,
                    label: cfg.classes[label_id].clone(),
                    center: [uniform(&mut rng, x0, x1), uniform(&mut rng, y0, y1), GROUND_Z],
                    size,
                    yaw,
                    velocity: if moving { [speed * yaw.cos(), speed * yaw.sin()] } else { [0.0, 0.0] },
                };
                let f = Footprint::swept(&b, params.history, params.clearance / 2.0);
                if !f.overlaps(&ego) && footprints.iter().all(|g| !f.overlaps(g)) {
                    footprints.push(f);
                    boxes.push(b);
                    break;
                }
            }
        }
        Ok(Scene { boxes })
    }

    /// The scene at time `dt` seconds from the frame's timestamp.
    pub fn at_time(&self, dt: f64) -> Scene {
        Scene { boxes: self.boxes.iter().map(|b| b.at_time(dt)).collect() }
    }
}

/// Where a ray first meets a box: distance along the ray and the outward unit normal of the face hit.
#[derive(Clone, Copy, Debug)]
pub struct BoxHit {
    pub t: f64,
    pub normal: [f64; 3],
}

/// A box prepared for ray casting: its frame's origin (the box centre) and axes.
#[derive(Clone, Copy, Debug)]
pub struct RayBox {
    center: [f64; 3],
    cos: f64,
    sin: f64,
    half: [f64; 3],
}

impl RayBox {
    pub fn new(b: &SceneBox) -> RayBox {
        let (sin, cos) = b.yaw.sin_cos();
        RayBox {
            center: [b.center[0], b.center[1], b.center[2] + b.size[2] / 2.0],
            cos,
            sin,
            half: [b.size[0] / 2.0, b.size[1] / 2.0, b.size[2] / 2.0],
        }
    }

    /// The slab test in the box frame: the nearest entry point at `t > 0`, or `None` (a ray
    /// starting inside the box does not hit it).
    #[inline]
    pub fn intersect(&self, origin: [f64; 3], dir: [f64; 3]) -> Option<BoxHit> {
        let (c, s) = (self.cos, self.sin);
        let (ox, oy) = (origin[0] - self.center[0], origin[1] - self.center[1]);
        let o = [c * ox + s * oy, -s * ox + c * oy, origin[2] - self.center[2]];
        let d = [c * dir[0] + s * dir[1], -s * dir[0] + c * dir[1], dir[2]];
        let (mut t_near, mut t_far, mut axis) = (f64::NEG_INFINITY, f64::INFINITY, 0);
        for k in 0..3 {
            if d[k].abs() < 1e-12 {
                if o[k].abs() > self.half[k] {
                    return None;
                }
                continue;
            }
            let inv = 1.0 / d[k];
            let (mut t0, mut t1) = ((-self.half[k] - o[k]) * inv, (self.half[k] - o[k]) * inv);
            if t0 > t1 {
                std::mem::swap(&mut t0, &mut t1);
            }
            if t0 > t_near {
                t_near = t0;
                axis = k;
            }
            t_far = t_far.min(t1);
            if t_near > t_far {
                return None;
            }
        }
        if t_near <= 1e-9 {
            return None;
        }
        // The face normal in the box frame points against the ray; rotate it back to the ego frame.
        let sign = if d[axis] > 0.0 { -1.0 } else { 1.0 };
        let normal = match axis {
            0 => [sign * c, sign * s, 0.0],
            1 => [-sign * s, sign * c, 0.0],
            _ => [0.0, 0.0, sign],
        };
        Some(BoxHit { t: t_near, normal })
    }
}
