//! Plain data shared by the operators ([`crate::ops`]), their CPU twins ([`crate::reference`]) and the
//! model: descriptors of what an operator computes, activations, the reports of a frame, host-side
//! parameters, images, tolerances and the deterministic random numbers. Nothing here touches the GPU.

pub mod act;
pub mod batch_norm;
pub mod bev_pool;
pub mod box_decode;
pub mod conv2d;
pub mod dcnv3;
pub mod depth_noise;
pub mod image;
pub mod mamba;
pub mod params;
pub mod report;
pub mod rng;
pub mod svdb_dilate;
pub mod tol;
pub mod voxelize;

pub use act::{Act, BinaryOp};
pub use image::{RgbImage, RgbView};
pub use rng::Rng;
pub use tol::Tol;
