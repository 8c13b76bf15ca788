//! Telemetry: one CSV row per control tick, written off the control thread.
//!
//! The control thread pushes a [`Row`] (plain `Copy` data) into a preallocated lock-free queue
//! ([`TelemetrySink::push`]: no allocation, no lock, never blocks); a writer thread drains it into
//! a buffered file. When the disk is slower than the ticks the queue fills and further rows are
//! dropped and counted ([`TelemetrySink::dropped`]) rather than delaying a tick.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use crossbeam_queue::ArrayQueue;

use crate::control::State;
use crate::error::DaemonError;

/// The CSV header; one [`Row`] per line below it.
pub const HEADER: &str = "t_us,t_ref_s,state,xi_ref_x,xi_ref_y,xi_ref_inv_kappa,xi_ref_theta,\
xi_c_x,xi_c_y,xi_c_inv_kappa,xi_c_theta,capture_us,e_x,e_y,e_inv_kappa,e_theta,\
v_x,v_y,v_z,w_z,peak,relay,latency_us,processing_us,z0_m,theta0_rad,sent";

/// One control tick.
///
/// `xi_ref` is the reference at the measurement's capture time (what the error is taken
/// against); `e = ξ_c − ξ_ref` (DESIGN.md §4). Times are µs on the daemon's clock
/// ([`vservo_proto::now_us`]).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Row {
    /// When the tick ran, µs.
    pub t_us: u64,
    /// Reference time of the tick, s since the start of motion (0 before it).
    pub t_ref_s: f64,
    /// The daemon's state.
    pub state: State,
    /// ξ_ref at the measurement's capture time.
    pub xi_ref: [f64; 4],
    /// The newest measured ξ_c (zeros before the first).
    pub xi_c: [f64; 4],
    /// Capture time of `xi_c`, µs (0 before the first).
    pub capture_us: u64,
    /// e = ξ_c − ξ_ref (θ wrapped).
    pub error: [f64; 4],
    /// The commanded velocity V (m/s, m/s, m/s, rad/s) after limits.
    pub v: [f64; 4],
    /// POC peak of `xi_c`.
    pub peak: f64,
    /// Reference frame `xi_c` was registered against (0 = the key frame).
    pub relay: usize,
    /// Capture-to-command latency of the measurement in use, µs (0 before the first).
    pub latency_us: u64,
    /// Frame arrival to command, µs: the daemon's own share of `latency_us`.
    pub processing_us: u64,
    /// `Z0` in use, m.
    pub z0_m: f64,
    /// `Θ0` in use, rad.
    pub theta0_rad: f64,
    /// Whether a command was sent on this tick.
    pub sent: bool,
}

impl Row {
    fn write_csv(&self, w: &mut impl std::io::Write) -> std::io::Result<()> {
        let [rx, ry, rk, rt] = self.xi_ref;
        let [cx, cy, ck, ct] = self.xi_c;
        let [ex, ey, ek, et] = self.error;
        let [vx, vy, vz, wz] = self.v;
        writeln!(
            w,
            "{},{},{},{rx},{ry},{rk},{rt},{cx},{cy},{ck},{ct},{},{ex},{ey},{ek},{et},{vx},{vy},{vz},{wz},{},{},{},{},{},{},{}",
            self.t_us,
            self.t_ref_s,
            self.state.as_str(),
            self.capture_us,
            self.peak,
            self.relay,
            self.latency_us,
            self.processing_us,
            self.z0_m,
            self.theta0_rad,
            u8::from(self.sent),
        )
    }
}

/// The control thread's end of the telemetry queue.
#[derive(Debug)]
pub struct TelemetrySink {
    queue: ArrayQueue<Row>,
    pushed: AtomicU64,
    dropped: AtomicU64,
}

impl TelemetrySink {
    /// A queue of `capacity` rows, allocated now.
    #[must_use]
    pub fn new(capacity: usize) -> Self {
        Self {
            queue: ArrayQueue::new(capacity.max(1)),
            pushed: AtomicU64::new(0),
            dropped: AtomicU64::new(0),
        }
    }

