//! Frame sources: a folder of images, a Y4M file (read natively) or any video `ffmpeg` decodes.

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Stdio};

use crate::ReferenceError;

/// Frame period assumed for a folder of frames, seconds (the paper's 125 ms, §6).
pub const FOLDER_PERIOD_S: f64 = 0.125;

/// One decoded 8-bit gray frame (reused between calls to [`FrameSource::next_frame`]).
#[derive(Debug, Clone, Default)]
pub struct GrayFrame {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Row-major luma, `width * height` bytes.
    pub data: Vec<u8>,
}

impl GrayFrame {
    /// A view for registration.
    ///
    /// # Errors
    /// Never for a frame filled by a source.
    pub fn view(&self) -> Result<vservo_vision::ImageView<'_>, vservo_vision::VisionError> {
        vservo_vision::ImageView::new(self.width, self.height, &self.data)
    }
}

/// A sequence of gray frames from a folder, a Y4M file or ffmpeg. Open with
/// [`FrameSource::open`].
#[derive(Debug)]
pub struct FrameSource {
    path: PathBuf,
    kind: Kind,
    index: usize,
    period_s: Option<f64>,
    len: Option<usize>,
}

#[derive(Debug)]
enum Kind {
    Folder(Vec<PathBuf>),
    Y4m(Y4m),
    Ffmpeg(Ffmpeg),
}

impl FrameSource {
    /// Opens `path`: a folder (its image files sorted by name: PNG, JPEG, PGM/PPM, BMP, TIFF),
    /// a Y4M file (by its `YUV4MPEG2` signature) or anything else through `ffmpeg`.
    ///
    /// # Errors
    /// [`ReferenceError::NoFrames`] for an empty folder, [`ReferenceError::Io`],
    /// [`ReferenceError::Y4m`] for a bad Y4M header, [`ReferenceError::FfmpegMissing`] /
    /// [`ReferenceError::Ffmpeg`] when ffmpeg is absent or rejects the file.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, ReferenceError> {
        let path = path.as_ref().to_path_buf();
        let io = |source| ReferenceError::Io {
            path: path.clone(),
            source,
        };
        let meta = std::fs::metadata(&path).map_err(io)?;
        if meta.is_dir() {
            let mut files: Vec<PathBuf> = std::fs::read_dir(&path)
                .map_err(io)?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.is_file() && is_image_name(p))
                .collect();
            files.sort();
            if files.is_empty() {
                return Err(ReferenceError::NoFrames { path });
            }
            let len = files.len();
            return Ok(Self {
                path,
                kind: Kind::Folder(files),
                index: 0,
                period_s: None,
                len: Some(len),
            });
        }
        let mut file = std::fs::File::open(&path).map_err(io)?;
        let mut magic = [0u8; 10];
        let got = read_up_to(&mut file, &mut magic).map_err(io)?;
        if &magic[..got] == b"YUV4MPEG2 " {
            let y4m = Y4m::open(&path, meta.len())?;
            let period_s = y4m.period_s;
            let len = y4m.frames_hint;
            return Ok(Self {
                path,
                kind: Kind::Y4m(y4m),
                index: 0,
                period_s,
                len,
            });
        }
        let ff = Ffmpeg::open(&path)?;
        let period_s = ff.period_s;
        let len = ff.frames_hint;
        Ok(Self {
            path,
            kind: Kind::Ffmpeg(ff),
            index: 0,
            period_s,
            len,
        })
    }

    /// The folder or file this source reads.
    #[must_use]
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The video's own frame period in seconds, when it states one (Y4M header, ffprobe);
    /// `None` for a folder (use [`FOLDER_PERIOD_S`]).
    #[must_use]
    pub fn period_s(&self) -> Option<f64> {
        self.period_s
    }

    /// Frame `index`'s own time (s, from the first frame) for a video whose container stores
    /// them (through ffmpeg: its pts, so a variable frame rate keeps its real times); `None`
    /// for a folder, a Y4M file (a constant rate) or a frame past the times listed.
    #[must_use]
    pub fn frame_time(&self, index: usize) -> Option<f64> {
        match &self.kind {
            Kind::Ffmpeg(f) => f.times.as_ref()?.get(index).copied(),
            _ => None,
        }
    }

    /// Whether the source has its own frame times ([`FrameSource::frame_time`]).
    #[must_use]
    pub fn has_frame_times(&self) -> bool {
        matches!(&self.kind, Kind::Ffmpeg(f) if f.times.is_some())
    }

    /// Number of frames when known in advance (folder; Y4M and ffmpeg estimate it).
    #[must_use]
    pub fn len_hint(&self) -> Option<usize> {
        self.len
    }

    /// The file of frame `index` for a folder, else the video itself (for error messages).
    #[must_use]
    pub fn frame_path(&self, index: usize) -> &Path {
        match &self.kind {
            Kind::Folder(files) => files.get(index).map_or(&self.path, |p| p.as_path()),
            _ => &self.path,
        }
    }

    /// Decodes the next frame into `frame` (its buffer is reused); `Ok(false)` at the end.
    ///
    /// # Errors
    /// [`ReferenceError::BadFrame`] naming the file and index for an unreadable frame,
    /// [`ReferenceError::Y4m`] for a truncated Y4M, [`ReferenceError::Ffmpeg`] when ffmpeg
    /// fails.
    pub fn next_frame(&mut self, frame: &mut GrayFrame) -> Result<bool, ReferenceError> {
        let index = self.index;
        let more = match &mut self.kind {
            Kind::Folder(files) => match files.get(index) {
                None => false,
                Some(p) => {
                    load_image(p, index, frame)?;
                    true
                }
            },
            Kind::Y4m(y) => y.next(&self.path, index, frame)?,
            Kind::Ffmpeg(f) => f.next(&self.path, index, frame)?,
        };
        if more {
            self.index += 1;
        }
        Ok(more)
    }
}

