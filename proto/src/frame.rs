//! Framing: header, CRC, bincode payload, and the incremental decoder.

use bincode::config::{Configuration, Fixint, Limit, LittleEndian};

use crate::message::{
    CameraFrame, Fault, Heartbeat, Hello, Kind, Message, Reject, RobotState, Stop, VelocityCommand,
};

/// First four bytes of every frame.
pub const MAGIC: [u8; 4] = *b"VSRV";
/// The protocol version this crate speaks.
pub const PROTOCOL_VERSION: u16 = 1;
/// Length of the fixed frame header in bytes.
pub const HEADER_LEN: usize = 16;
/// Default largest payload a [`Decoder`] accepts: 4 MiB (a 2048×2048 gray frame fits).
pub const DEFAULT_MAX_PAYLOAD: u32 = 4 << 20;
/// Hard ceiling for any decoder maximum and for any single allocation while decoding.
const HARD_MAX_PAYLOAD: usize = 16 << 20;

/// bincode 2: little-endian, fixed-width integers, and no container larger than the ceiling.
type Config = Configuration<LittleEndian, Fixint, Limit<HARD_MAX_PAYLOAD>>;
const CONFIG: Config = bincode::config::standard()
    .with_little_endian()
    .with_fixed_int_encoding()
    .with_limit::<HARD_MAX_PAYLOAD>();

/// Everything that can be wrong with bytes on the wire.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ProtoError {
    /// The frame does not start with [`MAGIC`].
    #[error("bad magic {found:02x?}, expected {MAGIC:02x?}")]
    BadMagic {
        /// The bytes found (as many as were there, up to four).
        found: Vec<u8>,
    },
    /// The header's version is not [`PROTOCOL_VERSION`].
    #[error("unsupported protocol version {found}, this side speaks {PROTOCOL_VERSION}")]
    UnsupportedVersion {
        /// The version in the header.
        found: u16,
    },
    /// The header's kind code is unknown.
    #[error("unknown message kind {0}")]
    UnknownKind(u16),
    /// The payload length exceeds the decoder's maximum.
    #[error("payload of {len} bytes exceeds the maximum of {max}")]
    Oversize {
        /// The length in the header.
        len: u32,
        /// The decoder's maximum.
        max: u32,
    },
    /// The CRC does not match the bytes.
    #[error("CRC mismatch: header says {expected:#010x}, bytes give {computed:#010x}")]
    BadCrc {
        /// The CRC in the header.
        expected: u32,
        /// The CRC of the bytes received.
        computed: u32,
    },
    /// The payload does not decode as its kind.
    #[error("{kind:?} payload does not decode: {reason}")]
    Payload {
        /// The header's kind.
        kind: Kind,
        /// bincode's explanation.
        reason: String,
    },
    /// The payload decodes but leaves bytes over.
    #[error("{kind:?} payload has {extra} trailing bytes")]
    TrailingBytes {
        /// The header's kind.
        kind: Kind,
        /// How many bytes were left.
        extra: usize,
    },
    /// A camera frame whose pixel count is not width×height.
    #[error("camera frame {width}x{height} carries {pixels} pixels")]
    FrameSize {
        /// Declared width.
        width: u32,
        /// Declared height.
        height: u32,
        /// Pixels present.
        pixels: usize,
    },
    /// A message too large to frame (payload over 4 GiB or over the hard ceiling).
    #[error("message payload of {0} bytes is too large to send")]
    TooLarge(usize),
}

/// A parsed frame header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    /// Protocol version.
    pub version: u16,
    /// Raw kind code.
    pub kind: u16,
    /// Payload length in bytes.
    pub len: u32,
    /// CRC-32 over header bytes 0..12 and the payload.
    pub crc: u32,
}

impl Header {
    /// Reads a header from the first [`HEADER_LEN`] bytes; checks only the magic.
    fn parse(b: &[u8; HEADER_LEN]) -> Result<Self, ProtoError> {
        if b[0..4] != MAGIC {
            return Err(ProtoError::BadMagic {
                found: b[0..4].to_vec(),
            });
        }
        Ok(Self {
            version: u16::from_le_bytes([b[4], b[5]]),
            kind: u16::from_le_bytes([b[6], b[7]]),
            len: u32::from_le_bytes([b[8], b[9], b[10], b[11]]),
            crc: u32::from_le_bytes([b[12], b[13], b[14], b[15]]),
        })
    }
}