    /// Queues a row; drops and counts it when the queue is full. Never blocks or allocates.
    pub fn push(&self, row: Row) {
        if self.queue.push(row).is_ok() {
            self.pushed.fetch_add(1, Ordering::Relaxed);
        } else {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Rows queued so far.
    pub fn pushed(&self) -> u64 {
        self.pushed.load(Ordering::Relaxed)
    }

    /// Rows dropped because the queue was full.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    fn pop(&self) -> Option<Row> {
        self.queue.pop()
    }
}

/// The writer thread: drains the sink into a CSV file until told to finish.
#[derive(Debug)]
pub struct TelemetryWriter {
    thread: Option<std::thread::JoinHandle<Result<u64, DaemonError>>>,
    done: Arc<AtomicBool>,
}

impl TelemetryWriter {
    /// Creates `path` (header line written now) and starts the writer thread.
    ///
    /// # Errors
    /// [`DaemonError::Io`] when the file cannot be created, [`DaemonError::Thread`].
    pub fn start(path: &Path, sink: Arc<TelemetrySink>) -> Result<Self, DaemonError> {
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| DaemonError::Io { path, source }
        };
        let file = std::fs::File::create(path).map_err(io(path))?;
        let mut out = std::io::BufWriter::with_capacity(1 << 16, file);
        writeln!(out, "{HEADER}").map_err(io(path))?;
        let done = Arc::new(AtomicBool::new(false));
        let finished = done.clone();
        let path: PathBuf = path.to_path_buf();
        let thread = std::thread::Builder::new()
            .name("vservo-telemetry".into())
            .spawn(move || {
                let mut rows = 0u64;
                loop {
                    // Read the flag before draining, so rows pushed before `finish` are written.
                    let last_round = finished.load(Ordering::Acquire);
                    let mut any = false;
                    while let Some(row) = sink.pop() {
                        row.write_csv(&mut out).map_err(io(&path))?;
                        rows += 1;
                        any = true;
                    }
                    if last_round {
                        break;
                    }
                    if !any {
                        out.flush().map_err(io(&path))?;
                        std::thread::sleep(Duration::from_millis(20));
                    }
                }
                out.flush().map_err(io(&path))?;
                Ok(rows)
            })
            .map_err(|source| DaemonError::Thread {
                name: "telemetry",
                source,
            })?;
        Ok(Self {
            thread: Some(thread),
            done,
        })
    }

    /// Writes what is queued, closes the file and returns the number of rows written.
    ///
    /// # Errors
    /// The writer's I/O error, or [`DaemonError::Panicked`].
    pub fn finish(mut self) -> Result<u64, DaemonError> {
        self.done.store(true, Ordering::Release);
        match self.thread.take() {
            Some(t) => t.join().map_err(|_| DaemonError::Panicked("telemetry"))?,
            None => Ok(0),
        }
    }
}

impl Drop for TelemetryWriter {
    fn drop(&mut self) {
        self.done.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            t.join().ok();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_reach_the_file_and_overflow_is_counted() {
        let dir = std::env::temp_dir().join(format!("vservo-telemetry-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("t.csv");
        let sink = Arc::new(TelemetrySink::new(4));
        // Fill beyond capacity before the writer runs: 4 kept, 2 dropped.
        for i in 0..6 {
            sink.push(Row {
                t_us: i,
                ..Row::default()
            });
        }
        assert_eq!((sink.pushed(), sink.dropped()), (4, 2));
        let writer = TelemetryWriter::start(&path, sink.clone()).unwrap();
        while !sink.queue.is_empty() {
            std::thread::sleep(Duration::from_millis(1));
        }
        sink.push(Row {
            t_us: 99,
            ..Row::default()
        });
        assert_eq!(writer.finish().unwrap(), 5);
        let text = std::fs::read_to_string(&path).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], HEADER);
        assert_eq!(lines.len(), 6);
        assert_eq!(
            lines[1].split(',').count(),
            HEADER.split(',').count(),
            "{}",
            lines[1]
        );
        assert!(lines[5].starts_with("99,"));
        std::fs::remove_dir_all(&dir).ok();
    }
}
