//! The paper's robustness protocol (its Table 4: "depth random noise, depth one-hot noise (BEVDepth)
//! and spatial misalignment (Dong et al. 2023)" introduced at inference) as explicit, seeded,
//! deterministic options of the detector ([`crate::model::detector::Detector::set_corruption`]).
//! Off (`None`, or a [`Corruption`] with neither part) the detector runs exactly its clean kernels.
//!
//! **Depth noise** acts on `img.depth_prob` after the softmax, before the lift-splat, on the GPU inside
//! the frame's one submission (`ops::depth_noise`, CPU twin `reference::depth_noise`): for a seeded
//! random share `fraction` of the pixels (every camera, every feature-map pixel), the pixel's whole
//! depth distribution is replaced by
//! - [`DepthNoiseMode::OneHot`]: a one-hot at a uniformly random bin, or
//! - [`DepthNoiseMode::Random`]: a random distribution (independent uniform (0, 1] values per bin over
//!   their sum).
//!
//! Neither the BEVDilation paper nor its code (gwenzhang/BEVDilation has no corruption code) states
//! the parameters; BEVDepth's analysis replaces the predicted depth with a random tensor and encodes
//! depth as one-hot bins. Our choice, documented here and in docs/robustness.md: replacement (not added noise) of
//! the whole distribution, default share 1.0 (every pixel, as BEVDepth's random-depth experiment), a
//! fresh draw per frame.
//!
//! **Spatial misalignment** perturbs each camera's camera→ego transform (`sensor2ego`), host side,
//! per frame and camera, then the rig is rebuilt from it ([`Corruption::misalign_rig`]):
//! - [`MisalignNoise::Benchmark`] is Dong et al.'s `spatial_alignment_noise` (thu-ml/3D_Corruptions_AD,
//!   `LiDAR_corruptions.py`): i.i.d. Gaussian noise added to the nine entries of the 3x3 rotation block,
//!   sigma `[0.002, 0.004, 0.006, 0.008, 0.010][severity-1] * 2`, and to the translation, sigma
//!   `[0.02, 0.04, 0.06, 0.08, 0.10][severity-1] * 2` m (the rotation block is not re-orthonormalised,
//!   as there). Default severity 5, the level BEVFusion-style misalignment tests apply (GraphBEV,
//!   ContrastAlign). Dong et al. apply it to the LiDAR→camera calibration; with the LiDAR in the ego
//!   frame ours is its inverse, of the same size.
//! - [`MisalignNoise::Rigid`]: an exact rigid error of stated size, for sweeps: a rotation by
//!   `angle_deg` about a uniformly random axis and a shift of `translation_m` in a uniformly random
//!   direction, both in the camera's frame (`sensor2ego' = sensor2ego * [R | t]`).
//!
//! Where it applies: a misaligned camera is one whose believed calibration is wrong, so the perturbed
//! transform is used wherever the calibration enters: the LSS lift and the head's image sampling
//! (`sensor2keyego`, which inherits the perturbation) and, by default, the LiDAR depth maps too (Dong et
//! al.'s BEVFusion pipeline perturbs `lidar2image`, which BEVFusion uses for exactly that depth
//! projection; GraphBEV perturbs both `lidar2image` and `camera2lidar`). [`Misalignment::depth_maps`]
//! `= false` keeps the depth maps on the true calibration.
//!
//! Seeds: every random draw derives from [`Corruption::seed`], the frame index (frames since
//! `set_corruption`, in the order they are run) and what it is for, so a run is reproducible.

use crate::calib::{inverse_affine, mul4, CameraCalib, Mat4};
use crate::error::{Error, Result};
use crate::model::camera::CameraRig;
pub use crate::ops::depth_noise::DepthNoiseMode;
use crate::types::Rng;

/// Dong et al.'s rotation-entry sigma per severity 1..=5 (before their factor 2).
const BENCH_ROT: [f64; 5] = [0.002, 0.004, 0.006, 0.008, 0.010];
/// Dong et al.'s translation sigma (m) per severity 1..=5 (before their factor 2).
const BENCH_TRANS: [f64; 5] = [0.02, 0.04, 0.06, 0.08, 0.10];
/// The protocol's default misalignment severity.
pub const DEFAULT_SEVERITY: u8 = 5;