fn crc(header12: &[u8], payload: &[u8]) -> u32 {
    let mut h = crc32fast::Hasher::new();
    h.update(header12);
    h.update(payload);
    h.finalize()
}

/// Appends the payload of `msg` (bincode, no header) to `out`; returns its length.
pub fn encode_payload(msg: &Message, out: &mut Vec<u8>) -> Result<usize, ProtoError> {
    let start = out.len();
    let written = match msg {
        Message::Hello(m) => bincode::encode_into_std_write(m, out, CONFIG),
        Message::Reject(m) => bincode::encode_into_std_write(m, out, CONFIG),
        Message::Command(m) => bincode::encode_into_std_write(m, out, CONFIG),
        Message::State(m) => bincode::encode_into_std_write(m, out, CONFIG),
        Message::Frame(m) => bincode::encode_into_std_write(m, out, CONFIG),
        Message::Stop(m) => bincode::encode_into_std_write(m, out, CONFIG),
        Message::Heartbeat(m) => bincode::encode_into_std_write(m, out, CONFIG),
        Message::Fault(m) => bincode::encode_into_std_write(m, out, CONFIG),
    };
    // Writing into a Vec cannot fail; a failure would mean an impossible size.
    written.map_err(|_| {
        out.truncate(start);
        ProtoError::TooLarge(usize::MAX)
    })
}

/// Appends one complete frame carrying `msg` to `out` and returns the frame's length.
///
/// Allocates nothing when `out` already has the capacity (reuse one buffer per connection).
pub fn encode(msg: &Message, out: &mut Vec<u8>) -> Result<usize, ProtoError> {
    let start = out.len();
    out.extend_from_slice(&[0; HEADER_LEN]);
    let len = encode_payload(msg, out).inspect_err(|_| out.truncate(start))?;
    let Ok(len32) = u32::try_from(len) else {
        out.truncate(start);
        return Err(ProtoError::TooLarge(len));
    };
    if len > HARD_MAX_PAYLOAD {
        out.truncate(start);
        return Err(ProtoError::TooLarge(len));
    }
    let header = &mut out[start..start + HEADER_LEN];
    header[0..4].copy_from_slice(&MAGIC);
    header[4..6].copy_from_slice(&PROTOCOL_VERSION.to_le_bytes());
    header[6..8].copy_from_slice(&(msg.kind() as u16).to_le_bytes());
    header[8..12].copy_from_slice(&len32.to_le_bytes());
    let sum = crc(&out[start..start + 12], &out[start + HEADER_LEN..]);
    out[start + 12..start + HEADER_LEN].copy_from_slice(&sum.to_le_bytes());
    Ok(HEADER_LEN + len)
}

/// Incremental frame decoder with a configured maximum payload length.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Decoder {
    max_payload: u32,
}

impl Default for Decoder {
    /// A decoder accepting payloads up to [`DEFAULT_MAX_PAYLOAD`].
    fn default() -> Self {
        Self {
            max_payload: DEFAULT_MAX_PAYLOAD,
        }
    }
}

impl Decoder {
    /// A decoder accepting payloads up to `max_payload` bytes (capped at 16 MiB).
    pub fn new(max_payload: u32) -> Self {
        Self {
            max_payload: max_payload.min(HARD_MAX_PAYLOAD as u32),
        }
    }

    /// The largest payload this decoder accepts.
    pub fn max_payload(&self) -> u32 {
        self.max_payload
    }

    /// Checks the header at the start of `buf` as far as it is there.
    ///
    /// `Ok(None)`: fewer than [`HEADER_LEN`] bytes, but the ones present are a valid start.
    pub fn check_header(&self, buf: &[u8]) -> Result<Option<(Header, Kind)>, ProtoError> {
        let n = buf.len().min(4);
        if buf[..n] != MAGIC[..n] {
            return Err(ProtoError::BadMagic {
                found: buf[..n].to_vec(),
            });
        }
        let Some(head) = buf.first_chunk::<HEADER_LEN>() else {
            return Ok(None);
        };
        let header = Header::parse(head)?;
        if header.version != PROTOCOL_VERSION {
            return Err(ProtoError::UnsupportedVersion {
                found: header.version,
            });
        }
        let kind = Kind::from_code(header.kind).ok_or(ProtoError::UnknownKind(header.kind))?;
        if header.len > self.max_payload {
            return Err(ProtoError::Oversize {
                len: header.len,
                max: self.max_payload,
            });
        }
        Ok(Some((header, kind)))
    }

