//! The reference trajectory ξ_ref(t) and its file format (DESIGN.md §3).
//!
//! # File format
//!
//! UTF-8 CSV. Lines starting with `#` are metadata (`# key: value`), written before the header;
//! the header row is exactly
//!
//! ```text
//! t,xi_x,xi_y,inv_kappa,theta,dxi_x,dxi_y,dinv_kappa,dtheta,peak,relay,confidence
//! ```
//!
//! followed by one row per video frame: time in seconds from the first frame, ξ (px, px, ratio,
//! rad; θ unwrapped, in the key frame's axes), the smoothed derivative dξ/dt (the same units per
//! second), the POC peak (0..1) of the registration that produced the row, the index of the
//! frame it was registered against (0 = the key frame, otherwise a relay; paper §3.3) and the
//! registration's confidence (0..1, `vservo_vision::Registration::confidence`; 0 for an
//! interpolated frame, 1 for the key frame). Files written before the confidence column
//! ([`LEGACY_HEADER`]) are read too, with no confidence. Numbers
//! are written in Rust's shortest round-trip form, so `save` then `load` gives back the same
//! bits. Metadata keys: `format` (`vservo-reference 1`), `width`, `height` (registration size,
//! px), `focal_px` (optional), `lens_k` (optional: the uncalibrated lens's radial coefficient
//! that the extraction fixed, `vservo_vision::Lens::Known`), `filter` (see [`Filter`]),
//! `period_s`, `source` (optional), `interpolated` (comma-separated frame indices filled in by
//! `--skip-bad`, optional). Unknown metadata keys are kept in [`Metadata::extra`].
//!
//! [`Reference::save`] writes a temporary file next to the target and renames it into place, so
//! a reader never sees a half-written reference.

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use vservo_control::Feature;

use crate::ReferenceError;
use crate::smooth::Filter;

/// The exact header row of a reference file.
pub const HEADER: &str =
    "t,xi_x,xi_y,inv_kappa,theta,dxi_x,dxi_y,dinv_kappa,dtheta,peak,relay,confidence";

/// The header row of files written before the confidence column; still read.
pub const LEGACY_HEADER: &str =
    "t,xi_x,xi_y,inv_kappa,theta,dxi_x,dxi_y,dinv_kappa,dtheta,peak,relay";

/// The value of the `format` metadata key this version writes and reads.
pub const FORMAT: &str = "vservo-reference 1";

/// One frame of the reference trajectory.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Time since the first frame, seconds.
    pub t: f64,
    /// ξ_ref: (ξx px, ξy px, 1/κ, θ rad) relative to the key frame, θ unwrapped.
    pub xi: Feature,
    /// dξ_ref/dt after smoothing: (px/s, px/s, 1/s, rad/s).
    pub dxi: Feature,
    /// POC peak of the registration that produced ξ (0..1); for an interpolated frame, 0.
    pub peak: f64,
    /// Index of the frame ξ was registered against: 0 for the key frame, else the relay.
    pub relay: usize,
    /// Confidence of the registration that produced ξ (0..1; 0 for an interpolated frame, 1
    /// for the key frame); `None` when read from a file without the column.
    pub confidence: Option<f64>,
    /// Whether ξ was interpolated over an unregistrable frame (`--skip-bad`), not measured.
    pub interpolated: bool,
}

/// Metadata stored in a reference file's `#` lines.
#[derive(Debug, Clone, PartialEq)]
pub struct Metadata {
    /// Registration width in pixels (the centre crop).
    pub width: usize,
    /// Registration height in pixels.
    pub height: usize,
    /// Camera focal length in pixels, when known.
    pub focal_px: Option<f64>,
    /// The uncalibrated camera's radial lens coefficient k that the extraction fixed
    /// (`crate::Extraction::lens_k`, the model of `vservo_vision::Config::radial_distortion`),
    /// for tracking with the same camera; `None` when it was not fixed or the frames were
    /// undistorted with a calibration.
    pub lens_k: Option<f64>,
    /// The derivative filter that produced `dxi`.
    pub filter: Filter,
    /// Frame period in seconds.
    pub period_s: f64,
    /// Where the frames came from (file or folder), when known.
    pub source: Option<String>,
    /// Other `key: value` metadata lines, in file order.
    pub extra: Vec<(String, String)>,
}

