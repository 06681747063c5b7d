//! The tiny model built into the crate: the tiny config (`configs/bevdilation-tiny.json`: two cameras,
//! a 25.6 m square around the ego) with its weights trained on the crate's synthetic scenes
//! (`configs/bevdilation-tiny-synth.safetensors`). It runs everywhere in about a second a frame, so
//! the examples, the doctests and `bevdilation demo` use it; it detects the synthetic scenes'
//! objects ([`crate::synth`]), not real-world ones.

use super::{Config, Weights};
use crate::error::Result;

/// The tiny config's JSON text.
pub const CONFIG_JSON: &str = include_str!("../../configs/bevdilation-tiny.json");
/// The tiny config's trained weights: a safetensors file.
pub static WEIGHTS: &[u8] = include_bytes!("../../configs/bevdilation-tiny-synth.safetensors");
/// The name the built-in weights carry in messages.
pub const WEIGHTS_NAME: &str = "configs/bevdilation-tiny-synth.safetensors (built in)";

/// The tiny config, parsed and validated.
pub fn config() -> Result<Config> {
    Config::from_json(CONFIG_JSON)
}

/// The built-in trained weights for [`config`], checked against it.
pub fn weights(cfg: &Config) -> Result<Weights> {
    Weights::from_static(WEIGHTS, WEIGHTS_NAME, cfg)
}
