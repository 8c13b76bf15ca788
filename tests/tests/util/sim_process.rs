//! A `sim-robot` child process for tests in any package: spawned with the given arguments, its
//! address read from the line it prints, stopped with SIGTERM (so its pose log is flushed) when
//! dropped.

#![allow(dead_code, reason = "each including test binary uses a part")]

use std::io::{BufRead, BufReader};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A running sim-robot binary.
pub struct SimRobot {
    child: Child,
    /// `host:port` it listens on.
    pub addr: String,
}

impl SimRobot {
    /// Runs the sim-robot binary at `bin` with `args` (which should include `--listen`) and
    /// waits for it to print the address it listens on.
    pub fn spawn(bin: &Path, args: &[&str]) -> Self {
        let mut child = Command::new(bin)
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .expect("sim-robot starts");
        let mut line = String::new();
        BufReader::new(child.stdout.take().expect("piped stdout"))
            .read_line(&mut line)
            .expect("sim-robot prints its address");
        let addr = line
            .trim()
            .strip_prefix("sim-robot listening on ")
            .unwrap_or_else(|| panic!("unexpected sim-robot output {line:?}"))
            .to_owned();
        Self { child, addr }
    }

    /// Its process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Stops it with SIGTERM (the pose log is flushed) and waits for it.
    pub fn stop(mut self) {
        self.terminate();
    }

    /// Kills it at once (SIGKILL: no goodbye on the link, the pose log is not flushed).
    pub fn kill(mut self) {
        self.child.kill().ok();
        self.child.wait().ok();
    }

    fn terminate(&mut self) {
        if matches!(self.child.try_wait(), Ok(Some(_))) {
            return;
        }
        let pid = self.child.id().to_string();
        Command::new("kill").args(["-TERM", &pid]).status().ok();
        let deadline = Instant::now() + Duration::from_secs(5);
        while Instant::now() < deadline {
            if matches!(self.child.try_wait(), Ok(Some(_))) {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        self.child.kill().ok();
        self.child.wait().ok();
    }
}

impl Drop for SimRobot {
    fn drop(&mut self) {
        self.terminate();
    }
}