impl Metadata {
    /// Metadata for a `width x height` registration at `period_s`, with no focal length, no
    /// source and the paper's 10-point moving average filter.
    #[must_use]
    pub fn new(width: usize, height: usize, period_s: f64) -> Self {
        Self {
            width,
            height,
            focal_px: None,
            lens_k: None,
            filter: Filter::paper(),
            period_s,
            source: None,
            extra: Vec::new(),
        }
    }
}

/// Where a time falls relative to a reference's time range, from [`Reference::locate`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Coverage {
    /// Before the first sample: the first sample is returned.
    BeforeStart,
    /// Inside `[start, end]`: interpolated.
    Inside,
    /// After the last sample: the last sample is returned; the trajectory is over.
    PastEnd,
}

/// ξ_ref and dξ_ref/dt at one time, from [`Reference::evaluate`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Evaluation {
    /// ξ_ref(t), linearly interpolated (clamped outside the range).
    pub xi: Feature,
    /// dξ_ref/dt(t), linearly interpolated (clamped outside the range; the daemon may want to
    /// zero it when [`Coverage::PastEnd`]).
    pub dxi: Feature,
    /// Where `t` fell.
    pub coverage: Coverage,
}

/// A reference trajectory ξ_ref(t) with its smoothed derivative (paper §3.2, §3.3, §6.1).
///
/// Samples are in strictly increasing time order (checked by [`Reference::new`] and
/// [`Reference::load`]). The evaluation methods allocate nothing and take `O(log n)`.
#[derive(Debug, Clone, PartialEq)]
pub struct Reference {
    meta: Metadata,
    samples: Vec<Sample>,
}

impl Reference {
    /// Builds a reference.
    ///
    /// # Errors
    /// [`ReferenceError::EmptyReference`] without samples, [`ReferenceError::TimeNotIncreasing`]
    /// when times are not strictly increasing (or not finite).
    pub fn new(meta: Metadata, samples: Vec<Sample>) -> Result<Self, ReferenceError> {
        if samples.is_empty() {
            return Err(ReferenceError::EmptyReference {
                path: PathBuf::new(),
            });
        }
        check_times(&samples)?;
        Ok(Self { meta, samples })
    }

    /// The metadata.
    #[must_use]
    pub fn metadata(&self) -> &Metadata {
        &self.meta
    }

    /// The samples, one per frame, in time order.
    #[must_use]
    pub fn samples(&self) -> &[Sample] {
        &self.samples
    }

    /// Number of samples (never 0).
    #[must_use]
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// Always false: a reference has at least one sample. Present for API symmetry with `len`.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// Time of the first sample, seconds (0 for an extracted reference).
    #[must_use]
    pub fn start(&self) -> f64 {
        self.samples[0].t
    }

    /// Time of the last sample, seconds.
    #[must_use]
    pub fn end(&self) -> f64 {
        self.samples[self.samples.len() - 1].t
    }

    /// `end() - start()`, seconds.
    #[must_use]
    pub fn duration(&self) -> f64 {
        self.end() - self.start()
    }

    /// Whether `t` is after the last sample (the trajectory is over).
    #[must_use]
    pub fn is_past_end(&self, t: f64) -> bool {
        t > self.end()
    }

    /// Index of the sample whose time is nearest to `t` (ties go to the earlier sample;
    /// clamped outside the range; NaN gives 0). Allocates nothing.
    #[must_use]
    pub fn nearest_index(&self, t: f64) -> usize {
        let i = self.upper(t);
        if i == 0 {
            return 0;
        }
        if i == self.samples.len() {
            return i - 1;
        }
        if t - self.samples[i - 1].t <= self.samples[i].t - t {
            i - 1
        } else {
            i
        }
    }

