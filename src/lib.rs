//! bevdilation: the BEVDilation LiDAR–camera 3D object detector on any GPU through wgpu, every operator
//! a WGSL compute shader checked against a plain-Rust CPU twin.
//!
//! One call builds a [`Detector`] from a config and its weights; each frame (from disk, [`FrameData`],
//! or from memory, [`Frame`]) brings its points, 8-bit camera images and calibration, and comes back
//! as named 3-D boxes ([`Box3d`]) with a [`FrameReport`]. On the tiny model built into the crate and a
//! synthetic frame:
//!
//! ```
//! use bevdilation::{synth, Detector, DetectorOptions};
//!
//! let mut detector = Detector::tiny(DetectorOptions::default())?;
//! let (frame, _truth) = synth::scene_frame(detector.config(), 0)?;
//! let out = detector.detect(&frame)?;
//! for b in out.scoring_at_least(0.3) {
//!     println!("{} {:?} at {:?}, yaw {:+.2}", b.label, b.score, b.center, b.yaw);
//! }
//! # assert!(!out.boxes.is_empty());
//! # Ok::<(), bevdilation::Error>(())
//! ```
//!
//! [`Detector::from_files`] loads a config (`configs/*.json`) and a safetensors weights file instead.
//!
//! Layers, bottom up: [`gpu`] (adapter, tensors, pipelines, recording, timing), [`ops`] (one typed
//! launcher per WGSL shader), [`reference`](mod@reference) (the CPU twins every shader is tested against), [`model`]
//! (the blocks and the whole [`Detector`]), then frames, detections, evaluation and the CLI.

pub mod bev_png;
pub mod box3d;
pub mod box_projection;
pub mod calib;
pub mod camera_png;
pub mod checks;
pub mod detections;
pub mod error;
pub mod eval;
pub mod files;
pub mod frame;
pub mod gpu;
pub mod model;
pub mod nuscenes;
pub mod ops;
pub mod reference;
pub mod synth;
pub use model::tiny;
pub mod types;

pub use box3d::Box3d;
pub use calib::{Mat3, Mat4};
pub use error::{Error, Result};
pub use frame::{FrameData, RgbImage, RgbView};
pub use gpu::{DType, Gpu, GpuOptions, Kernel, Tensor};
pub use model::detector::{CameraImage, Detector, DetectorOptions, Frame, FrameOutput, FrameTiming};
pub use model::report::FrameReport;
pub use model::{Config, Weights};
