//! The model: its configuration ([`config`]), its weights ([`weights`]: the table of every tensor
//! the engine reads and the safetensors loader) and the blocks composed of operators ([`mamba`]).

pub mod config;
pub mod mamba;
pub mod weights;

pub use config::{Config, Derived};
pub use weights::{BnParams, Layout, LnParams, TensorSpec, WeightRef, Weights, WeightsReport};
