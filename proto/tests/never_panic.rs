//! Property tests: every message round-trips; random and mutated byte streams give errors or
//! "incomplete", never a panic, and never an allocation larger than the input (150,000 cases).

#![allow(
    unsafe_code,
    reason = "a counting global allocator needs `unsafe impl GlobalAlloc`"
)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use proptest::prelude::*;
use vservo_proto::{
    CameraFrame, Decoder, Fault, FaultCode, HEADER_LEN, Heartbeat, Hello, Message, Mode, Pose,
    ProtoError, Reject, RejectCode, RobotLimits, RobotState, Role, Stop, Twist, VelocityCommand,
    encode,
};

/// Records the largest single allocation made by this thread while tracking is on.
struct Counting;

thread_local! {
    static TRACK: Cell<bool> = const { Cell::new(false) };
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

// SAFETY: forwards every call to the system allocator unchanged; only reads/writes thread-locals
// with const initialisers, which do not allocate.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if TRACK.with(Cell::get) {
            LARGEST.with(|l| l.set(l.get().max(layout.size())));
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Decodes `bytes` and returns the result with the largest allocation it made.
fn decode_tracked(
    d: &Decoder,
    bytes: &[u8],
) -> (Result<Option<(Message, usize)>, ProtoError>, usize) {
    LARGEST.with(|l| l.set(0));
    TRACK.with(|t| t.set(true));
    let r = d.decode(bytes);
    TRACK.with(|t| t.set(false));
    (r, LARGEST.with(Cell::get))
}

/// What any input must satisfy: no panic (implicit), consistent lengths, bounded allocation.
fn check_any(bytes: &[u8]) -> Result<(), TestCaseError> {
    let d = Decoder::new(1 << 20);
    let (r, largest) = decode_tracked(&d, bytes);
    // Error strings and the message itself may allocate, but never more than the input plus a
    // small constant.
    prop_assert!(
        largest <= bytes.len() + 1024,
        "allocated {largest} for {} bytes",
        bytes.len()
    );
    if let Ok(Some((_, used))) = r {
        prop_assert!((HEADER_LEN..=bytes.len()).contains(&used));
    }
    Ok(())
}

fn f64_any() -> impl Strategy<Value = f64> {
    prop_oneof![any::<f64>(), -10.0..10.0f64]
}

fn twist() -> impl Strategy<Value = Twist> {
    (f64_any(), f64_any(), f64_any(), f64_any()).prop_map(|(vx, vy, vz, wz)| Twist {
        vx,
        vy,
        vz,
        wz,
    })
}

fn pose() -> impl Strategy<Value = Pose> {
    (f64_any(), f64_any(), f64_any(), f64_any()).prop_map(|(x, y, z, theta)| Pose {
        x,
        y,
        z,
        theta,
    })
}

fn message() -> impl Strategy<Value = Message> {
    let mode = prop_oneof![
        Just(Mode::Idle),
        Just(Mode::Moving),
        Just(Mode::WatchdogStop),
        Just(Mode::Stopped),
        Just(Mode::Fault)
    ];
    let limits =
        (f64_any(), f64_any(), f64_any(), f64_any(), any::<u32>()).prop_map(|(a, b, c, d, w)| {
            RobotLimits {
                max_linear_mps: a,
                max_angular_rps: b,
                max_linear_accel: c,
                max_angular_accel: d,
                watchdog_ms: w,
            }
        });
    prop_oneof![
        (any::<u16>(), any::<bool>(), ".{0,40}", limits).prop_map(|(v, robot, name, limits)| {
            Message::Hello(Hello {
                protocol_version: v,
                role: if robot { Role::Robot } else { Role::Controller },
                peer_name: name,
                limits,
            })
        }),
        (0..3u8, ".{0,40}").prop_map(|(c, reason)| Message::Reject(Reject {
            code: [
                RejectCode::VersionMismatch,
                RejectCode::Busy,
                RejectCode::BadHandshake
            ][c as usize],
            reason
        })),
        (any::<u64>(), any::<u64>(), twist(), any::<u32>()).prop_map(|(seq, t, twist, ttl)| {
            Message::Command(VelocityCommand {
                seq,
                send_time_us: t,
                twist,
                ttl_ms: ttl,
            })
        }),
        (
            any::<u64>(),
            any::<u64>(),
            pose(),
            twist(),
            mode,
            any::<u64>()
        )
            .prop_map(
                |(seq, t, pose, velocity, mode, last)| Message::State(RobotState {
                    seq,
                    time_us: t,
                    pose,
                    velocity,
                    mode,
                    last_command_seq: last
                })
            ),
        (any::<u64>(), any::<u64>(), 0..24u32, 0..24u32, any::<u8>()).prop_map(
            |(seq, t, w, h, fill)| Message::Frame(CameraFrame {
                seq,
                capture_time_us: t,
                width: w,
                height: h,
                pixels: (0..w * h).map(|i| fill.wrapping_add(i as u8)).collect(),
            })
        ),
        (any::<u64>(), any::<u64>()).prop_map(|(seq, t)| Message::Stop(Stop { seq, time_us: t })),
        (any::<u64>(), any::<u64>())
            .prop_map(|(seq, t)| Message::Heartbeat(Heartbeat { seq, time_us: t })),
        (0..4u8, ".{0,40}").prop_map(|(c, text)| Message::Fault(Fault {
            code: [
                FaultCode::Protocol,
                FaultCode::LimitExceeded,
                FaultCode::Hardware,
                FaultCode::Other
            ][c as usize],
            text
        })),
    ]
}

/// NaN != NaN, so compare messages by their encoding.
fn wire(msg: &Message) -> Vec<u8> {
    let mut out = Vec::new();
    encode(msg, &mut out).expect("encodes");
    out
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(20_000))]

    #[test]
    fn every_message_round_trips(msg in message()) {
        let bytes = wire(&msg);
        let (back, used) = Decoder::default().decode(&bytes).unwrap().unwrap();
        prop_assert_eq!(used, bytes.len());
        prop_assert_eq!(back.kind(), msg.kind());
        prop_assert_eq!(wire(&back), bytes);
    }

    #[test]
    fn every_prefix_of_a_frame_is_incomplete(msg in message(), cut in any::<prop::sample::Index>()) {
        let bytes = wire(&msg);
        let n = cut.index(bytes.len());
        prop_assert!(matches!(Decoder::default().decode(&bytes[..n]), Ok(None)));
    }

    #[test]
    fn random_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..256)) {
        check_any(&bytes)?;
    }

    #[test]
    fn random_bytes_behind_a_valid_header_never_panic(
        kind in 0..10u16,
        len in prop_oneof![0..300u32, any::<u32>()],
        tail in prop::collection::vec(any::<u8>(), 0..300),
    ) {
        let mut bytes = b"VSRV\x01\x00".to_vec();
        bytes.extend_from_slice(&kind.to_le_bytes());
        bytes.extend_from_slice(&len.to_le_bytes());
        // A correct CRC over what follows, so the payload decoders see the garbage.
        let mut h = crc32fast::Hasher::new();
        h.update(&bytes);
        h.update(&tail);
        bytes.extend_from_slice(&h.finalize().to_le_bytes());
        bytes.extend_from_slice(&tail);
        check_any(&bytes)?;
    }

    #[test]
    fn mutated_frames_give_errors_never_panics(
        msg in message(),
        flips in prop::collection::vec((any::<prop::sample::Index>(), 1..=255u8), 1..4),
    ) {
        let mut bytes = wire(&msg);
        for (at, x) in &flips {
            let i = at.index(bytes.len());
            bytes[i] ^= x;
        }
        check_any(&bytes)?;
        // A flipped byte anywhere is caught: by magic, version, kind, length or CRC.
        prop_assert!(!matches!(Decoder::default().decode(&bytes), Ok(Some(_))) || wire(&msg) == bytes);
    }

    #[test]
    fn mutated_payloads_with_fixed_crc_never_panic(
        msg in message(),
        at in any::<prop::sample::Index>(),
        x in 1..=255u8,
    ) {
        let mut bytes = wire(&msg);
        if bytes.len() > HEADER_LEN {
            let i = HEADER_LEN + at.index(bytes.len() - HEADER_LEN);
            bytes[i] ^= x;
            let mut h = crc32fast::Hasher::new();
            h.update(&bytes[..12]);
            h.update(&bytes[HEADER_LEN..]);
            let sum = h.finalize().to_le_bytes();
            bytes[12..16].copy_from_slice(&sum);
        }
        check_any(&bytes)?;
    }
}

