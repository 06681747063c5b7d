//! The one error type of the crate: every fallible call returns `Result<T>`.

/// What went wrong, with enough context to act on it.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    #[error(
        "no usable GPU adapter{0}. On Debian/Ubuntu, Mesa's CPU Vulkan driver (lavapipe) provides one: \
         `sudo apt-get update && sudo apt-get install -y mesa-vulkan-drivers`"
    )]
    NoAdapter(String),
    #[error("could not open the GPU device: {0}")]
    Device(String),
    #[error("{op}: {msg}")]
    Shape { op: &'static str, msg: String },
    #[error("{op}: {msg} exceeds the adapter's limit {limit} ({name})")]
    Limit { op: &'static str, msg: String, name: &'static str, limit: u64 },
    #[error("GPU error while {context}: {message}")]
    Gpu { context: String, message: String },
    #[error("invalid argument: {0}")]
    Invalid(String),
    /// An invalid or inconsistent model configuration; the message names the fields.
    #[error("invalid config: {0}")]
    Config(String),
    /// A weights file that does not match the config: every problem found, at once.
    #[error("{0}")]
    Weights(Box<crate::model::weights::WeightsReport>),
    /// A dataset or results file that cannot be used (missing, malformed, inconsistent): the message names the
    /// file and what is wrong.
    #[error("{0}")]
    Data(String),
}

pub type Result<T> = std::result::Result<T, Error>;

/// Shorthand for a shape error in operator `op`.
pub(crate) fn shape_err<T>(op: &'static str, msg: impl Into<String>) -> Result<T> {
    Err(Error::Shape { op, msg: msg.into() })
}
