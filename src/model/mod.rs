//! The model: its configuration ([`config`]) and its weights ([`weights`]: the table of every tensor
//! the engine reads and the safetensors loader); blocks composed of ops that load official keys from
//! any [`params::Params`] source ([`basic_block`], [`camera`], [`detector`] (the whole graph), [`head`], [`mamba`], [`mm_dcn`], [`sbdb`],
//! [`sparse_encoder`], [`svdb`]).

pub mod basic_block;
pub mod camera;
pub mod config;
pub mod corruption;
pub mod detector;
pub mod dump;
pub mod head;
pub mod mamba;
pub mod mm_dcn;
pub mod params;
pub mod profile;
pub use crate::types::report;
pub mod sbdb;
pub mod sparse_encoder;
pub mod stage;
pub mod svdb;
pub mod tiny;
pub mod weights;

pub use config::{Config, Derived};
pub use weights::{BnParams, Layout, LnParams, TensorSpec, WeightRef, Weights, WeightsReport};
