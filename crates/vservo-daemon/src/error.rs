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
    /// An HTTP endpoint (`service.metrics-listen`, `service.web-listen`) cannot listen.
    #[error("`{key}` = {addr:?}: cannot listen: {source}")]
    Listen {
        /// The dotted key.
        key: &'static str,
        /// The address.
        addr: String,
        /// The underlying error.
        source: std::io::Error,
    },
    /// Another daemon already listens on the control socket.
    #[error("{}: another vservo daemon is listening on this control socket", .0.display())]
    SocketInUse(PathBuf),
    /// A telemetry file that is not what `crate::telemetry` writes.
    #[error("{}:{line}: {what}", .path.display())]
    Telemetry {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: usize,
        /// What is wrong.
        what: String,
    },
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
    /// The link's key file may be read or written by group or others (the binary maps this to
    /// exit code 77, `EX_NOPERM`, as ssh refuses such a private key).
    #[error(
        "`link.key-file` = {path:?} has mode {mode:04o}: a key file must be readable by its owner \
         only (chmod 600 {path})"
    )]
    KeyFileMode {
        /// The file.
        path: String,
        /// Its permission bits.
        mode: u32,
    },
    /// Another secret file (`service.web-token-file`) may be read or written by others (exit
    /// 77 too); its owner and group may read it.
    #[error(
        "`{key}` = {path:?} has mode {mode:04o}: others must not read or write it (chmod 640 \
         {path})"
    )]
    SecretFileMode {
        /// The dotted key.
        key: String,
        /// The file.
        path: String,
        /// Its permission bits.
        mode: u32,
    },
    /// The link's key file cannot be read or does not hold a key.
    #[error("`{key}`: {message}")]
    KeyFile {
        /// The dotted key.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// Valid keys that together are unsafe: the rule they break.
    #[error("rule {rule}: {detail}")]
    Rule {
        /// The rule's name, e.g. `lambda-times-camera-period-stable`.
        rule: String,
        /// The values and the bound.
        detail: String,
    },
    /// A file named by a key exists but cannot be used: not readable, not what the key needs
    /// (a calibration without its image size, a mask of the wrong size).
    #[error("`{key}` = {path:?}: {message}")]
    BadFile {
        /// The dotted key.
        key: String,
        /// The path as given.
        path: String,
        /// What is wrong.
        message: String,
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