/// The depth-distribution corruption.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthNoise {
    pub mode: DepthNoiseMode,
    /// The share of pixels whose distribution is replaced, in [0, 1].
    pub fraction: f64,
}

impl DepthNoise {
    /// The protocol's default: every pixel.
    pub fn new(mode: DepthNoiseMode) -> DepthNoise {
        DepthNoise { mode, fraction: 1.0 }
    }
}

/// The size of a calibration error.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MisalignNoise {
    /// Dong et al.'s additive Gaussian noise at severity 1..=5.
    Benchmark { severity: u8 },
    /// A rigid error of exactly this rotation angle (degrees) and translation (m).
    Rigid { angle_deg: f64, translation_m: f64 },
}

/// The spatial-misalignment corruption.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Misalignment {
    pub noise: MisalignNoise,
    /// Whether the LiDAR depth maps use the perturbed calibration too (default) or the true one.
    pub depth_maps: bool,
}

impl Misalignment {
    /// The protocol's default: Dong et al. at severity 5, everywhere the calibration enters.
    pub fn benchmark(severity: u8) -> Misalignment {
        Misalignment { noise: MisalignNoise::Benchmark { severity }, depth_maps: true }
    }

    /// `(rotation-entry sigma, translation sigma in m)` of a benchmark severity.
    pub fn benchmark_sigmas(severity: u8) -> Result<(f64, f64)> {
        match severity {
            1..=5 => Ok((BENCH_ROT[severity as usize - 1] * 2.0, BENCH_TRANS[severity as usize - 1] * 2.0)),
            _ => Err(Error::Invalid(format!("misalignment severity {severity}: Dong et al. define 1 to 5"))),
        }
    }
}

/// Which corruptions run, and the seed of their random draws.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Corruption {
    pub depth_noise: Option<DepthNoise>,
    pub misalignment: Option<Misalignment>,
    pub seed: u64,
}

