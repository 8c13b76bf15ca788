//! A smoke client for `sim-robot`: handshake, a constant velocity for one second, then silence
//! until the watchdog stops the robot; prints what it sees and saves the last camera frame.
//!
//! `cargo run -p sim-robot --example smoke_client -- 127.0.0.1:7700 [frame.png]`

use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

use vservo_proto::{
    Decoder, Hello, Message, PROTOCOL_VERSION, RobotLimits, Role, Twist, VelocityCommand, encode,
    now_us,
};

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let addr = args.next().unwrap_or_else(|| "127.0.0.1:7700".into());
    let frame_path = args.next().unwrap_or_else(|| "sim-robot-frame.png".into());
    let mut stream = TcpStream::connect(&addr)?;
    stream.set_read_timeout(Some(Duration::from_millis(10)))?;
    let mut out = Vec::new();
    let hello = Hello {
        protocol_version: PROTOCOL_VERSION,
        role: Role::Controller,
        peer_name: "smoke-client".into(),
        limits: RobotLimits::default(),
    };
    encode(&Message::Hello(hello), &mut out)?;
    stream.write_all(&out)?;

    let decoder = Decoder::default();
    let (mut buf, mut chunk) = (Vec::new(), vec![0u8; 1 << 16]);
    let start = Instant::now();
    let (mut seq, mut last_cmd, mut last_print) = (0u64, Instant::now(), Instant::now());
    let mut frames = 0;
    while start.elapsed() < Duration::from_millis(1600) {
        if start.elapsed() < Duration::from_secs(1)
            && last_cmd.elapsed() >= Duration::from_millis(20)
        {
            seq += 1;
            let twist = Twist {
                vx: 0.02,
                vy: 0.0,
                vz: 0.0,
                wz: 0.1,
            };
            out.clear();
            encode(
                &Message::Command(VelocityCommand {
                    seq,
                    send_time_us: now_us(),
                    twist,
                    ttl_ms: 250,
                }),
                &mut out,
            )?;
            stream.write_all(&out)?;
            last_cmd = Instant::now();
        }
        match stream.read(&mut chunk) {
            Ok(0) => anyhow::bail!("sim-robot closed the connection"),
            Ok(n) => buf.extend_from_slice(&chunk[..n]),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(e) => return Err(e.into()),
        }
        while let Some((msg, used)) = decoder.decode(&buf)? {
            buf.drain(..used);
            match msg {
                Message::Hello(h) => println!("robot {:?}: limits {:?}", h.peer_name, h.limits),
                Message::State(s) if last_print.elapsed() >= Duration::from_millis(200) => {
                    println!(
                        "t={:.2}s pose=({:.4}, {:.4}, {:.4}, {:.4}) mode={:?}",
                        start.elapsed().as_secs_f64(),
                        s.pose.x,
                        s.pose.y,
                        s.pose.z,
                        s.pose.theta,
                        s.mode
                    );
                    last_print = Instant::now();
                }
                Message::Frame(f) => {
                    frames += 1;
                    image::GrayImage::from_raw(f.width, f.height, f.pixels)
                        .ok_or_else(|| anyhow::anyhow!("frame size"))?
                        .save(&frame_path)?;
                }
                _ => {}
            }
        }
    }
    println!("{frames} camera frames received; the last is in {frame_path}");
    Ok(())
}
