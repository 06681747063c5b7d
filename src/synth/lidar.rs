//! A spinning multi-beam LiDAR ray-cast against the ground plane and the boxes.
//!
//! Each sweep fires `beams` rays (elevations evenly spaced over `elevation_deg`) at `azimuth_steps`
//! azimuths from `origin`; a ray returns its nearest hit (ground or box: occlusion) within
//! `max_range`, moved along the ray by Gaussian range noise. Sweep `k` happens `k * sweep_interval`
//! seconds before the frame: moving boxes are where they were then (centre minus velocity times
//! lag) and its points carry `time_lag = k * sweep_interval` in the fifth column. The ego vehicle
//! stands still, so the static world is the same in every sweep; each sweep starts at its own
//! random azimuth phase so the sweeps do not repeat the same rays.
//!
//! Noise and phases come from a counter-based hash of (seed, sweep, beam, azimuth), so the output
//! is bit-identical for a seed whatever the thread count.

use std::f64::consts::PI;

use super::parallel_map;
use super::scene::{RayBox, Scene, GROUND_Z};
use crate::types::Rng;

/// LiDAR intensity of the ground (asphalt) at normal incidence.
pub const GROUND_REFLECTIVITY: f64 = 8.0;

/// The sensor model. Defaults: a 32-beam sensor like nuScenes' Velodyne HDL-32E at its 20 Hz
/// mounting position on the roof, ten sweeps (the key sweep and nine earlier ones, as nuScenes
/// configs stack them).
#[derive(Clone, Debug)]
pub struct LidarParams {
    pub beams: usize,
    /// Lowest and highest beam elevation in degrees.
    pub elevation_deg: [f64; 2],
    pub azimuth_steps: usize,
    /// Sensor position in the ego frame.
    pub origin: [f64; 3],
    pub sweeps: usize,
    /// Seconds between sweeps.
    pub sweep_interval: f64,
    /// Returns farther than this (metres) are lost.
    pub max_range: f64,
    /// Standard deviation of the range noise (metres).
    pub range_noise: f64,
}

impl LidarParams {
    /// Checks that a scan fits: at most `beams * azimuth_steps * sweeps` returns, which must not exceed
    /// [`crate::frame::MAX_POINTS`]; an error names the fields and the limit.
    pub fn validate(&self) -> crate::Result<()> {
        let max = crate::frame::MAX_POINTS;
        let rays = self.beams.checked_mul(self.azimuth_steps).and_then(|n| n.checked_mul(self.sweeps));
        if rays.is_none_or(|n| n > max) {
            return Err(crate::Error::Invalid(format!(
                "synthetic LiDAR: beams {} x azimuth_steps {} x sweeps {} returns exceed the point limit {max}",
                self.beams, self.azimuth_steps, self.sweeps
            )));
        }
        Ok(())
    }
}

impl Default for LidarParams {
    fn default() -> Self {
        LidarParams {
            beams: 32,
            elevation_deg: [-30.0, 10.0],
            azimuth_steps: 1080,
            origin: [0.94, 0.0, 1.84],
            sweeps: 10,
            sweep_interval: 0.05,
            max_range: 70.0,
            range_noise: 0.02,
        }
    }
}

/// What a LiDAR return hit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Target {
    Ground,
    /// Index into the scene's boxes.
    Box(usize),
}

/// The returns of all sweeps, key sweep first.
#[derive(Clone, Debug, PartialEq)]
pub struct LidarScan {
    /// `[N, 5]` rows `x, y, z, intensity, time_lag` in the ego frame.
    pub points: Vec<f32>,
    /// What each point hit.
    pub targets: Vec<Target>,
    /// Which sweep each point belongs to (0: the key sweep).
    pub sweeps: Vec<u16>,
}

impl LidarScan {
    pub fn len(&self) -> usize {
        self.targets.len()
    }
    pub fn is_empty(&self) -> bool {
        self.targets.is_empty()
    }
}

/// A 64-bit hash of a key (one SplitMix64 step of the shared generator).
fn hash(key: u64) -> u64 {
    Rng::new(key).next_u64()
}

fn unit(bits: u64) -> f64 {
    (bits >> 11) as f64 / (1u64 << 53) as f64
}

/// The azimuth interval a box covers seen from `origin`: `(centre, half width)` in radians, or
/// `None` when the origin is inside the box's footprint (every azimuth may hit it).
fn azimuth_span(corners: &[[f64; 3]; 8], origin: [f64; 3]) -> Option<(f64, f64)> {
    let angle = |p: &[f64; 3]| (p[1] - origin[1]).atan2(p[0] - origin[0]);
    let mid = {
        let (sx, sy) = corners[..4].iter().fold((0.0, 0.0), |(x, y), p| (x + p[0], y + p[1]));
        (sy / 4.0 - origin[1]).atan2(sx / 4.0 - origin[0])
    };
    let mut half: f64 = 0.0;
    for p in &corners[..4] {
        let d = wrap(angle(p) - mid);
        half = half.max(d.abs());
    }
    // A footprint around the origin subtends more than half a turn from its centre direction.
    (half < 0.5 * PI).then_some((mid, half + 1e-3))
}

