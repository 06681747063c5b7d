//! bevdilation: the BEVDilation LiDAR–camera 3D detector on any GPU through wgpu.
//!
//! Layers, bottom up: [`gpu`] (adapter, tensors, pipelines, recording, timing), [`ops`] (one typed
//! launcher per WGSL shader), [`reference`] (the plain-Rust CPU oracle every shader is tested against).

pub mod bev_png;
pub mod box_projection;
pub mod calib;
pub mod camera_png;
pub mod detections;
pub mod error;
pub mod eval;
pub mod frame;
pub mod gpu;
pub mod model;
pub mod nuscenes;
pub mod ops;
pub mod reference;
pub mod synth;

pub use error::{Error, Result};
pub use gpu::{DType, Gpu, GpuOptions, Kernel, Tensor};