    /// ξ_ref(t) and dξ_ref/dt(t) by linear interpolation between the two neighbouring samples,
    /// clamped to the first/last sample outside the range (use [`Reference::is_past_end`] or
    /// [`Reference::evaluate`] to tell). Allocates nothing.
    #[must_use]
    pub fn sample_at(&self, t: f64) -> (Feature, Feature) {
        let e = self.evaluate(t);
        (e.xi, e.dxi)
    }

    /// Like [`Reference::sample_at`], also saying where `t` fell. Allocates nothing.
    #[must_use]
    pub fn evaluate(&self, t: f64) -> Evaluation {
        let n = self.samples.len();
        let first = &self.samples[0];
        let last = &self.samples[n - 1];
        if t.is_nan() || t < first.t {
            return Evaluation {
                xi: first.xi,
                dxi: first.dxi,
                coverage: Coverage::BeforeStart,
            };
        }
        if t > last.t {
            return Evaluation {
                xi: last.xi,
                dxi: last.dxi,
                coverage: Coverage::PastEnd,
            };
        }
        let i = self.upper(t);
        if i >= n {
            return Evaluation {
                xi: last.xi,
                dxi: last.dxi,
                coverage: Coverage::Inside,
            };
        }
        // samples[i-1].t <= t < samples[i].t (i >= 1 because t >= first.t).
        let (a, b) = (&self.samples[i - 1], &self.samples[i]);
        let w = (t - a.t) / (b.t - a.t);
        Evaluation {
            xi: Feature(a.xi.0 + (b.xi.0 - a.xi.0) * w),
            dxi: Feature(a.dxi.0 + (b.dxi.0 - a.dxi.0) * w),
            coverage: Coverage::Inside,
        }
    }

    /// Where `t` falls relative to the time range.
    #[must_use]
    pub fn locate(&self, t: f64) -> Coverage {
        self.evaluate(t).coverage
    }

    /// First index whose time is > t.
    fn upper(&self, t: f64) -> usize {
        self.samples.partition_point(|s| s.t <= t)
    }

    /// Renders the file contents (metadata, header, rows).
    #[must_use]
    pub fn to_csv(&self) -> String {
        let m = &self.meta;
        let mut s = String::with_capacity(64 * (self.samples.len() + 10));
        // `write!` to a String cannot fail.
        let _ = writeln!(s, "# format: {FORMAT}");
        let _ = writeln!(s, "# width: {}", m.width);
        let _ = writeln!(s, "# height: {}", m.height);
        if let Some(f) = m.focal_px {
            let _ = writeln!(s, "# focal_px: {f}");
        }
        if let Some(k) = m.lens_k {
            let _ = writeln!(s, "# lens_k: {k}");
        }
        let _ = writeln!(s, "# filter: {}", m.filter);
        let _ = writeln!(s, "# period_s: {}", m.period_s);
        if let Some(src) = &m.source {
            let _ = writeln!(s, "# source: {}", one_line(src));
        }
        let bad: Vec<String> = self
            .samples
            .iter()
            .enumerate()
            .filter(|(_, s)| s.interpolated)
            .map(|(i, _)| i.to_string())
            .collect();
        if !bad.is_empty() {
            let _ = writeln!(s, "# interpolated: {}", bad.join(","));
        }
        for (k, v) in &m.extra {
            let _ = writeln!(s, "# {}: {}", one_line(k), one_line(v));
        }
        // Without a confidence on every row (a reference read from an older file), the older
        // header: a column is never written half-filled.
        let with_confidence = self.samples.iter().all(|p| p.confidence.is_some());
        s.push_str(if with_confidence {
            HEADER
        } else {
            LEGACY_HEADER
        });
        s.push('\n');
        for p in &self.samples {
            let (x, d) = (&p.xi.0, &p.dxi.0);
            let _ = write!(
                s,
                "{},{},{},{},{},{},{},{},{},{},{}",
                p.t, x[0], x[1], x[2], x[3], d[0], d[1], d[2], d[3], p.peak, p.relay
            );
            match p.confidence.filter(|_| with_confidence) {
                Some(c) => {
                    let _ = writeln!(s, ",{c}");
                }
                None => s.push('\n'),
            }
        }
        s
    }

