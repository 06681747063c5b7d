//! The model: its configuration ([`config`]) and its weights ([`weights`]: the table of every tensor
//! the engine reads and the safetensors loader).

pub mod camera;
pub mod config;
pub mod weights;

pub use config::{Config, Derived};
pub use weights::{BnParams, Layout, LnParams, TensorSpec, WeightRef, Weights, WeightsReport};
