//! The one error type of the crate (every fallible call returns `Result<T>`) and the weights report it
//! carries.

use std::fmt;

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
    Weights(Box<WeightsReport>),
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

/// A tensor whose shape differs from the table's.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Misshaped {
    pub key: String,
    pub expected: Vec<usize>,
    pub found: Vec<usize>,
}

/// Everything wrong (and ignored) in a weights source, gathered in one pass.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct WeightsReport {
    /// Where the tensors came from (a file path, or a description).
    pub source: String,
    /// The file could not be read as safetensors at all (nothing else was checked).
    pub fatal: Option<String>,
    /// Expected tensors absent from the file: `(key, expected shape)`.
    pub missing: Vec<(String, Vec<usize>)>,
    /// Tensors the engine does not know (and that are not training-only): `(key, shape, dtype)`.
    pub unexpected: Vec<(String, Vec<usize>, String)>,
    pub misshaped: Vec<Misshaped>,
    /// Expected tensors stored with a dtype other than F32/F16/BF16: `(key, dtype)`.
    pub unsupported_dtype: Vec<(String, String)>,
    /// Tensors whose bytes lie (partly) past the end of the file: `(key, begin, end, available)`.
    pub truncated: Vec<(String, usize, usize, usize)>,
    /// Header entries that are not valid safetensors: `(key, why)`.
    pub malformed: Vec<(String, String)>,
    /// Expected tensors holding NaN or ±Inf: `(key, how many)`.
    pub non_finite: Vec<(String, usize)>,
    /// Training-only entries present and ignored (`*.num_batches_tracked`, `auxiliary_heads.*`).
    pub ignored: Vec<String>,
    /// Entries skipped because their key lacks the requested prefix (not weights).
    pub outside_prefix: usize,
    /// When the missing keys are found under a common prefix (`weights/`, `module.`): that prefix.
    pub prefix_hint: Option<String>,
}

impl WeightsReport {
    pub fn problems(&self) -> usize {
        self.fatal.is_some() as usize
            + self.missing.len()
            + self.unexpected.len()
            + self.misshaped.len()
            + self.unsupported_dtype.len()
            + self.truncated.len()
            + self.malformed.len()
            + self.non_finite.len()
    }
    pub fn is_ok(&self) -> bool {
        self.problems() == 0
    }
    /// One line on what was ignored: the `num_batches_tracked` count and every other key by name.
    pub fn ignored_summary(&self) -> String {
        let nbt = self.ignored.iter().filter(|k| k.ends_with(".num_batches_tracked")).count();
        let others: Vec<&str> =
            self.ignored.iter().filter(|k| !k.ends_with(".num_batches_tracked")).map(|s| s.as_str()).collect();
        let mut s = format!("{} training-only entries ignored: {nbt} `*.num_batches_tracked`", self.ignored.len());
        if !others.is_empty() {
            s.push_str(&format!(", {}", others.join(", ")));
        }
        s
    }
}

impl fmt::Display for WeightsReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let n = self.problems();
        write!(f, "weights `{}`: ", self.source)?;
        if n == 0 {
            write!(f, "no problems")?;
        } else {
            write!(f, "{n} problem{}", if n == 1 { "" } else { "s" })?;
        }
        if let Some(msg) = &self.fatal {
            write!(f, "\n  unreadable: {msg}")?;
        }
        let section = |f: &mut fmt::Formatter<'_>, title: &str, lines: Vec<String>| -> fmt::Result {
            if !lines.is_empty() {
                write!(f, "\n  {title} ({}):", lines.len())?;
                for l in lines {
                    write!(f, "\n    {l}")?;
                }
            }
            Ok(())
        };
        section(f, "missing", self.missing.iter().map(|(k, s)| format!("{k} {}", shape_str(s))).collect())?;
        section(
            f,
            "misshaped",
            self.misshaped
                .iter()
                .map(|m| format!("{}: expected {}, found {}", m.key, shape_str(&m.expected), shape_str(&m.found)))
                .collect(),
        )?;
        section(
            f,
            "unexpected",
            self.unexpected.iter().map(|(k, s, d)| format!("{k} {} {d}", shape_str(s))).collect(),
        )?;
        section(
            f,
            "unsupported dtype",
            self.unsupported_dtype.iter().map(|(k, d)| format!("{k}: {d} (accepted: F32, F16, BF16)")).collect(),
        )?;
        section(
            f,
            "truncated",
            self.truncated
                .iter()
                .map(|(k, b, e, n)| format!("{k}: bytes [{b}, {e}) of the data section, which has only {n}"))
                .collect(),
        )?;
        section(f, "malformed", self.malformed.iter().map(|(k, why)| format!("{k}: {why}")).collect())?;
        section(f, "non-finite", self.non_finite.iter().map(|(k, n)| format!("{k}: {n} NaN/Inf values")).collect())?;
        if !self.ignored.is_empty() {
            write!(f, "\n  {}", self.ignored_summary())?;
        }
        if let Some(p) = &self.prefix_hint {
            write!(
                f,
                "\n  hint: the missing keys are present with the prefix `{p}`: load with that prefix (--prefix {p})"
            )?;
        }
        if self.outside_prefix > 0 {
            write!(f, "\n  {} entries outside the weights prefix skipped", self.outside_prefix)?;
        }
        Ok(())
    }
}

/// `[8, 3, 3, 3, 5]`, `[]`: the shape notation of the tables.
pub fn shape_str(shape: &[usize]) -> String {
    format!("[{}]", shape.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", "))
}