    /// Writes the reference to `path` atomically: the contents go to a temporary file in the
    /// same folder, which is flushed to disk and renamed over `path`. On any error the
    /// temporary file is removed and `path` is left as it was.
    ///
    /// # Errors
    /// [`ReferenceError::Io`] naming the path.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<(), ReferenceError> {
        write_atomic(path.as_ref(), self.to_csv().as_bytes())
    }

    /// Reads a reference written by [`Reference::save`].
    ///
    /// # Errors
    /// [`ReferenceError::Io`] if the file cannot be read, [`ReferenceError::Parse`] naming the
    /// line for a malformed header, row or metadata value, [`ReferenceError::EmptyReference`]
    /// without rows, [`ReferenceError::TimeNotIncreasing`] for unordered times.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, ReferenceError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| ReferenceError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::parse(&text, path)
    }

    /// Parses file contents; `path` is only used in error messages.
    ///
    /// # Errors
    /// As [`Reference::load`].
    pub fn parse(text: &str, path: &Path) -> Result<Self, ReferenceError> {
        let perr = |line: usize, message: String| ReferenceError::Parse {
            path: path.to_path_buf(),
            line,
            message,
        };
        let mut width = None;
        let mut height = None;
        let mut focal_px = None;
        let mut lens_k = None;
        let mut filter = None;
        let mut period_s = None;
        let mut source = None;
        let mut interpolated: Vec<usize> = Vec::new();
        let mut extra = Vec::new();
        let mut header_seen = false;
        let mut with_confidence = true;
        let mut samples = Vec::new();
        for (i, raw) in text.lines().enumerate() {
            let line_no = i + 1;
            let line = raw.trim();
            if line.is_empty() {
                continue;
            }
            if let Some(meta) = line.strip_prefix('#') {
                let Some((k, v)) = meta.split_once(':') else {
                    // A plain comment.
                    continue;
                };
                let (k, v) = (k.trim(), v.trim());
                let num = |what: &str| -> Result<f64, ReferenceError> {
                    v.parse::<f64>()
                        .ok()
                        .filter(|x| x.is_finite())
                        .ok_or_else(|| perr(line_no, format!("{what}: `{v}` is not a number")))
                };
                let int = |what: &str| -> Result<usize, ReferenceError> {
                    v.parse::<usize>()
                        .map_err(|_| perr(line_no, format!("{what}: `{v}` is not a whole number")))
                };
                match k {
                    "format" => {
                        if v != FORMAT {
                            return Err(perr(
                                line_no,
                                format!("format `{v}` is not supported (expected `{FORMAT}`)"),
                            ));
                        }
                    }
                    "width" => width = Some(int("width")?),
                    "height" => height = Some(int("height")?),
                    "focal_px" => focal_px = Some(num("focal_px")?),
                    "lens_k" => {
                        let k = num("lens_k")?;
                        if k.abs() > vservo_vision::MAX_LENS_K {
                            return Err(perr(
                                line_no,
                                format!(
                                    "lens_k: {k} is beyond the lens model's reach ±{}",
                                    vservo_vision::MAX_LENS_K
                                ),
                            ));
                        }
                        lens_k = Some(k);
                    }
                    "period_s" => period_s = Some(num("period_s")?),
                    "filter" => {
                        filter = Some(
                            v.parse::<Filter>()
                                .map_err(|e| perr(line_no, format!("filter: {e}")))?,
                        );
                    }
                    "source" => source = Some(v.to_string()),
                    "interpolated" => {
                        for part in v.split(',').map(str::trim).filter(|p| !p.is_empty()) {
                            interpolated.push(part.parse().map_err(|_| {
                                perr(line_no, format!("interpolated: `{part}` is not an index"))
                            })?);
                        }
                    }
                    _ => extra.push((k.to_string(), v.to_string())),
                }
                continue;
            }
            if !header_seen {
                with_confidence = match line {
                    HEADER => true,
                    LEGACY_HEADER => false,
                    _ => {
                        return Err(perr(
                            line_no,
                            format!("expected the header row `{HEADER}`, found `{line}`"),
                        ));
                    }
                };
                header_seen = true;
                continue;
            }
            let n_fields = if with_confidence { 12 } else { 11 };
            let mut vals = [0.0f64; 10];
            let mut fields = line.split(',');
            for (j, slot) in vals.iter_mut().enumerate() {
                let name = HEADER.split(',').nth(j).unwrap_or("?");
                let f = fields.next().ok_or_else(|| {
                    perr(line_no, format!("expected {n_fields} fields, found {j}"))
                })?;
                *slot = f
                    .trim()
                    .parse::<f64>()
                    .ok()
                    .filter(|x| x.is_finite())
                    .ok_or_else(|| {
                        perr(line_no, format!("{name}: `{f}` is not a finite number"))
                    })?;
            }
            let relay_field = fields
                .next()
                .ok_or_else(|| perr(line_no, format!("expected {n_fields} fields, found 10")))?;
            let relay = relay_field.trim().parse::<usize>().map_err(|_| {
                perr(
                    line_no,
                    format!("relay: `{relay_field}` is not a frame index"),
                )
            })?;
            let confidence = if with_confidence {
                let f = fields
                    .next()
                    .ok_or_else(|| perr(line_no, "expected 12 fields, found 11".to_string()))?;
                let c = f
                    .trim()
                    .parse::<f64>()
                    .ok()
                    .filter(|c| (0.0..=1.0).contains(c))
                    .ok_or_else(|| {
                        perr(
                            line_no,
                            format!("confidence: `{f}` is not a number in [0, 1]"),
                        )
                    })?;
                Some(c)
            } else {
                None
            };
            let rest = fields.count();
            if rest > 0 {
                return Err(perr(
                    line_no,
                    format!("expected {n_fields} fields, found {}", n_fields + rest),
                ));
            }
            if let Some(prev) = samples.last().map(|s: &Sample| s.t)
                && vals[0] <= prev
            {
                return Err(perr(
                    line_no,
                    format!("t = {} s does not follow the previous {} s", vals[0], prev),
                ));
            }
            samples.push(Sample {
                t: vals[0],
                xi: Feature::new(vals[1], vals[2], vals[3], vals[4]),
                dxi: Feature::new(vals[5], vals[6], vals[7], vals[8]),
                peak: vals[9],
                relay,
                confidence,
                interpolated: false,
            });
        }
        if !header_seen || samples.is_empty() {
            return Err(ReferenceError::EmptyReference {
                path: path.to_path_buf(),
            });
        }
        for &i in &interpolated {
            let n = samples.len();
            samples
                .get_mut(i)
                .ok_or_else(|| ReferenceError::Parse {
                    path: path.to_path_buf(),
                    line: 0,
                    message: format!("`# interpolated:` names frame {i}, beyond the {n} rows"),
                })?
                .interpolated = true;
        }
        let missing = |key: &'static str| ReferenceError::MissingMetadata {
            path: path.to_path_buf(),
            key,
        };
        let meta = Metadata {
            width: width.ok_or_else(|| missing("width"))?,
            height: height.ok_or_else(|| missing("height"))?,
            focal_px,
            lens_k,
            filter: filter.ok_or_else(|| missing("filter"))?,
            period_s: period_s.ok_or_else(|| missing("period_s"))?,
            source,
            extra,
        };
        Ok(Self { meta, samples })
    }
}