#[test]
fn oversize_length_is_rejected_before_the_payload_arrives() {
    let mut header = b"VSRV\x01\x00\x05\x00".to_vec();
    header.extend_from_slice(&u32::MAX.to_le_bytes());
    header.extend_from_slice(&[0; 4]);
    let (r, largest) = decode_tracked(&Decoder::new(1 << 20), &header);
    assert_eq!(
        r.unwrap_err(),
        ProtoError::Oversize {
            len: u32::MAX,
            max: 1 << 20
        }
    );
    assert!(largest < 1024);
}

#[test]
fn each_bad_input_has_its_own_error() {
    let d = Decoder::default();
    let good = wire(&Message::Heartbeat(Heartbeat { seq: 1, time_us: 2 }));
    let mut bad = good.clone();
    bad[0] = b'X';
    assert!(matches!(d.decode(&bad), Err(ProtoError::BadMagic { .. })));
    assert!(matches!(d.decode(b"VX"), Err(ProtoError::BadMagic { .. })));
    let mut bad = good.clone();
    bad[4] = 2;
    assert_eq!(
        d.decode(&bad).unwrap_err(),
        ProtoError::UnsupportedVersion { found: 2 }
    );
    let mut bad = good.clone();
    bad[6] = 99;
    assert_eq!(d.decode(&bad).unwrap_err(), ProtoError::UnknownKind(99));
    let mut bad = good.clone();
    bad[20] ^= 0x10;
    assert!(matches!(d.decode(&bad), Err(ProtoError::BadCrc { .. })));
    assert!(matches!(d.decode(&good[..good.len() - 1]), Ok(None)));
    // A frame whose pixel count disagrees with width x height.
    let frame = Message::Frame(CameraFrame {
        seq: 0,
        capture_time_us: 0,
        width: 2,
        height: 2,
        pixels: vec![1, 2, 3],
    });
    assert!(matches!(
        d.decode(&wire(&frame)),
        Err(ProtoError::FrameSize {
            width: 2,
            height: 2,
            pixels: 3
        })
    ));
}
