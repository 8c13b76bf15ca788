//! The daemon as a library, started in-process with a config struct against an in-process
//! sim-robot (how `vservo demo` runs it): the link reconnects after the robot drops it, and a
//! stop ends the run with a Stop.

use std::time::{Duration, Instant};

use sim_robot::render::Texture;
use sim_robot::server::{self, SimConfig};
use vservo_control::Feature;
use vservo_daemon::{Config, Daemon, Options, State};
use vservo_reference::{Metadata, Reference, Sample};

fn still_reference(seconds: f64) -> Reference {
    let n = (seconds / 0.125) as usize;
    let samples = (0..=n)
        .map(|i| Sample {
            t: i as f64 * 0.125,
            xi: Feature::KEY,
            dxi: Feature::new(0.0, 0.0, 0.0, 0.0),
            peak: 1.0,
            relay: 0,
            interpolated: false,
        })
        .collect();
    Reference::new(Metadata::new(128, 128, 0.125), samples).unwrap()
}

#[test]
fn link_reconnects_after_the_robot_drops_it_and_stop_ends_the_run() {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .unwrap();
    let listener = rt
        .block_on(tokio::net::TcpListener::bind("127.0.0.1:0"))
        .unwrap();
    let addr = listener.local_addr().unwrap();
    let mut sim = SimConfig::with_texture(Texture::procedural(7));
    sim.camera.width = 128;
    sim.camera.height = 128;
    sim.camera.supersample = 1;
    sim.faults.close_after_s = Some(0.8);
    let (quit_tx, quit_rx) = tokio::sync::oneshot::channel::<()>();
    let robot = rt.spawn(server::run(listener, sim, async {
        quit_rx.await.ok();
    }));

    let cfg = Config::parse(
        &format!(
            "[reference]\nfile = \"in-memory\"\n[camera]\nsize-px = 128\n\
             [link]\nrobot = \"{addr}\"\nreconnect-min-ms = 50\nreconnect-max-ms = 200\n\
             [realtime]\ncontrol-priority = 0\nvision-priority = 0\n"
        ),
        "test",
    )
    .unwrap();
    let handle = Daemon::start(
        cfg,
        Options {
            reference: Some(still_reference(10.0)),
            ..Options::default()
        },
    )
    .unwrap();
    let deadline = Instant::now() + Duration::from_secs(8);
    let mut saw_running = false;
    let mut saw_down_after_running = false;
    while Instant::now() < deadline {
        let s = handle.status();
        saw_running |= s.state == State::Running;
        saw_down_after_running |= saw_running && s.state == State::LinkDown;
        if saw_down_after_running && s.state == State::Running {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let summary = handle.shutdown().unwrap();
    quit_tx.send(()).ok();
    rt.block_on(robot).unwrap().unwrap();
    println!("{summary:?}");
    assert!(
        saw_down_after_running,
        "never saw the link go down while running"
    );
    assert!(summary.connects >= 2, "connects {}", summary.connects);
    assert_eq!(summary.final_state, State::Stopped);
    assert!(summary.frames_processed > 0 && summary.commands > 0);
}