/// What a random stream is for (part of its key).
#[derive(Clone, Copy)]
enum Purpose {
    DepthNoise = 1,
    Misalignment = 2,
}

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// A standard normal draw (Box-Muller on two 53-bit uniforms, the first kept away from 0).
fn normal(rng: &mut Rng) -> f64 {
    let u1 = ((rng.next_u64() >> 11) + 1) as f64 / (1u64 << 53) as f64;
    let u2 = (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}

/// A uniformly random unit vector (normalised Gaussian triple).
fn unit_vector(rng: &mut Rng) -> [f64; 3] {
    loop {
        let v = [normal(rng), normal(rng), normal(rng)];
        let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        if n > 1e-9 {
            return v.map(|x| x / n);
        }
    }
}

/// The rotation by `angle` (radians) about the unit `axis` (Rodrigues).
pub fn axis_angle(axis: [f64; 3], angle: f64) -> [[f64; 3]; 3] {
    let (s, c) = angle.sin_cos();
    let [x, y, z] = axis;
    let t = 1.0 - c;
    [
        [c + x * x * t, x * y * t - z * s, x * z * t + y * s],
        [y * x * t + z * s, c + y * y * t, y * z * t - x * s],
        [z * x * t - y * s, z * y * t + x * s, c + z * z * t],
    ]
}

impl Corruption {
    /// No corruption at all (what `None` means too).
    pub fn is_off(&self) -> bool {
        self.depth_noise.is_none() && self.misalignment.is_none()
    }

    /// Checks the parameters: a share in [0, 1], a severity 1..=5, a finite angle and translation.
    pub fn validate(&self) -> Result<()> {
        if let Some(d) = &self.depth_noise {
            if !(0.0..=1.0).contains(&d.fraction) {
                return Err(Error::Invalid(format!(
                    "depth noise: the share of pixels {} is not in [0, 1]",
                    d.fraction
                )));
            }
        }
        match self.misalignment.map(|m| m.noise) {
            Some(MisalignNoise::Benchmark { severity }) => {
                Misalignment::benchmark_sigmas(severity)?;
            }
            Some(MisalignNoise::Rigid { angle_deg, translation_m })
                if !angle_deg.is_finite() || !translation_m.is_finite() || translation_m < 0.0 =>
            {
                return Err(Error::Invalid(format!(
                    "misalignment: angle {angle_deg} deg and translation {translation_m} m must be finite (translation >= 0)"
                )));
            }
            _ => {}
        }
        Ok(())
    }

    fn stream(&self, purpose: Purpose, frame: u64, camera: u64) -> Rng {
        Rng::new(splitmix(splitmix(splitmix(self.seed ^ purpose as u64) ^ frame) ^ camera))
    }

    /// The two seed words of frame `frame`'s depth noise (what the shader reads).
    pub fn frame_seed(&self, frame: u64) -> [u32; 2] {
        let v = self.stream(Purpose::DepthNoise, frame, 0).next_u64();
        [v as u32, (v >> 32) as u32]
    }

    /// Per camera, the perturbation `D` of frame `frame` in the camera's frame: the misaligned
    /// camera→ego transform is `sensor2ego * D`. Identity without misalignment.
    pub fn misalignment_deltas(&self, own: &[CameraCalib], frame: u64) -> Result<Vec<Mat4>> {
        let identity: Mat4 = std::array::from_fn(|r| std::array::from_fn(|c| if r == c { 1.0 } else { 0.0 }));
        let Some(m) = self.misalignment else { return Ok(vec![identity; own.len()]) };
        own.iter()
            .enumerate()
            .map(|(i, cam)| {
                let mut rng = self.stream(Purpose::Misalignment, frame, i as u64);
                match m.noise {
                    MisalignNoise::Benchmark { severity } => {
                        let (sr, st) = Misalignment::benchmark_sigmas(severity)?;
                        let mut noisy = cam.sensor2ego;
                        for row in noisy.iter_mut().take(3) {
                            for v in row.iter_mut().take(3) {
                                *v += sr * normal(&mut rng);
                            }
                        }
                        for row in noisy.iter_mut().take(3) {
                            row[3] += st * normal(&mut rng);
                        }
                        Ok(mul4(&inverse_affine(&cam.sensor2ego)?, &noisy))
                    }
                    MisalignNoise::Rigid { angle_deg, translation_m } => {
                        let r = axis_angle(unit_vector(&mut rng), angle_deg.to_radians());
                        let t = unit_vector(&mut rng).map(|v| v * translation_m);
                        let mut d = identity;
                        for row in 0..3 {
                            d[row][..3].copy_from_slice(&r[row]);
                            d[row][3] = t[row];
                        }
                        Ok(d)
                    }
                }
            })
            .collect()
    }

    /// The rig of frame `frame` under the misalignment: every camera's `sensor2keyego` (lift-splat,
    /// head) right-multiplied by its perturbation, and its own `sensor2ego` (depth maps) too unless
    /// [`Misalignment::depth_maps`] is false. The rig itself without misalignment.
    pub fn misalign_rig(&self, rig: &CameraRig, frame: u64) -> Result<CameraRig> {
        let Some(m) = self.misalignment else { return Ok(rig.clone()) };
        let deltas = self.misalignment_deltas(&rig.own, frame)?;
        let apply = |cams: &[CameraCalib]| -> Result<Vec<CameraCalib>> {
            cams.iter()
                .zip(&deltas)
                .enumerate()
                .map(|(i, (c, d))| {
                    let cam = CameraCalib { sensor2ego: mul4(&c.sensor2ego, d), ..*c };
                    cam.validate(&format!("misaligned camera {i}"))?;
                    Ok(cam)
                })
                .collect()
        };
        let keyego = apply(&rig.keyego)?;
        let own = if m.depth_maps { apply(&rig.own)? } else { rig.own.clone() };
        Ok(CameraRig { own, keyego })
    }
}
