//! posemble's errors as Python exceptions: files that cannot be read → `OSError` (its `FileNotFoundError` /
//! `PermissionError` subclasses where the OS says so), bad values in arguments or file contents → `ValueError`,
//! the GPU → `posemble.GpuError`; the message is always the library's own (it names the file, field or argument).

use posemble::Error;
use pyo3::exceptions::{
    PyFileNotFoundError, PyIsADirectoryError, PyOSError, PyPermissionError, PyRuntimeError, PyValueError,
};
use pyo3::PyErr;

pyo3::create_exception!(
    _posemble,
    GpuError,
    pyo3::exceptions::PyRuntimeError,
    "A GPU operation failed, or no GPU adapter (Vulkan driver) was found; the message says which and how to fix it."
);

/// The Python exception for a library error, chosen by its innermost cause (under any `Context` layers) and
/// carrying the whole message.
pub fn to_py(e: Error) -> PyErr {
    let msg = e.to_string();
    match e.root() {
        Error::Io { source, .. } => match source.kind() {
            std::io::ErrorKind::NotFound => PyFileNotFoundError::new_err(msg),
            std::io::ErrorKind::PermissionDenied => PyPermissionError::new_err(msg),
            std::io::ErrorKind::IsADirectory => PyIsADirectoryError::new_err(msg),
            _ => PyOSError::new_err(msg),
        },
        Error::Parse { .. } | Error::Invalid { .. } | Error::Shape { .. } => PyValueError::new_err(msg),
        Error::NoAdapter(_) | Error::Gpu { .. } => GpuError::new_err(msg),
        _ => PyRuntimeError::new_err(msg),
    }
}

/// `Result<T, posemble::Error>` → `PyResult<T>`.
pub trait IntoPy<T> {
    /// Maps the error with [`to_py`].
    fn py_err(self) -> pyo3::PyResult<T>;
}

impl<T> IntoPy<T> for posemble::Result<T> {
    fn py_err(self) -> pyo3::PyResult<T> {
        self.map_err(to_py)
    }
}

/// A `ValueError` about argument `name`.
pub fn bad_arg(name: &str, msg: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(format!("{name}: {msg}"))
}