    /// Decodes the frame at the start of `buf`.
    ///
    /// Returns `Ok(Some((message, bytes_used)))` for a complete valid frame, `Ok(None)` when more
    /// bytes are needed, and an error when the bytes can never be a valid frame (the caller
    /// should then drop the connection: there is no resynchronisation).
    pub fn decode(&self, buf: &[u8]) -> Result<Option<(Message, usize)>, ProtoError> {
        let Some((header, kind)) = self.check_header(buf)? else {
            return Ok(None);
        };
        let total = HEADER_LEN + header.len as usize;
        let Some(frame) = buf.get(..total) else {
            return Ok(None);
        };
        let payload = &frame[HEADER_LEN..];
        let computed = crc(&frame[..12], payload);
        if computed != header.crc {
            return Err(ProtoError::BadCrc {
                expected: header.crc,
                computed,
            });
        }
        let msg = decode_payload(kind, payload)?;
        Ok(Some((msg, total)))
    }
}

fn decode_as<T: bincode::Decode<()>>(kind: Kind, payload: &[u8]) -> Result<T, ProtoError> {
    let (value, used) =
        bincode::decode_from_slice::<T, _>(payload, CONFIG).map_err(|e| ProtoError::Payload {
            kind,
            reason: e.to_string(),
        })?;
    if used != payload.len() {
        return Err(ProtoError::TrailingBytes {
            kind,
            extra: payload.len() - used,
        });
    }
    Ok(value)
}

/// Checks that the `u64` count at `offset` (a string or byte container) fits in what is left of
/// the payload, so that decoding never allocates more than the frame itself carries.
fn check_container(kind: Kind, payload: &[u8], offset: usize) -> Result<(), ProtoError> {
    let count = payload
        .get(offset..offset + 8)
        .map(|b| u64::from_le_bytes(b.try_into().unwrap_or([0xff; 8])));
    match count {
        Some(n) if n <= (payload.len() - offset - 8) as u64 => Ok(()),
        Some(n) => Err(ProtoError::Payload {
            kind,
            reason: format!("container of {n} bytes at offset {offset} exceeds the payload"),
        }),
        None => Err(ProtoError::Payload {
            kind,
            reason: format!("payload ends before offset {}", offset + 8),
        }),
    }
}

fn decode_payload(kind: Kind, payload: &[u8]) -> Result<Message, ProtoError> {
    match kind {
        Kind::Hello => check_container(kind, payload, 6)?,
        Kind::Reject | Kind::Fault => check_container(kind, payload, 4)?,
        Kind::Frame => check_container(kind, payload, 24)?,
        Kind::Command | Kind::State | Kind::Stop | Kind::Heartbeat => {}
    }
    Ok(match kind {
        Kind::Hello => Message::Hello(decode_as::<Hello>(kind, payload)?),
        Kind::Reject => Message::Reject(decode_as::<Reject>(kind, payload)?),
        Kind::Command => Message::Command(decode_as::<VelocityCommand>(kind, payload)?),
        Kind::State => Message::State(decode_as::<RobotState>(kind, payload)?),
        Kind::Frame => {
            let f = decode_as::<CameraFrame>(kind, payload)?;
            if (f.width as usize).checked_mul(f.height as usize) != Some(f.pixels.len()) {
                return Err(ProtoError::FrameSize {
                    width: f.width,
                    height: f.height,
                    pixels: f.pixels.len(),
                });
            }
            Message::Frame(f)
        }
        Kind::Stop => Message::Stop(decode_as::<Stop>(kind, payload)?),
        Kind::Heartbeat => Message::Heartbeat(decode_as::<Heartbeat>(kind, payload)?),
        Kind::Fault => Message::Fault(decode_as::<Fault>(kind, payload)?),
    })
}