fn read_up_to(r: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut got = 0;
    while got < buf.len() {
        match r.read(&mut buf[got..])? {
            0 => break,
            k => got += k,
        }
    }
    Ok(got)
}

fn is_image_name(p: &Path) -> bool {
    let ext = p
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .unwrap_or_default();
    matches!(
        ext.as_str(),
        "png" | "jpg" | "jpeg" | "pgm" | "ppm" | "pnm" | "pbm" | "bmp" | "tif" | "tiff"
    )
}

fn load_image(p: &Path, index: usize, frame: &mut GrayFrame) -> Result<(), ReferenceError> {
    let bad = |message: String| ReferenceError::BadFrame {
        path: p.to_path_buf(),
        index,
        message,
    };
    let img = image::ImageReader::open(p)
        .map_err(|e| bad(format!("cannot open ({e})")))?
        .with_guessed_format()
        .map_err(|e| bad(format!("cannot read ({e})")))?
        .decode()
        .map_err(|e| bad(format!("not a readable image ({e})")))?
        .into_luma8();
    let (w, h) = img.dimensions();
    frame.width = w as usize;
    frame.height = h as usize;
    frame.data.clear();
    frame.data.extend_from_slice(img.as_raw());
    Ok(())
}

/// Native Y4M reader: header, `FRAME` markers, the Y plane of each frame (chroma skipped).
#[derive(Debug)]
struct Y4m {
    reader: BufReader<std::fs::File>,
    width: usize,
    height: usize,
    /// Bytes of chroma after the Y plane.
    chroma: usize,
    period_s: Option<f64>,
    frames_hint: Option<usize>,
    skip: Vec<u8>,
    line: Vec<u8>,
}

