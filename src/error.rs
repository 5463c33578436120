//! One error type for the whole library: every variant names the file, field, shape or operation involved.

use std::path::{Path, PathBuf};

/// Everything the library can fail with. User input never panics; it ends up here. Non-exhaustive, so that a new
/// variant is not a breaking change: code outside the crate that matches on it keeps a wildcard arm.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// Reading or writing a file failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What the OS said.
        #[source]
        source: std::io::Error,
    },
    /// A file's contents are malformed: the file and the field (or line/element) that is wrong.
    #[error("{}: {field}: {msg}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// The field, key, element or line that is wrong.
        field: String,
        /// What is wrong with it.
        msg: String,
    },
    /// A value handed to the library is invalid (K with zeros, a non-orthonormal R, a pose behind the camera...).
    #[error("invalid {what}: {msg}")]
    Invalid {
        /// Which value.
        what: String,
        /// Why it is invalid.
        msg: String,
    },
    /// A tensor or array has the wrong shape.
    #[error("shape mismatch for {what}: expected {expected:?}, got {got:?}")]
    Shape {
        /// Which tensor.
        what: String,
        /// The shape required.
        expected: Vec<usize>,
        /// The shape found.
        got: Vec<usize>,
    },
    /// No usable GPU adapter (with the fix spelled out).
    #[error("no GPU adapter: {0}")]
    NoAdapter(String),
    /// Another error of the library, with what was being done when it happened (the source is kept, not
    /// flattened to text, so callers can still match on it).
    #[error("{what}: {source}")]
    Context {
        /// What was being done (e.g. "detection 3 member 1").
        what: String,
        /// The error.
        #[source]
        source: Box<Error>,
    },
    /// A GPU operation failed (device request, buffer mapping, validation).
    #[error("GPU {op}: {msg}")]
    Gpu {
        /// The operation.
        op: String,
        /// What went wrong.
        msg: String,
    },
}

/// The library's result type.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    /// A malformed-file error.
    pub fn parse(path: impl AsRef<Path>, field: impl Into<String>, msg: impl Into<String>) -> Self {
        Error::Parse { path: path.as_ref().to_path_buf(), field: field.into(), msg: msg.into() }
    }
    /// An invalid-value error.
    pub fn invalid(what: impl Into<String>, msg: impl Into<String>) -> Self {
        Error::Invalid { what: what.into(), msg: msg.into() }
    }
    /// An I/O error on `path`.
    pub fn io(path: impl AsRef<Path>, source: std::io::Error) -> Self {
        Error::Io { path: path.as_ref().to_path_buf(), source }
    }
    /// A shape error.
    pub fn shape(what: impl Into<String>, expected: &[usize], got: &[usize]) -> Self {
        Error::Shape { what: what.into(), expected: expected.to_vec(), got: got.to_vec() }
    }
    /// This error with what was being done when it happened.
    pub fn context(self, what: impl Into<String>) -> Self {
        Error::Context { what: what.into(), source: Box::new(self) }
    }
    /// The innermost error under any [`Error::Context`] layers.
    pub fn root(&self) -> &Error {
        match self {
            Error::Context { source, .. } => source.root(),
            e => e,
        }
    }
    /// A GPU error.
    pub fn gpu(op: impl Into<String>, msg: impl Into<String>) -> Self {
        Error::Gpu { op: op.into(), msg: msg.into() }
    }
}