/// An angle wrapped to `(-pi, pi]`.
fn wrap(a: f64) -> f64 {
    let mut a = a % (2.0 * PI);
    if a > PI {
        a -= 2.0 * PI
    } else if a <= -PI {
        a += 2.0 * PI
    }
    a
}

/// Scans `scene` with `params`; `seed` drives the noise and the sweep phases.
pub fn scan(scene: &Scene, params: &LidarParams, seed: u64) -> LidarScan {
    let per_sweep = parallel_map(params.sweeps, |k| scan_sweep(scene, params, seed, k));
    let mut out = LidarScan { points: Vec::new(), targets: Vec::new(), sweeps: Vec::new() };
    for (k, (points, targets)) in per_sweep.into_iter().enumerate() {
        out.points.extend_from_slice(&points);
        out.sweeps.extend(std::iter::repeat_n(k as u16, targets.len()));
        out.targets.extend_from_slice(&targets);
    }
    out
}

fn scan_sweep(scene: &Scene, params: &LidarParams, seed: u64, sweep: usize) -> (Vec<f32>, Vec<Target>) {
    let lag = sweep as f64 * params.sweep_interval;
    let boxes = scene.at_time(-lag).boxes;
    let o = params.origin;
    let rays: Vec<RayBox> = boxes.iter().map(RayBox::new).collect();
    let spans: Vec<Option<(f64, f64)>> = boxes.iter().map(|b| azimuth_span(&b.corners(), o)).collect();
    let sweep_key = hash(seed ^ 0x5EED_0000_0000_0000 ^ ((sweep as u64) << 48));
    let step = 2.0 * PI / params.azimuth_steps.max(1) as f64;
    let phase = unit(hash(sweep_key)) * step;
    let [e0, e1] = params.elevation_deg.map(f64::to_radians);
    let beam_elevation =
        |b: usize| if params.beams > 1 { e0 + (e1 - e0) * b as f64 / (params.beams - 1) as f64 } else { e0 };
    let mut points = Vec::new();
    let mut targets = Vec::new();
    let mut candidates = Vec::with_capacity(rays.len());
    for a in 0..params.azimuth_steps {
        let az = phase + step * a as f64;
        candidates.clear();
        candidates.extend((0..rays.len()).filter(|&i| spans[i].is_none_or(|(mid, half)| wrap(az - mid).abs() <= half)));
        let (saz, caz) = az.sin_cos();
        for beam in 0..params.beams {
            let (sel, cel) = beam_elevation(beam).sin_cos();
            let dir = [cel * caz, cel * saz, sel];
            let mut best_t = params.max_range;
            let mut best: Option<(Target, [f64; 3])> = None;
            if dir[2] < 0.0 {
                let t = (GROUND_Z - o[2]) / dir[2];
                if t < best_t {
                    best_t = t;
                    best = Some((Target::Ground, [0.0, 0.0, 1.0]));
                }
            }
            for &i in &candidates {
                if let Some(hit) = rays[i].intersect(o, dir) {
                    if hit.t < best_t {
                        best_t = hit.t;
                        best = Some((Target::Box(i), hit.normal));
                    }
                }
            }
            let Some((target, normal)) = best else { continue };
            let key = hash(sweep_key ^ ((beam as u64) << 32) ^ a as u64);
            let (u1, u2, u3) = (unit(hash(key ^ 1)), unit(hash(key ^ 2)), unit(hash(key ^ 3)));
            // Box-Muller; 1 - u1 lies in (0, 1].
            let gauss = (-2.0 * (1.0 - u1).ln()).sqrt() * (2.0 * PI * u2).cos();
            let t = best_t + params.range_noise * gauss;
            let reflectivity = match target {
                Target::Ground => GROUND_REFLECTIVITY,
                Target::Box(i) => super::scene::class_info(&boxes[i].label).map_or(30.0, |c| c.reflectivity),
            };
            let cos_incidence = -(normal[0] * dir[0] + normal[1] * dir[1] + normal[2] * dir[2]);
            let intensity = (reflectivity * cos_incidence.abs() * (0.9 + 0.2 * u3)).round().clamp(0.0, 255.0);
            points.extend_from_slice(&[
                (o[0] + t * dir[0]) as f32,
                (o[1] + t * dir[1]) as f32,
                (o[2] + t * dir[2]) as f32,
                intensity as f32,
                lag as f32,
            ]);
            targets.push(target);
        }
    }
    (points, targets)
}
