//! The error type of the reference crate.

use std::path::PathBuf;

/// Everything that can go wrong when extracting, saving or loading a reference trajectory.
///
/// Variants carry the path, line or frame index and the numbers that explain the failure, so
/// the one-line message is enough to find the bad input.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ReferenceError {
    /// Reading or writing a file failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A line of a reference file could not be parsed.
    #[error("{}:{line}: {message}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: usize,
        /// What is wrong with it.
        message: String,
    },
    /// A required `# key: value` metadata line is missing from a reference file.
    #[error("{}: metadata line `# {key}: ...` is missing", path.display())]
    MissingMetadata {
        /// The file.
        path: PathBuf,
        /// The missing key.
        key: &'static str,
    },
    /// A reference holds no sample.
    #[error("{}: the reference has no sample", path.display())]
    EmptyReference {
        /// The file (empty when not read from a file).
        path: PathBuf,
    },
    /// A reference's samples are not in strictly increasing time order.
    #[error("sample {index}: time {t} s does not follow {previous} s")]
    TimeNotIncreasing {
        /// 0-based sample index.
        index: usize,
        /// Its time in seconds.
        t: f64,
        /// The previous sample's time in seconds.
        previous: f64,
    },
    /// A frame source holds no frame.
    #[error("{}: no frame found", path.display())]
    NoFrames {
        /// The folder or video.
        path: PathBuf,
    },
    /// A frame could not be decoded.
    #[error("{}: frame {index}: {message}", path.display())]
    BadFrame {
        /// The frame's file (folder input) or the video.
        path: PathBuf,
        /// 0-based frame index.
        index: usize,
        /// What is wrong with it.
        message: String,
    },
    /// A frame's size differs from the first frame's.
    #[error(
        "{}: frame {index} is {width}x{height} but frame 0 is {expected_width}x{expected_height}",
        path.display()
    )]
    FrameSizeMismatch {
        /// The frame's file or the video.
        path: PathBuf,
        /// 0-based frame index.
        index: usize,
        /// Its width in pixels.
        width: usize,
        /// Its height in pixels.
        height: usize,
        /// Width of frame 0.
        expected_width: usize,
        /// Height of frame 0.
        expected_height: usize,
    },
    /// A frame is smaller than the registration size, so it cannot be centre-cropped.
    #[error(
        "{}: frame {index} is {width}x{height}, smaller than the {size}x{size} registration size",
        path.display()
    )]
    FrameTooSmall {
        /// The frame's file or the video.
        path: PathBuf,
        /// 0-based frame index.
        index: usize,
        /// Its width in pixels.
        width: usize,
        /// Its height in pixels.
        height: usize,
        /// The registration size in pixels.
        size: usize,
    },
    /// A Y4M stream is malformed or truncated.
    #[error("{}: {message}", path.display())]
    Y4m {
        /// The video.
        path: PathBuf,
        /// What is wrong (names the frame when a frame is truncated).
        message: String,
    },
    /// The `ffmpeg` (or `ffprobe`) program could not be started.
    #[error(
        "{}: cannot decode this video: `{program}` is not installed or not runnable ({source}); install ffmpeg or convert the video to Y4M or a folder of frames",
        path.display()
    )]
    FfmpegMissing {
        /// The video.
        path: PathBuf,
        /// The program that failed to start.
        program: &'static str,
        /// The underlying error.
        source: std::io::Error,
    },
    /// `ffmpeg` rejected the file or failed while decoding.
    #[error("{}: ffmpeg failed: {message}", path.display())]
    Ffmpeg {
        /// The video.
        path: PathBuf,
        /// ffmpeg's last line of diagnostics or the exit status.
        message: String,
    },
    /// A frame could not be registered even against the last relay (peak below the floor).
    #[error(
        "{}: frame {index}: cannot be registered (POC peak {peak:.3} < floor {floor:.3} against relay frame {relay}); use --skip-bad to interpolate it",
        path.display()
    )]
    Unregistrable {
        /// The frame's file or the video (empty when frames were pushed by hand).
        path: PathBuf,
        /// 0-based frame index.
        index: usize,
        /// The best peak reached.
        peak: f64,
        /// The configured floor.
        floor: f64,
        /// The relay frame it was last registered against.
        relay: usize,
    },
    /// The last frames could not be registered, so there is nothing to interpolate towards.
    #[error(
        "frames {first}..={last} cannot be registered and no later good frame follows to interpolate towards"
    )]
    TrailingBadFrames {
        /// First bad frame index.
        first: usize,
        /// Last bad frame index.
        last: usize,
    },
    /// The extraction settings are inconsistent.
    #[error("invalid setting: {what} = {value}")]
    BadConfig {
        /// The offending setting.
        what: &'static str,
        /// Its value.
        value: String,
    },
    /// The calibration does not fit the frames (another image size).
    #[error("{}: frame {index}: {source}", path.display())]
    Calibration {
        /// The frame's file or the video (empty when frames were pushed by hand).
        path: PathBuf,
        /// 0-based frame index.
        index: usize,
        /// The calibration's complaint.
        source: vservo_vision::CalibrationError,
    },
    /// Registration failed for a reason other than a low peak (e.g. a textureless frame).
    #[error("{}: frame {index}: {source}", path.display())]
    Vision {
        /// The frame's file or the video (empty when frames were pushed by hand).
        path: PathBuf,
        /// 0-based frame index.
        index: usize,
        /// The registration error.
        source: vservo_vision::VisionError,
    },
}

impl ReferenceError {
    /// Fills in the file of a frame-level error raised without one (by
    /// [`crate::Extractor::push`], which only knows indices).
    #[must_use]
    pub fn with_path(mut self, file: &std::path::Path) -> Self {
        match &mut self {
            Self::FrameSizeMismatch { path, .. }
            | Self::FrameTooSmall { path, .. }
            | Self::NoFrames { path }
            | Self::Unregistrable { path, .. }
            | Self::Vision { path, .. }
            | Self::Calibration { path, .. }
                if path.as_os_str().is_empty() =>
            {
                *path = file.to_path_buf();
            }
            _ => {}
        }
        self
    }
}