impl Y4m {
    fn open(path: &Path, file_len: u64) -> Result<Self, ReferenceError> {
        let err = |message: String| ReferenceError::Y4m {
            path: path.to_path_buf(),
            message,
        };
        let file = std::fs::File::open(path).map_err(|source| ReferenceError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut reader = BufReader::new(file);
        let mut header = Vec::new();
        reader
            .read_until(b'\n', &mut header)
            .map_err(|e| err(format!("cannot read the header ({e})")))?;
        if header.last() != Some(&b'\n') {
            return Err(err("truncated header (no end of line)".into()));
        }
        let header_len = header.len();
        let text = String::from_utf8_lossy(&header[..header.len() - 1]).into_owned();
        let (mut width, mut height, mut colour, mut period_s) =
            (None, None, "420".to_string(), None);
        for tok in text.split(' ').skip(1).filter(|t| !t.is_empty()) {
            let (tag, val) = tok.split_at(1);
            match tag {
                "W" => width = val.parse::<usize>().ok(),
                "H" => height = val.parse::<usize>().ok(),
                "C" => colour = val.to_string(),
                "F" => {
                    let (n, d) = val.split_once(':').unwrap_or((val, "1"));
                    if let (Ok(n), Ok(d)) = (n.parse::<f64>(), d.parse::<f64>())
                        && n > 0.0
                        && d > 0.0
                    {
                        period_s = Some(d / n);
                    }
                }
                _ => {}
            }
        }
        let (Some(width), Some(height)) = (width, height) else {
            return Err(err(format!("header `{text}` lacks W or H")));
        };
        if width == 0 || height == 0 {
            return Err(err(format!("header `{text}` has a zero size")));
        }
        let (cw, ch) = (width.div_ceil(2), height.div_ceil(2));
        // Chroma layouts by the `C` tag; high bit depths are not supported.
        let chroma = match colour.as_str() {
            c if c.starts_with("420") => 2 * cw * ch,
            "422" => 2 * cw * height,
            "444" => 2 * width * height,
            "444alpha" => 3 * width * height,
            "411" => 2 * width.div_ceil(4) * height,
            "mono" => 0,
            c if c.contains('p') => {
                return Err(err(format!(
                    "colour space C{c} (more than 8 bits) is not supported"
                )));
            }
            c => return Err(err(format!("unknown colour space C{c}"))),
        };
        let frame_len = (6 + width * height + chroma) as u64;
        let frames_hint = Some(((file_len - header_len as u64) / frame_len) as usize);
        Ok(Self {
            reader,
            width,
            height,
            chroma,
            period_s,
            frames_hint,
            skip: vec![0; chroma],
            line: Vec::new(),
        })
    }

    fn next(
        &mut self,
        path: &Path,
        index: usize,
        frame: &mut GrayFrame,
    ) -> Result<bool, ReferenceError> {
        let err = |message: String| ReferenceError::Y4m {
            path: path.to_path_buf(),
            message,
        };
        self.line.clear();
        let got = (&mut self.reader)
            .take(4096)
            .read_until(b'\n', &mut self.line)
            .map_err(|e| err(format!("frame {index}: {e}")))?;
        if got == 0 {
            return Ok(false);
        }
        if !self.line.starts_with(b"FRAME") || self.line.last() != Some(&b'\n') {
            return Err(err(format!(
                "frame {index}: truncated or missing FRAME marker"
            )));
        }
        frame.width = self.width;
        frame.height = self.height;
        frame.data.resize(self.width * self.height, 0);
        let y = read_up_to(&mut self.reader, &mut frame.data)
            .map_err(|e| err(format!("frame {index}: {e}")))?;
        let c = read_up_to(&mut self.reader, &mut self.skip)
            .map_err(|e| err(format!("frame {index}: {e}")))?;
        if y < frame.data.len() || c < self.chroma {
            return Err(err(format!(
                "frame {index} is truncated ({} of {} bytes)",
                y + c,
                frame.data.len() + self.chroma
            )));
        }
        Ok(true)
    }
}

/// ffmpeg as a subprocess decoding to raw 8-bit gray frames on its stdout.
#[derive(Debug)]
struct Ffmpeg {
    child: Child,
    stdout: ChildStdout,
    stderr: Option<std::thread::JoinHandle<String>>,
    width: usize,
    height: usize,
    period_s: Option<f64>,
    frames_hint: Option<usize>,
    /// Each frame's presentation time (s, from the first), when the container has them.
    times: Option<Vec<f64>>,
    done: bool,
}

/// The presentation times of the video stream's frames (s, from the first, in presentation
/// order): its packets' pts, sorted (packets come in decoding order). `None` when ffprobe
/// lists none or one it cannot read (`N/A`: a stream without timestamps).
fn frame_times(path: &Path) -> Option<Vec<f64>> {
    let out = Command::new("ffprobe")
        .args(["-v", "error", "-select_streams", "v:0"])
        .args(["-show_entries", "packet=pts_time", "-of", "csv=p=0"])
        .arg(path)
        .stdin(Stdio::null())
        .output()
        .ok()
        .filter(|o| o.status.success())?;
    let mut t: Vec<f64> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| {
            l.trim()
                .trim_end_matches(',')
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
        })
        .collect::<Option<_>>()?;
    t.sort_by(f64::total_cmp);
    let first = *t.first()?;
    t.iter_mut().for_each(|v| *v -= first);
    Some(t)
}

