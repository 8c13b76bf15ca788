//! The references and `vservo run` configurations the tests run the daemon with.

use std::path::{Path, PathBuf};

use vservo_control::Feature;
use vservo_reference::{Metadata, Reference, Sample};

use crate::{F_PX, KEY, PERIOD_S, SIZE, Teaching};

/// A reference of `seconds` that holds the key pose (ξ = identity, dξ/dt = 0), for a
/// `size`×`size` camera at [`PERIOD_S`].
#[must_use]
pub fn still_reference(size: usize, seconds: f64) -> Reference {
    still_reference_every(size, seconds, PERIOD_S)
}

/// [`still_reference`] sampled every `dt_s` instead of every camera period.
#[must_use]
pub fn still_reference_every(size: usize, seconds: f64, dt_s: f64) -> Reference {
    let n = (seconds / dt_s) as usize;
    let samples = (0..=n)
        .map(|i| Sample {
            t: i as f64 * dt_s,
            xi: Feature::KEY,
            dxi: Feature::new(0.0, 0.0, 0.0, 0.0),
            peak: 1.0,
            relay: 0,
            confidence: Some(1.0),
            interpolated: false,
        })
        .collect();
    Reference::new(Metadata::new(size, size, dt_s), samples).expect("a valid reference")
}

/// A [`still_reference`] of 1 s, saved as `dir/hold.csv`. With `control.at-end = "hold"` and no
/// `reference.frames` (the key is the first camera frame) the daemon servoes on the key for as
/// long as it runs: a stationary workload (a registration per camera frame, every control tick,
/// telemetry, the link).
pub fn hold_reference(dir: &Path) -> PathBuf {
    let path = dir.join("hold.csv");
    still_reference(SIZE, 1.0)
        .save(&path)
        .expect("the reference is written");
    path
}

/// The `[safety]` lines of [`fault_config`] and [`write_config`]: the robot-side limits at half
/// a second instead of the shipped 0.2 s and 100 commands (100 ms at 1 kHz). On CI's loaded
/// 2-core machine a simulator descheduled for 100-200 ms answers with a state that has not yet
/// read the queued commands, a correct stop that is not what these tests measure; both limits
/// have their own rows in `crates/vservo-daemon/tests/fault_matrix.rs` (at the shipped values).
pub const LOADED_MACHINE_SAFETY: &str =
    "[safety]\nmax-robot-state-age-s = 0.5\nmax-unapplied-commands = 500\n";

/// The `[control]` staleness limit of [`fault_config`] and [`write_config`] when their
/// `control` lines do not set one: 1 s (8 camera periods, the most allowed) instead of the
/// shipped 0.5 s. CI's 2-core VM has stalled a daemon-and-simulator pair for 0.5-0.8 s (the
/// demo, the soak, the clock-offset row), a correct stop that is not what those tests measure;
/// the age rule's own row (`crates/vservo/tests/safety.rs`) sets its limit.
pub const LOADED_MACHINE_MAX_AGE: &str = "max-measurement-age-s = 1.0";

/// `control` (lines of a `[control]` section) with [`LOADED_MACHINE_MAX_AGE`] added unless it
/// sets the limit itself.
#[must_use]
pub fn loaded_machine_control(control: &str) -> String {
    if control.contains("max-measurement-age-s") {
        control.to_owned()
    } else {
        format!("{control}\n{LOADED_MACHINE_MAX_AGE}")
    }
}

/// A `vservo run` configuration in `dir/vservo.toml` for the fault and soak tests: the
/// `reference` file without frames, the sim camera, preview mode at 1 kHz, `Z0` given,
/// `start = "immediate"`, `at-end = "hold"`, a fast reconnect, normal scheduling, telemetry in
/// `dir/telemetry.csv`, the control socket `dir/ctl.sock` (where [`crate::VservoRun`]
/// expects them) and the test key `dir/link.key`; `vision` and `control` are extra lines for those sections.
pub fn fault_config(
    dir: &Path,
    reference: &Path,
    robot: &str,
    vision: &str,
    control: &str,
) -> PathBuf {
    write(
        dir,
        &format!(
            "[reference]\nfile = \"{}\"\n\
             [camera]\nsource = \"sim\"\nperiod-s = {PERIOD_S}\nfocal-length-px = {F_PX}\n\
             size-px = {SIZE}\n\
             [vision]\n{vision}\n\
             [control]\nmode = \"preview\"\nperiod-s = 0.001\nstart = \"immediate\"\n\
             at-end = \"hold\"\n{}\n\
             [depth]\nmethod = \"given\"\nz0-m = 0.25\n\
             [link]\nrobot = \"{robot}\"\nreconnect-min-ms = 50\nreconnect-max-ms = 200\n\
             key-file = \"{}\"\n\
             [realtime]\ncontrol-priority = 0\nvision-priority = 0\n\
             {LOADED_MACHINE_SAFETY}\
             [telemetry]\npath = \"{}\"\n\
             [service]\nctl-socket = \"{}\"\n",
            reference.display(),
            loaded_machine_control(control),
            crate::wire::test_key_file(dir).display(),
            dir.join("telemetry.csv").display(),
            dir.join("ctl.sock").display()
        ),
    )
}