fn check_times(samples: &[Sample]) -> Result<(), ReferenceError> {
    for (i, s) in samples.iter().enumerate() {
        let previous = if i == 0 {
            f64::NEG_INFINITY
        } else {
            samples[i - 1].t
        };
        if !s.t.is_finite() || s.t <= previous {
            return Err(ReferenceError::TimeNotIncreasing {
                index: i,
                t: s.t,
                previous,
            });
        }
    }
    Ok(())
}

fn one_line(s: &str) -> String {
    s.replace(['\n', '\r'], " ")
}

/// Writes `bytes` to `path` through a temporary file in the same folder and a rename, so no
/// reader ever sees a partial file at `path`.
///
/// # Errors
/// [`ReferenceError::Io`] naming the path; the temporary file is removed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ReferenceError> {
    let io = |source| ReferenceError::Io {
        path: path.to_path_buf(),
        source,
    };
    let name = path
        .file_name()
        .ok_or_else(|| io(std::io::Error::other("not a file name")))?;
    let mut tmp_name = std::ffi::OsString::from(".");
    tmp_name.push(name);
    tmp_name.push(format!(".tmp{}", std::process::id()));
    let tmp = path.with_file_name(tmp_name);
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        drop(f);
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(io(e));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_ref() -> Reference {
        let samples = (0..5)
            .map(|i| {
                let t = i as f64 * 0.125;
                Sample {
                    t,
                    xi: Feature::new(1.0 / 3.0 * i as f64, -2.5 * t, 1.0 + 0.01 * t, 3.5 * t),
                    dxi: Feature::new(1.0 / 3.0 / 0.125, -2.5, 0.01, 3.5),
                    peak: 0.9 - 0.1 * i as f64,
                    relay: if i > 2 { 2 } else { 0 },
                    confidence: Some(if i == 3 { 0.0 } else { 0.99 - 0.05 * i as f64 }),
                    interpolated: i == 3,
                }
            })
            .collect();
        let mut meta = Metadata::new(256, 256, 0.125);
        meta.focal_px = Some(300.0);
        meta.lens_k = Some(0.01 / 3.0);
        meta.source = Some("videos/spiral".into());
        meta.filter = Filter::SavitzkyGolay {
            points: 11,
            order: 2,
        };
        meta.extra.push(("relay_threshold".into(), "0.3".into()));
        Reference::new(meta, samples).unwrap()
    }

    #[test]
    fn save_then_load_round_trips_bit_exactly() {
        let dir = std::env::temp_dir().join(format!("vservo-ref-rt-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("ref.csv");
        let r = sample_ref();
        r.save(&path).unwrap();
        let back = Reference::load(&path).unwrap();
        assert_eq!(back, r);
        // No temporary file is left next to it.
        let names: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("ref.csv")]);
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.lines().any(|l| l == HEADER));
        assert!(
            text.lines()
                .take_while(|l| *l != HEADER)
                .all(|l| l.starts_with('#'))
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_file_without_the_confidence_column_is_read_and_written_back_as_it_was() {
        let text = format!(
            "# format: {FORMAT}\n# width: 256\n# height: 256\n# filter: none\n# period_s: 0.125\n\
             {LEGACY_HEADER}\n0,0,0,1,0,0,0,0,0,1,0\n0.125,1,0,1,0,8,0,0,0,0.5,0\n"
        );
        let r = Reference::parse(&text, Path::new("old.csv")).unwrap();
        assert_eq!(r.len(), 2);
        assert!(r.samples().iter().all(|s| s.confidence.is_none()));
        assert!(r.to_csv().lines().any(|l| l == LEGACY_HEADER));
        // A confidence column out of [0, 1] is refused, naming the column.
        let bad = format!(
            "# format: {FORMAT}\n# width: 256\n# height: 256\n# filter: none\n# period_s: 0.125\n\
             {HEADER}\n0,0,0,1,0,0,0,0,0,1,0,1.5\n"
        );
        let e = Reference::parse(&bad, Path::new("bad.csv"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("confidence") && e.contains(":7:"), "{e}");
    }

    #[test]
    fn save_into_a_missing_folder_fails_and_leaves_nothing() {
        let path = std::env::temp_dir().join("vservo-no-such-dir-xyz/ref.csv");
        let e = sample_ref().save(&path).unwrap_err();
        assert!(matches!(e, ReferenceError::Io { .. }), "{e}");
        assert!(!path.exists());
    }

    #[test]
    fn load_errors_name_the_line() {
        let text = sample_ref().to_csv();
        let lines: Vec<&str> = text.lines().collect();
        let hdr = lines.iter().position(|l| *l == HEADER).unwrap();
        let p = Path::new("x.csv");
        // A bad number on the second data row.
        let mut bad: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
        bad[hdr + 2] = bad[hdr + 2].replacen(',', ",abc,", 1);
        let e = Reference::parse(&bad.join("\n"), p)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with(&format!("x.csv:{}:", hdr + 3)), "{e}");
        // A wrong header.
        let mut bad: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
        bad[hdr] = "t,x,y".into();
        let e = Reference::parse(&bad.join("\n"), p)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(&format!(":{}:", hdr + 1)) && e.contains("header"),
            "{e}"
        );
        // Time going backwards.
        let mut bad: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
        bad.swap(hdr + 1, hdr + 2);
        let e = Reference::parse(&bad.join("\n"), p)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(&format!(":{}:", hdr + 3)) && e.contains("does not follow"),
            "{e}"
        );
        // Missing field.
        let mut bad: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
        bad[hdr + 1] = bad[hdr + 1].rsplit_once(',').unwrap().0.to_string();
        let e = Reference::parse(&bad.join("\n"), p)
            .unwrap_err()
            .to_string();
        assert!(e.contains("expected 12 fields"), "{e}");
        // A lens beyond the model's reach, or not a number.
        for (k, what) in [("0.5", "reach"), ("abc", "not a number")] {
            let lens = lines
                .iter()
                .position(|l| l.starts_with("# lens_k:"))
                .unwrap();
            let mut bad: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
            bad[lens] = format!("# lens_k: {k}");
            let e = Reference::parse(&bad.join("\n"), p)
                .unwrap_err()
                .to_string();
            assert!(
                e.contains(&format!(":{}:", lens + 1)) && e.contains("lens_k") && e.contains(what),
                "{e}"
            );
        }
        // No rows.
        let e = Reference::parse(&lines[..=hdr].join("\n"), p).unwrap_err();
        assert!(matches!(e, ReferenceError::EmptyReference { .. }));
    }

    #[test]
    fn sample_at_interpolates_and_clamps() {
        let r = sample_ref();
        let (xi, dxi) = r.sample_at(0.0625);
        assert!((xi.xi_x() - 1.0 / 6.0).abs() < 1e-12);
        assert!((xi.0[3] - 3.5 * 0.0625).abs() < 1e-12);
        assert!((dxi.0[1] + 2.5).abs() < 1e-12);
        // At a sample time exactly.
        assert_eq!(r.sample_at(0.25).0, r.samples()[2].xi);
        assert_eq!(r.sample_at(0.5).0, r.samples()[4].xi);
        let e = r.evaluate(10.0);
        assert_eq!(e.coverage, Coverage::PastEnd);
        assert_eq!(e.xi, r.samples()[4].xi);
        assert!(r.is_past_end(0.5000001) && !r.is_past_end(0.5));
        let e = r.evaluate(-1.0);
        assert_eq!(
            (e.coverage, e.xi),
            (Coverage::BeforeStart, r.samples()[0].xi)
        );
        assert_eq!(r.locate(0.3), Coverage::Inside);
        assert!((r.duration() - 0.5).abs() < 1e-15);
    }

    #[test]
    fn nearest_index_rounds_to_the_closest_sample() {
        let r = sample_ref();
        assert_eq!(r.nearest_index(-5.0), 0);
        assert_eq!(r.nearest_index(0.06), 0);
        assert_eq!(r.nearest_index(0.07), 1);
        assert_eq!(r.nearest_index(0.125), 1);
        assert_eq!(r.nearest_index(0.49), 4);
        assert_eq!(r.nearest_index(99.0), 4);
    }

    #[test]
    fn new_rejects_unordered_times() {
        let mut s = sample_ref().samples().to_vec();
        s[2].t = s[1].t;
        let e = Reference::new(Metadata::new(8, 8, 0.1), s).unwrap_err();
        assert!(
            matches!(e, ReferenceError::TimeNotIncreasing { index: 2, .. }),
            "{e}"
        );
    }
}