impl Ffmpeg {
    fn open(path: &Path) -> Result<Self, ReferenceError> {
        let probe = Command::new("ffprobe")
            .args(["-v", "error", "-select_streams", "v:0", "-count_packets"])
            .args([
                "-show_entries",
                "stream=width,height,avg_frame_rate,r_frame_rate,nb_read_packets",
            ])
            .args(["-of", "default=noprint_wrappers=1"])
            .arg(path)
            .stdin(Stdio::null())
            .output()
            .map_err(|source| ReferenceError::FfmpegMissing {
                path: path.to_path_buf(),
                program: "ffprobe",
                source,
            })?;
        let text = String::from_utf8_lossy(&probe.stdout);
        let get = |k: &str| {
            text.lines()
                .find_map(|l| l.strip_prefix(k).and_then(|r| r.strip_prefix('=')))
                .map(str::trim)
        };
        let size = get("width")
            .and_then(|w| w.parse::<usize>().ok())
            .zip(get("height").and_then(|h| h.parse::<usize>().ok()));
        let Some((width, height)) = size.filter(|_| probe.status.success()) else {
            let stderr = String::from_utf8_lossy(&probe.stderr);
            let last = last_line(&stderr).unwrap_or("no video stream found");
            return Err(ReferenceError::Ffmpeg {
                path: path.to_path_buf(),
                message: last.trim().to_string(),
            });
        };
        let rate = |s: Option<&str>| -> Option<f64> {
            let (n, d) = s?.split_once('/')?;
            let (n, d) = (n.parse::<f64>().ok()?, d.parse::<f64>().ok()?);
            (n > 0.0 && d > 0.0).then(|| d / n)
        };
        let period_s = rate(get("avg_frame_rate")).or_else(|| rate(get("r_frame_rate")));
        let frames_hint = get("nb_read_packets").and_then(|n| n.parse().ok());
        let times = frame_times(path);
        // Every decoded frame as it is (`passthrough`): for raw output ffmpeg would otherwise
        // make the rate constant, duplicating and dropping the frames of a variable-rate video
        // (a phone's).
        let mut child = Command::new("ffmpeg")
            .args(["-v", "error", "-nostdin", "-i"])
            .arg(path)
            .args(["-map", "0:v:0", "-fps_mode", "passthrough"])
            .args(["-f", "rawvideo", "-pix_fmt", "gray", "-"])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|source| ReferenceError::FfmpegMissing {
                path: path.to_path_buf(),
                program: "ffmpeg",
                source,
            })?;
        let stdout = child.stdout.take().ok_or_else(|| ReferenceError::Ffmpeg {
            path: path.to_path_buf(),
            message: "no stdout pipe".into(),
        })?;
        // Drain stderr on a thread so a chatty ffmpeg never blocks on a full pipe.
        let stderr = child.stderr.take().map(|mut e| {
            std::thread::spawn(move || {
                let mut s = String::new();
                let _ = e.read_to_string(&mut s);
                s
            })
        });
        Ok(Self {
            child,
            stdout,
            stderr,
            width,
            height,
            period_s,
            frames_hint,
            times,
            done: false,
        })
    }

    fn finish_status(&mut self, path: &Path) -> Result<(), ReferenceError> {
        self.done = true;
        let status = self.child.wait().map_err(|source| ReferenceError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let stderr = self
            .stderr
            .take()
            .and_then(|h| h.join().ok())
            .unwrap_or_default();
        if !status.success() {
            let last = last_line(&stderr).unwrap_or("");
            return Err(ReferenceError::Ffmpeg {
                path: path.to_path_buf(),
                message: format!("{status}: {}", last.trim()),
            });
        }
        Ok(())
    }

    fn next(
        &mut self,
        path: &Path,
        index: usize,
        frame: &mut GrayFrame,
    ) -> Result<bool, ReferenceError> {
        if self.done {
            return Ok(false);
        }
        frame.width = self.width;
        frame.height = self.height;
        frame.data.resize(self.width * self.height, 0);
        let got =
            read_up_to(&mut self.stdout, &mut frame.data).map_err(|source| ReferenceError::Io {
                path: path.to_path_buf(),
                source,
            })?;
        if got == frame.data.len() {
            return Ok(true);
        }
        self.finish_status(path)?;
        if got == 0 {
            if index == 0 {
                return Err(ReferenceError::NoFrames {
                    path: path.to_path_buf(),
                });
            }
            return Ok(false);
        }
        Err(ReferenceError::BadFrame {
            path: path.to_path_buf(),
            index,
            message: format!("ffmpeg delivered {got} of {} bytes", frame.data.len()),
        })
    }
}

impl Drop for Ffmpeg {
    fn drop(&mut self) {
        if !self.done {
            // Stop our own child (by its handle) when the reader gives up early.
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// The last non-empty line of ffmpeg's stderr: where it says why it failed.
fn last_line(stderr: &str) -> Option<&str> {
    stderr.lines().rev().map(str::trim).find(|l| !l.is_empty())
}
