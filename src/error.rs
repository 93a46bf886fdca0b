//! The library's one error type.
//!
//! Every failure that a user can cause (a bad file, a wrong argument) is an [`Error`] that
//! names the file and the cause in one line; the binary prints `gtex: error: <Display>` and exits
//! non-zero. Panics are bugs.

use std::path::{Path, PathBuf};

/// What can go wrong in gtex.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The operating system refused a read or write.
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    /// The file is not in the format it claims (bad header, truncated body, impossible values).
    #[error("{}: {msg}", path.display())]
    Format { path: PathBuf, msg: String },
    /// The file's format is recognised but this variant of it is not supported.
    #[error("{}: unsupported: {msg}", path.display())]
    Unsupported { path: PathBuf, msg: String },
    /// Data that parsed but breaks an invariant (e.g. a zero quaternion).
    #[error("{}: invalid data: {msg}", path.display())]
    Invalid { path: PathBuf, msg: String },
    /// A bad argument or an impossible request, not tied to a file.
    #[error("{0}")]
    Usage(String),
}

/// Result alias for the library.
pub type Result<T, E = Error> = std::result::Result<T, E>;

impl Error {
    pub fn io(path: impl AsRef<Path>, source: std::io::Error) -> Self {
        Error::Io { path: path.as_ref().to_path_buf(), source }
    }
    pub fn format(path: impl AsRef<Path>, msg: impl Into<String>) -> Self {
        Error::Format { path: path.as_ref().to_path_buf(), msg: msg.into() }
    }
    pub fn unsupported(path: impl AsRef<Path>, msg: impl Into<String>) -> Self {
        Error::Unsupported { path: path.as_ref().to_path_buf(), msg: msg.into() }
    }
    pub fn invalid(path: impl AsRef<Path>, msg: impl Into<String>) -> Self {
        Error::Invalid { path: path.as_ref().to_path_buf(), msg: msg.into() }
    }
}

/// A format error without a path yet: parsers work on byte slices and the I/O layer attaches
/// the file name (see [`WithPath`]).
#[derive(Debug, Clone, PartialEq)]
pub struct ParseError(pub String);

impl std::fmt::Display for ParseError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// Shorthand for building a [`ParseError`] result.
pub fn bad<T>(msg: impl Into<String>) -> Result<T, ParseError> {
    Err(ParseError(msg.into()))
}

/// Attaches a file path to a path-less parse result.
pub trait WithPath<T> {
    fn at(self, path: &Path) -> Result<T>;
}

impl<T> WithPath<T> for Result<T, ParseError> {
    fn at(self, path: &Path) -> Result<T> {
        self.map_err(|e| Error::format(path, e.0))
    }
}
