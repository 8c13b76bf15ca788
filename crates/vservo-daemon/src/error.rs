//! The daemon's error type.

use std::path::PathBuf;

/// Everything that can stop the daemon from starting or running.
///
/// Configuration problems are [`DaemonError::Config`] (the binary maps them to exit code 78,
/// `EX_CONFIG`); the other variants are operational.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DaemonError {
    /// The configuration is invalid: a key is out of range, unknown, or names a missing file.
    #[error("{0}")]
    Config(#[from] ConfigError),
    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The reference trajectory could not be loaded.
    #[error("reference: {0}")]
    Reference(#[from] vservo_reference::ReferenceError),
    /// The registration engine refused a setting or an image.
    #[error("vision: {0}")]
    Vision(#[from] vservo_vision::VisionError),
    /// A control-law parameter was refused.
    #[error("control: {0}")]
    Control(#[from] vservo_control::ControlError),
    /// The camera could not be opened or read.
    #[error("camera: {0}")]
    Camera(String),
    /// A thread could not be started.
    #[error("cannot start the {name} thread: {source}")]
    Thread {
        /// Which thread.
        name: &'static str,
        /// The underlying error.
        source: std::io::Error,
    },
    /// Another daemon already listens on the control socket.
    #[error("{}: another vservo daemon is listening on this control socket", .0.display())]
    SocketInUse(PathBuf),
    /// A daemon thread ended with a panic.
    #[error("the {0} thread panicked")]
    Panicked(&'static str),
}

/// A configuration error, naming the key and, for a value out of range, the allowed range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{path}: {message}")]
    Read {
        /// The file.
        path: String,
        /// What went wrong.
        message: String,
    },
    /// The TOML is malformed, has an unknown key, or a value of the wrong type.
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: String,
        /// The parser's message (names the key and the line).
        message: String,
    },
    /// A value is outside its allowed range.
    #[error("`{key}` = {value} is out of range: allowed {range}")]
    OutOfRange {
        /// The dotted key, e.g. `control.lambda`.
        key: String,
        /// The value found.
        value: String,
        /// The allowed range, e.g. `[0, 100] 1/s`.
        range: String,
    },
    /// A key is required by another setting but missing.
    #[error("`{key}` is required {because}")]
    Missing {
        /// The dotted key.
        key: String,
        /// Why it is needed.
        because: String,
    },
    /// A file or device named by a key does not exist.
    #[error("`{key}` = {path:?}: no such file or directory")]
    NoSuchFile {
        /// The dotted key.
        key: String,
        /// The path as resolved.
        path: String,
    },
}