/// The `vservo run` configuration in `dir/vservo.toml` of the service and safety tests: the
/// taught reference and its frames, the sim camera, preview mode, `Z0` given (the key pose's
/// depth), telemetry in `dir/telemetry.csv` and the control socket `dir/ctl.sock`; `control`
/// and `link` are extra lines for those sections.
pub fn write_config(
    dir: &Path,
    taught: &Teaching,
    robot: &str,
    control: &str,
    link: &str,
) -> PathBuf {
    write(
        dir,
        &format!(
            "[reference]\nfile = \"{}\"\nframes = \"{}\"\n\
             [camera]\nsource = \"sim\"\nfocal-length-px = {F_PX}\nsize-px = {SIZE}\n\
             [control]\nmode = \"preview\"\n{}\n\
             [depth]\nmethod = \"given\"\nz0-m = {}\n\
             [link]\nrobot = \"{robot}\"\nreconnect-min-ms = 50\nreconnect-max-ms = 200\n\
             key-file = \"{}\"\n{link}\n\
             {LOADED_MACHINE_SAFETY}\
             [telemetry]\npath = \"{}\"\n\
             [service]\nctl-socket = \"{}\"\n",
            taught.reference_file.display(),
            taught.frames.display(),
            loaded_machine_control(control),
            KEY.z(),
            crate::wire::test_key_file(dir).display(),
            dir.join("telemetry.csv").display(),
            dir.join("ctl.sock").display()
        ),
    )
}

/// Writes `text` to `dir/vservo.toml`.
fn write(dir: &Path, text: &str) -> PathBuf {
    let config = dir.join("vservo.toml");
    std::fs::write(&config, text).unwrap_or_else(|e| panic!("{}: {e}", config.display()));
    config
}

/// A link key for one in-process test: a new key in `temp_dir(name)/link.key`, a file only
/// its owner can read, and the key itself (for sim-robot).
#[must_use]
pub fn link_key_file(name: &str) -> (PathBuf, vservo_proto::Psk) {
    let key_file = crate::temp_dir(name).join("link.key");
    let key = vservo_proto::write_new_key_file(&key_file)
        .unwrap_or_else(|e| panic!("{}: {e}", key_file.display()));
    (key_file, key)
}

/// The daemon's configuration for its in-process tests (`vservo_daemon::Daemon::start` with
/// the reference in [`vservo_daemon::Options`]): `reference.file = "in-memory"`, a
/// `size`-px camera, the robot at `robot` with the link key `key_file`, normal scheduling.
/// `control` and `link` are extra lines of those sections (`control` must set `start`), `more`
/// further sections.
#[must_use]
pub fn in_process_config(
    size: usize,
    robot: &str,
    key_file: &Path,
    control: &str,
    link: &str,
    more: &str,
) -> vservo_daemon::Config {
    let text = format!(
        "[reference]\nfile = \"in-memory\"\n[camera]\nsize-px = {size}\n\
         [control]\n{control}\n\
         [link]\nrobot = \"{robot}\"\nkey-file = \"{}\"\n{link}\n\
         [realtime]\ncontrol-priority = 0\nvision-priority = 0\n{more}",
        key_file.display()
    );
    vservo_daemon::Config::parse(&text, "in-process test").unwrap_or_else(|e| panic!("{e}\n{text}"))
}

/// sim-robot's configuration for the daemon's in-process tests: the procedural texture, a
/// 128×128 camera without supersampling (cheap to render), link key `key`. Serve it with
/// [`sim_robot::loopback::Loopback`].
#[must_use]
pub fn small_sim(key: vservo_proto::Psk) -> sim_robot::server::SimConfig {
    let mut sim = sim_robot::server::SimConfig::with_texture(
        sim_robot::render::Texture::procedural(crate::TEXTURE_SEED),
        key,
    );
    sim.camera.width = 128;
    sim.camera.height = 128;
    sim.camera.supersample = 1;
    sim
}
