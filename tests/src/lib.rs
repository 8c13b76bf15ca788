//! What vservo's tests share, so that no test package copies or `#[path]`-includes another's
//! helpers:
//!
//! - [`bin`]: the workspace's real binaries (`vservo`, `sim-robot`), built once per test process;
//! - [`SimRobot`]: a `sim-robot` child process ([`UrSimRobot`]: as a UR controller, `--ur`);
//!   [`VservoRun`] and [`ctl`]: `vservo run` as a
//!   child process and `vservo ctl` against it; [`wire::Peer`]: a blocking peer speaking the
//!   wire format (a fake robot PC or a raw controller);
//! - [`teach()`]: a teaching video rendered with sim-robot's camera model and its reference
//!   extracted with vservo-reference; [`hold_reference`], and the daemon configurations the
//!   tests run ([`fault_config`], [`write_config`]);
//! - [`model`]: a reference computed from a motion and a robot model whose limits never act, for
//!   the closed loop in simulated time;
//! - [`analysis`]: a run's tracking error against the simulator's true pose, the code `vservo
//!   demo` reports with, and [`analyse`] built on it for the end-to-end tests;
//! - [`ur_sim::InProcessUr`]: the UR controller and its camera in-process (fault injection at a
//!   known time, the arm's true state); [`proxy::Proxy`]: a TCP forwarder to cut or stall a link;
//! - [`alloc::CountingAlloc`]: a counting global allocator for the zero-allocation tests;
//! - [`memory_kib`]: a process's memory from `/proc`; [`temp_dir`]; [`bank`] and [`bank_truth`], the test
//!   videos;
//! - [`pairs`]: the registration banks' pairs (the clean bank and [`pairs::realism_bank`]),
//!   registered and scored as their READMEs say.
//!
//! Use it as a dev-dependency (`vservo-testkit.workspace = true`). The package's own
//! integration tests (`tests/tests/`) are the end-to-end tests of the whole system.

use std::path::{Path, PathBuf};

use vservo_control::Pose;

pub mod alloc;
pub mod analysis;
mod bins;
mod config;
pub mod lens;
pub mod model;
pub mod pairs;
pub mod probe;
mod procfs;
pub mod proxy;
mod sim_process;
mod teach;
pub mod threats;
pub mod ur_sim;
mod vservo_run;
pub mod wire;

pub use analysis::{Rms, RunAnalysis, analyse, pose_miss};
pub use bins::bin;
pub use config::{
    LOADED_MACHINE_MAX_AGE, LOADED_MACHINE_SAFETY, fault_config, hold_reference, in_process_config,
    link_key_file, loaded_machine_control, small_sim, still_reference, still_reference_every,
    write_config,
};
pub use procfs::memory_kib;
pub use sim_process::{SimRobot, UrSimRobot};
pub use teach::{Teaching, teach};
pub use vservo_run::{VservoRun, ctl, output_within, wait_until};

/// Focal length of the camera, px (§6 and the bank).
pub const F_PX: f64 = 300.0;
/// Image size, px (§6: 256×256).
pub const SIZE: usize = 256;
/// sim-robot's default texture seed: the teaching video must show the same plane.
pub const TEXTURE_SEED: u64 = 7;
/// Camera and teaching-video period, s (§6.2).
pub const PERIOD_S: f64 = 0.125;
/// The key pose the tests teach from and start at: 0.25 m above the plane, θ = 0.
pub const KEY: Pose = Pose::new(0.0, 0.0, 0.25, 0.0);

/// A fresh (emptied) temporary folder for one test of this process.
pub fn temp_dir(name: &str) -> PathBuf {
    // A counter too: tests of one binary run in threads of one process, and two of them may
    // ask for the same name (one removed the other's folder under it).
    static NEXT: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let k = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let dir = std::env::temp_dir().join(format!("vservo-test-{name}-{}-{k}", std::process::id()));
    std::fs::remove_dir_all(&dir).ok();
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    dir
}

/// The test bank (videos with their true features): `$VSERVO_BANK` (the full bank, e.g.
/// `../shared/bank`), by default the small in-repository `testdata/bank`. Panics with a clear message when it is missing (the tests that need it
/// never skip).
pub fn bank() -> PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let p =
        std::env::var_os("VSERVO_BANK").map_or_else(|| root.join("testdata/bank"), PathBuf::from);
    assert!(
        p.join("videos/spiral/truth.csv").is_file(),
        "test bank not found at {} (set VSERVO_BANK to the folder holding videos/spiral/truth.csv)",
        p.display()
    );
    p
}

/// Whether `$VSERVO_BANK` names the full bank (which also holds the `long` video; the
/// in-repository subset holds the spiral only).
#[must_use]
pub fn full_bank() -> bool {
    std::env::var_os("VSERVO_BANK").is_some()
}

/// The true features of a bank video (`VIDEO/truth.csv`): (ξx, ξy, 1/κ, θ rad) per frame.
pub fn bank_truth(video: &Path) -> Vec<[f64; 4]> {
    let path = video.join("truth.csv");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let col = |n: &str| {
        header
            .iter()
            .position(|h| *h == n)
            .unwrap_or_else(|| panic!("{}: no column {n}", path.display()))
    };
    let c = [col("xi_x"), col("xi_y"), col("inv_kappa"), col("theta_rad")];
    lines
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            let v: Vec<f64> = l
                .split(',')
                .map(|x| {
                    x.parse()
                        .unwrap_or_else(|_| panic!("{}: {l}", path.display()))
                })
                .collect();
            c.map(|k| v[k])
        })
        .collect()
}

/// `p` as the wire format's pose.
#[must_use]
pub fn wire_pose(p: &Pose) -> vservo_proto::Pose {
    vservo_proto::Pose {
        x: p.x(),
        y: p.y(),
        z: p.z(),
        theta: p.theta(),
    }
}

/// `path` as UTF-8 for a command line.
fn utf8(path: &Path) -> &str {
    path.to_str()
        .unwrap_or_else(|| panic!("{}: not UTF-8", path.display()))
}
