//! A blocking peer speaking vservo's wire format over one TCP connection, for tests that play
//! the robot (a fake robot PC the daemon connects to) or a controller (a raw client of
//! sim-robot), and byte-level faults: [`Peer::send_raw`] sends anything. Shared by the
//! end-to-end tests and `sim-robot/tests/server.rs` (through `#[path]`).
#![allow(dead_code, reason = "each test binary uses a different subset")]

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::time::{Duration, Instant};

use vservo_proto::{
    Decoder, Hello, Message, PROTOCOL_VERSION, RobotLimits, RobotState, Role, encode, now_us,
};

/// One connection with a read buffer.
pub struct Peer {
    /// The socket (e.g. to half-close it).
    pub stream: TcpStream,
    buf: Vec<u8>,
    decoder: Decoder,
}

impl Peer {
    /// Wraps an open connection (50 ms read timeout, no Nagle).
    pub fn new(stream: TcpStream) -> Self {
        stream
            .set_read_timeout(Some(Duration::from_millis(50)))
            .unwrap();
        stream.set_nodelay(true).unwrap();
        Self {
            stream,
            buf: Vec::new(),
            decoder: Decoder::default(),
        }
    }

    /// Connects to `addr`.
    pub fn connect(addr: &str) -> Self {
        Self::new(TcpStream::connect(addr).unwrap())
    }

    /// The next connection on `listener` within `timeout`; `None` if nobody connected.
    pub fn accept(listener: &TcpListener, timeout: Duration) -> Option<Self> {
        listener.set_nonblocking(true).unwrap();
        let deadline = Instant::now() + timeout;
        loop {
            match listener.accept() {
                Ok((stream, _)) => {
                    stream.set_nonblocking(false).unwrap();
                    return Some(Self::new(stream));
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
                Err(e) => panic!("accept: {e}"),
            }
            if Instant::now() >= deadline {
                return None;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Encodes and sends `msg`.
    pub fn send(&mut self, msg: &Message) {
        let mut out = Vec::new();
        encode(msg, &mut out).unwrap();
        self.stream.write_all(&out).unwrap();
    }

    /// Sends `bytes` as they are.
    pub fn send_raw(&mut self, bytes: &[u8]) {
        self.stream.write_all(bytes).unwrap();
    }

    /// The next message, `None` on timeout, `Err` when the other end closed the connection or
    /// sent something that does not decode.
    pub fn recv(&mut self, timeout: Duration) -> Result<Option<Message>, String> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some((msg, used)) = self.decoder.decode(&self.buf).map_err(|e| e.to_string())? {
                self.buf.drain(..used);
                return Ok(Some(msg));
            }
            if Instant::now() > deadline {
                return Ok(None);
            }
            let mut chunk = [0u8; 65536];
            match self.stream.read(&mut chunk) {
                Ok(0) => return Err("closed".into()),
                Ok(n) => self.buf.extend_from_slice(&chunk[..n]),
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) => {}
                Err(e) => return Err(e.to_string()),
            }
        }
    }

    /// As a controller: sends Hello and returns the robot's answer.
    pub fn hello(&mut self) -> Hello {
        match self.hello_or_busy() {
            Some(h) => h,
            None => panic!("expected the robot's Hello, got a Busy reject"),
        }
    }

    /// As a controller: sends Hello; `None` when the robot refuses because another controller
    /// is (still) connected.
    pub fn hello_or_busy(&mut self) -> Option<Hello> {
        self.send(&Message::Hello(Hello {
            protocol_version: PROTOCOL_VERSION,
            role: Role::Controller,
            peer_name: "test".into(),
            limits: RobotLimits::default(),
        }));
        match self.recv(Duration::from_secs(5)) {
            Ok(Some(Message::Hello(h))) => Some(h),
            Ok(Some(Message::Reject(r))) if r.code == vservo_proto::RejectCode::Busy => None,
            other => panic!("expected the robot's Hello, got {other:?}"),
        }
    }

    /// Connects as a controller once the robot's slot is free: a controller that has just
    /// closed its own connection may still hold it until the robot sees the close.
    pub fn connect_when_free(addr: &str) -> Self {
        let deadline = std::time::Instant::now() + Duration::from_secs(3);
        loop {
            let mut c = Self::connect(addr);
            if c.hello_or_busy().is_some() {
                return c;
            }
            assert!(
                std::time::Instant::now() < deadline,
                "the robot stayed busy for 3 s"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// As the robot: waits for the controller's Hello and answers with the robot's, like
    /// sim-robot (name "fake", its default limits).
    pub fn answer_hello(&mut self) -> Hello {
        let theirs = match self.recv(Duration::from_secs(5)) {
            Ok(Some(Message::Hello(h))) => h,
            other => panic!("expected the controller's Hello, got {other:?}"),
        };
        assert_eq!(theirs.role, Role::Controller);
        self.send(&Message::Hello(Hello {
            protocol_version: PROTOCOL_VERSION,
            role: Role::Robot,
            peer_name: "fake".into(),
            limits: RobotLimits {
                max_linear_mps: 0.5,
                max_angular_rps: 2.0,
                max_linear_accel: 5.0,
                max_angular_accel: 20.0,
                watchdog_ms: 250,
            },
        }));
        theirs
    }

    /// Messages until the other end closes (true) or `timeout` passes (false).
    pub fn drain_until_closed(&mut self, timeout: Duration) -> (Vec<Message>, bool) {
        let mut msgs = Vec::new();
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            match self.recv(Duration::from_millis(100)) {
                Ok(Some(m)) => msgs.push(m),
                Ok(None) => {}
                Err(_) => return (msgs, true),
            }
        }
        (msgs, false)
    }

    /// As a controller: a state sampled after this call (older buffered ones are skipped).
    pub fn latest_state(&mut self) -> RobotState {
        let asked = now_us();
        loop {
            let s = self.next_state();
            if s.time_us >= asked {
                return s;
            }
        }
    }

    /// As a controller: the next robot state (panics after 2 s without one).
    pub fn next_state(&mut self) -> RobotState {
        let deadline = Instant::now() + Duration::from_secs(2);
        while Instant::now() < deadline {
            if let Ok(Some(Message::State(s))) = self.recv(Duration::from_millis(100)) {
                return s;
            }
        }
        panic!("no state within 2 s");
    }
}
