//! The `v4l2` source: a USB camera through Video4Linux2, memory-mapped streaming I/O.
//!
//! Asks the device for `GREY` or `YUYV` at the configured capture size, takes the luma and
//! centre-crops it to the registration size ([`grey_crop`], [`yuyv_crop`], unit-tested). The
//! kernel's buffer timestamp (CLOCK_MONOTONIC) is converted to the link's time base, so the
//! capture time is the exposure, not the moment the daemon read the buffer. Implemented on the
//! raw ioctls through `libc` (no V4L2 crate builds without extra system packages); every
//! `unsafe` block states why it is sound.

use std::ffi::CString;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::clock::now_us;

mod controls;

use super::FrameSink;
use crate::camera::Frame;
use crate::config::PixelFormat;
use crate::error::DaemonError;

/// Centre-crops an 8-bit gray image (`GREY`) with row stride `stride` bytes into `out`
/// (`crop.0×crop.1`; the whole image when that is its size).
///
/// # Errors
/// A message when the image is smaller than the crop or the buffer too short.
pub fn grey_crop(
    src: &[u8],
    width: usize,
    height: usize,
    stride: usize,
    crop: (usize, usize),
    out: &mut [u8],
) -> Result<(), String> {
    check(src.len(), width, height, stride, crop, out.len(), 1)?;
    let (x0, y0) = ((width - crop.0) / 2, (height - crop.1) / 2);
    for (r, line) in out.chunks_exact_mut(crop.0).enumerate() {
        let s = (y0 + r) * stride + x0;
        line.copy_from_slice(&src[s..s + crop.0]);
    }
    Ok(())
}

/// Centre-crops the luma of a packed `YUYV` (Y0 U Y1 V) image with row stride `stride` bytes
/// into `out` (`crop.0×crop.1`; the whole image's luma when that is its size).
///
/// # Errors
/// A message when the image is smaller than the crop or the buffer too short.
pub fn yuyv_crop(
    src: &[u8],
    width: usize,
    height: usize,
    stride: usize,
    crop: (usize, usize),
    out: &mut [u8],
) -> Result<(), String> {
    check(src.len(), width, height, stride, crop, out.len(), 2)?;
    let (x0, y0) = ((width - crop.0) / 2, (height - crop.1) / 2);
    for (r, line) in out.chunks_exact_mut(crop.0).enumerate() {
        let s = (y0 + r) * stride + 2 * x0;
        for (c, px) in line.iter_mut().enumerate() {
            *px = src[s + 2 * c];
        }
    }
    Ok(())
}

fn check(
    len: usize,
    width: usize,
    height: usize,
    stride: usize,
    (cw, ch): (usize, usize),
    out: usize,
    bpp: usize,
) -> Result<(), String> {
    if width < cw || height < ch {
        return Err(format!(
            "{width}×{height} is smaller than the {cw}×{ch} crop"
        ));
    }
    if stride < width * bpp || len < stride * (height - 1) + width * bpp {
        return Err(format!(
            "buffer of {len} bytes is too short for {width}×{height} with stride {stride}"
        ));
    }
    if out != cw * ch {
        return Err(format!("output holds {out} bytes, expected {cw}×{ch}"));
    }
    Ok(())
}

const fn fourcc(a: u8, b: u8, c: u8, d: u8) -> u32 {
    (a as u32) | ((b as u32) << 8) | ((c as u32) << 16) | ((d as u32) << 24)
}
const PIX_GREY: u32 = fourcc(b'G', b'R', b'E', b'Y');
const PIX_YUYV: u32 = fourcc(b'Y', b'U', b'Y', b'V');
const BUF_TYPE_VIDEO_CAPTURE: u32 = 1;
const MEMORY_MMAP: u32 = 1;
const FIELD_NONE: u32 = 1;
const CAP_VIDEO_CAPTURE: u32 = 0x1;
const CAP_STREAMING: u32 = 0x0400_0000;
const CAP_DEVICE_CAPS: u32 = 0x8000_0000;

#[repr(C)]
#[derive(Default)]
struct Capability {
    driver: [u8; 16],
    card: [u8; 32],
    bus_info: [u8; 32],
    version: u32,
    capabilities: u32,
    device_caps: u32,
    reserved: [u32; 3],
}

#[repr(C)]
#[derive(Default, Clone, Copy)]
struct PixFormat {
    width: u32,
    height: u32,
    pixelformat: u32,
    field: u32,
    bytesperline: u32,
    sizeimage: u32,
    colorspace: u32,
    priv_: u32,
    flags: u32,
    ycbcr_enc: u32,
    quantization: u32,
    xfer_func: u32,
}

/// `struct v4l2_format`: the union is 200 bytes and 8-aligned (it holds pointers).
#[repr(C)]
struct Format {
    type_: u32,
    fmt: FormatUnion,
}

#[repr(C, align(8))]
union FormatUnion {
    pix: PixFormat,
    raw: [u8; 200],
}

#[repr(C)]
#[derive(Default)]
struct RequestBuffers {
    count: u32,
    type_: u32,
    memory: u32,
    capabilities: u32,
    flags: u8,
    reserved: [u8; 3],
}

#[repr(C)]
#[derive(Default, Clone, Copy)]
struct Timecode {
    type_: u32,
    flags: u32,
    frames: u8,
    seconds: u8,
    minutes: u8,
    hours: u8,
    userbits: [u8; 4],
}

/// `struct v4l2_buffer` (64-bit layout: 88 bytes).
#[repr(C)]
#[derive(Clone, Copy)]
struct Buffer {
    index: u32,
    type_: u32,
    bytesused: u32,
    flags: u32,
    field: u32,
    timestamp: libc::timeval,
    timecode: Timecode,
    sequence: u32,
    memory: u32,
    m: u64,
    length: u32,
    reserved2: u32,
    request_fd: u32,
}

impl Buffer {
    fn new(index: u32) -> Self {
        Self {
            index,
            type_: BUF_TYPE_VIDEO_CAPTURE,
            bytesused: 0,
            flags: 0,
            field: 0,
            timestamp: libc::timeval {
                tv_sec: 0,
                tv_usec: 0,
            },
            timecode: Timecode::default(),
            sequence: 0,
            memory: MEMORY_MMAP,
            m: 0,
            length: 0,
            reserved2: 0,
            request_fd: 0,
        }
    }
}

const fn ioc(dir: u64, nr: u64, size: usize) -> u64 {
    (dir << 30) | ((size as u64) << 16) | ((b'V' as u64) << 8) | nr
}
const READ: u64 = 2;
const WRITE: u64 = 1;
const VIDIOC_QUERYCAP: u64 = ioc(READ, 0, size_of::<Capability>());
const VIDIOC_S_FMT: u64 = ioc(READ | WRITE, 5, size_of::<Format>());
const VIDIOC_REQBUFS: u64 = ioc(READ | WRITE, 8, size_of::<RequestBuffers>());
const VIDIOC_QUERYBUF: u64 = ioc(READ | WRITE, 9, size_of::<Buffer>());
const VIDIOC_QBUF: u64 = ioc(READ | WRITE, 15, size_of::<Buffer>());
const VIDIOC_DQBUF: u64 = ioc(READ | WRITE, 17, size_of::<Buffer>());
const VIDIOC_STREAMON: u64 = ioc(WRITE, 18, size_of::<libc::c_int>());
const VIDIOC_STREAMOFF: u64 = ioc(WRITE, 19, size_of::<libc::c_int>());

const _: () = assert!(size_of::<Capability>() == 104);
const _: () = assert!(size_of::<Format>() == 208);
const _: () = assert!(size_of::<RequestBuffers>() == 20);
#[cfg(target_pointer_width = "64")]
const _: () = assert!(size_of::<Buffer>() == 88);

/// An open, streaming V4L2 capture device. Unmaps and closes on drop.
pub struct Device {
    fd: libc::c_int,
    maps: Vec<(*mut libc::c_void, usize)>,
    width: usize,
    height: usize,
    stride: usize,
    format: PixelFormat,
    streaming: bool,
}

impl std::fmt::Debug for Device {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Device")
            .field("fd", &self.fd)
            .field("buffers", &self.maps.len())
            .field("width", &self.width)
            .field("height", &self.height)
            .field("format", &self.format)
            .finish()
    }
}

// SAFETY (for the `Send` below): the mapped pointers are only dereferenced by the thread that
// owns the `Device`; moving that ownership to another thread is fine.
#[expect(unsafe_code, reason = "the mmap pointers are owned, not shared")]
unsafe impl Send for Device {}

fn err(path: &Path, what: &str) -> DaemonError {
    DaemonError::Camera(format!(
        "{}: {what}: {}",
        path.display(),
        std::io::Error::last_os_error()
    ))
}

#[expect(
    unsafe_code,
    reason = "V4L2 is an ioctl interface on raw file descriptors"
)]
fn ioctl<T>(fd: libc::c_int, request: u64, arg: &mut T) -> libc::c_int {
    loop {
        // SAFETY: `arg` is a live, exclusively borrowed `#[repr(C)]` value of exactly the type
        // and size encoded in `request` (checked by the size asserts above).
        let r = unsafe { libc::ioctl(fd, request as _, std::ptr::from_mut(arg)) };
        if r == -1 && std::io::Error::last_os_error().raw_os_error() == Some(libc::EINTR) {
            continue;
        }
        return r;
    }
}

/// [`controls::Controls`] through the device's `VIDIOC_G_CTRL` / `VIDIOC_S_CTRL`.
struct FdControls(libc::c_int);

fn errno() -> i32 {
    std::io::Error::last_os_error()
        .raw_os_error()
        .unwrap_or(libc::EIO)
}

impl controls::Controls for FdControls {
    fn get(&mut self, id: u32) -> Result<i32, i32> {
        let mut c = controls::Control { id, value: 0 };
        if ioctl(self.0, controls::VIDIOC_G_CTRL, &mut c) < 0 {
            return Err(errno());
        }
        Ok(c.value)
    }

    fn set(&mut self, id: u32, value: i32) -> Result<(), i32> {
        let mut c = controls::Control { id, value };
        if ioctl(self.0, controls::VIDIOC_S_CTRL, &mut c) < 0 {
            return Err(errno());
        }
        Ok(())
    }
}

/// Sets the frame interval to `hz` (`VIDIOC_S_PARM`) and returns the rate the driver took.
///
/// # Errors
/// A message when the driver does not let the rate be set (with the rate it runs at) or
/// refuses.
#[expect(unsafe_code, reason = "reads of the union VIDIOC_G_PARM/S_PARM fill")]
fn set_frame_rate(fd: libc::c_int, hz: f64) -> Result<f64, String> {
    let rate = |p: &controls::StreamParm| {
        // SAFETY: VIDIOC_G_PARM / S_PARM on a capture type fill the `capture` member.
        let f = unsafe { p.parm.capture.timeperframe };
        if f.numerator == 0 {
            f64::NAN
        } else {
            f64::from(f.denominator) / f64::from(f.numerator)
        }
    };
    let mut p = controls::StreamParm::capture(BUF_TYPE_VIDEO_CAPTURE, controls::Fract::default());
    if ioctl(fd, controls::VIDIOC_G_PARM, &mut p) < 0 {
        return Err(format!(
            "cannot read the frame rate (VIDIOC_G_PARM: {})",
            std::io::Error::last_os_error()
        ));
    }
    // SAFETY: as above.
    if unsafe { p.parm.capture.capability } & controls::CAP_TIMEPERFRAME == 0 {
        return Err(format!(
            "the driver does not let the frame rate be set; it runs at {:.2} Hz",
            rate(&p)
        ));
    }
    let mut p = controls::StreamParm::capture(BUF_TYPE_VIDEO_CAPTURE, controls::time_per_frame(hz));
    if ioctl(fd, controls::VIDIOC_S_PARM, &mut p) < 0 {
        return Err(format!(
            "VIDIOC_S_PARM refused {hz} Hz: {}",
            std::io::Error::last_os_error()
        ));
    }
    Ok(rate(&p))
}

impl Device {
    /// Opens `path`, sets the format, locks the automatic controls, sets the frame rate and
    /// starts streaming with 4 mmap buffers. Each control's outcome and the frame rate taken
    /// are logged.
    ///
    /// # Errors
    /// [`DaemonError::Camera`] naming the device and the failed step (a missing device says
    /// "no such device").
    #[expect(unsafe_code, reason = "open/mmap of the device")]
    pub fn open(
        path: &Path,
        width: u32,
        height: u32,
        format: PixelFormat,
        frame_rate_hz: f64,
    ) -> Result<Self, DaemonError> {
        if !path.exists() {
            return Err(DaemonError::Camera(format!(
                "{}: no such device (is the camera plugged in? see `v4l2-ctl --list-devices`)",
                path.display()
            )));
        }
        let cpath = CString::new(path.as_os_str().as_encoded_bytes())
            .map_err(|_| DaemonError::Camera(format!("{}: bad path", path.display())))?;
        // SAFETY: `cpath` is a valid NUL-terminated string for the duration of the call.
        let fd = unsafe { libc::open(cpath.as_ptr(), libc::O_RDWR | libc::O_NONBLOCK) };
        if fd < 0 {
            return Err(err(path, "cannot open"));
        }
        let mut dev = Self {
            fd,
            maps: Vec::new(),
            width: 0,
            height: 0,
            stride: 0,
            format,
            streaming: false,
        };
        let mut cap = Capability::default();
        if ioctl(fd, VIDIOC_QUERYCAP, &mut cap) < 0 {
            return Err(err(path, "not a V4L2 device (VIDIOC_QUERYCAP)"));
        }
        let caps = if cap.capabilities & CAP_DEVICE_CAPS != 0 {
            cap.device_caps
        } else {
            cap.capabilities
        };
        if caps & CAP_VIDEO_CAPTURE == 0 || caps & CAP_STREAMING == 0 {
            return Err(DaemonError::Camera(format!(
                "{}: not a streaming video capture device",
                path.display()
            )));
        }
        let want = match format {
            PixelFormat::Grey => PIX_GREY,
            PixelFormat::Yuyv => PIX_YUYV,
        };
        let mut fmt = Format {
            type_: BUF_TYPE_VIDEO_CAPTURE,
            fmt: FormatUnion {
                pix: PixFormat {
                    width,
                    height,
                    pixelformat: want,
                    field: FIELD_NONE,
                    ..PixFormat::default()
                },
            },
        };
        if ioctl(fd, VIDIOC_S_FMT, &mut fmt) < 0 {
            return Err(err(path, "cannot set the format (VIDIOC_S_FMT)"));
        }
        // SAFETY: VIDIOC_S_FMT on a capture buffer type fills the `pix` member.
        let pix = unsafe { fmt.fmt.pix };
        if pix.pixelformat != want {
            return Err(DaemonError::Camera(format!(
                "{}: the device does not offer {format:?} (it answered fourcc {:?})",
                path.display(),
                String::from_utf8_lossy(&pix.pixelformat.to_le_bytes())
            )));
        }
        let bpp = if format == PixelFormat::Grey { 1 } else { 2 };
        dev.width = pix.width as usize;
        dev.height = pix.height as usize;
        dev.stride = (pix.bytesperline as usize).max(dev.width * bpp);
        let where_ = path.display();
        for r in controls::lock(&mut FdControls(fd)) {
            match r.outcome {
                controls::Outcome::Refused(_) => tracing::warn!("camera {where_}: {r}"),
                _ => tracing::info!("camera {where_}: {r}"),
            }
        }
        match set_frame_rate(fd, frame_rate_hz) {
            Ok(hz) => tracing::info!(
                "camera {where_}: frame rate {hz:.2} Hz (camera.frame-rate-hz {frame_rate_hz})"
            ),
            Err(e) => tracing::warn!("camera {where_}: {e}"),
        }
        let mut req = RequestBuffers {
            count: 4,
            type_: BUF_TYPE_VIDEO_CAPTURE,
            memory: MEMORY_MMAP,
            ..RequestBuffers::default()
        };
        if ioctl(fd, VIDIOC_REQBUFS, &mut req) < 0 || req.count == 0 {
            return Err(err(path, "no mmap buffers (VIDIOC_REQBUFS)"));
        }
        for i in 0..req.count {
            let mut buf = Buffer::new(i);
            if ioctl(fd, VIDIOC_QUERYBUF, &mut buf) < 0 {
                return Err(err(path, "VIDIOC_QUERYBUF"));
            }
            // SAFETY: mapping `length` bytes at the driver-given offset of our own fd; the
            // result is checked against MAP_FAILED and unmapped in Drop.
            let ptr = unsafe {
                libc::mmap(
                    std::ptr::null_mut(),
                    buf.length as usize,
                    libc::PROT_READ | libc::PROT_WRITE,
                    libc::MAP_SHARED,
                    fd,
                    buf.m as libc::off_t,
                )
            };
            if ptr == libc::MAP_FAILED {
                return Err(err(path, "mmap"));
            }
            dev.maps.push((ptr, buf.length as usize));
            if ioctl(fd, VIDIOC_QBUF, &mut buf) < 0 {
                return Err(err(path, "VIDIOC_QBUF"));
            }
        }
        let mut ty: libc::c_int = BUF_TYPE_VIDEO_CAPTURE as libc::c_int;
        if ioctl(fd, VIDIOC_STREAMON, &mut ty) < 0 {
            return Err(err(path, "VIDIOC_STREAMON"));
        }
        dev.streaming = true;
        Ok(dev)
    }

    /// Waits up to `timeout` for a frame; on one, centre-crops its luma into `out`
    /// (`crop.0×crop.1`) and returns its capture time (µs, link time base) and sequence
    /// number.
    ///
    /// # Errors
    /// [`DaemonError::Camera`] when the device fails.
    #[expect(unsafe_code, reason = "poll on the fd and a read of the mapped buffer")]
    pub fn next_frame(
        &mut self,
        timeout: Duration,
        crop: (usize, usize),
        out: &mut [u8],
    ) -> Result<Option<(u64, u64)>, DaemonError> {
        let mut pfd = libc::pollfd {
            fd: self.fd,
            events: libc::POLLIN,
            revents: 0,
        };
        let ms = libc::c_int::try_from(timeout.as_millis()).unwrap_or(libc::c_int::MAX);
        // SAFETY: one valid pollfd for the duration of the call.
        let r = unsafe { libc::poll(&raw mut pfd, 1, ms) };
        if r <= 0 {
            return Ok(None);
        }
        let mut buf = Buffer::new(0);
        if ioctl(self.fd, VIDIOC_DQBUF, &mut buf) < 0 {
            if std::io::Error::last_os_error().raw_os_error() == Some(libc::EAGAIN) {
                return Ok(None);
            }
            return Err(DaemonError::Camera(format!(
                "VIDIOC_DQBUF: {}",
                std::io::Error::last_os_error()
            )));
        }
        let (ptr, len) = self.maps[buf.index as usize];
        let used = (buf.bytesused as usize).min(len);
        // SAFETY: the buffer is dequeued, so the driver does not write it until we queue it
        // again below; `ptr..ptr+len` is our live mapping.
        let data = unsafe { std::slice::from_raw_parts(ptr.cast::<u8>(), used) };
        let converted = match self.format {
            PixelFormat::Grey => grey_crop(data, self.width, self.height, self.stride, crop, out),
            PixelFormat::Yuyv => yuyv_crop(data, self.width, self.height, self.stride, crop, out),
        };
        let ts = buf.timestamp;
        let seq = u64::from(buf.sequence);
        let requeue = ioctl(self.fd, VIDIOC_QBUF, &mut buf);
        converted.map_err(DaemonError::Camera)?;
        if requeue < 0 {
            return Err(DaemonError::Camera(format!(
                "VIDIOC_QBUF: {}",
                std::io::Error::last_os_error()
            )));
        }
        // Buffer timestamps are CLOCK_MONOTONIC: shift by (wall − monotonic) now.
        let mut mono = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: a valid timespec out-pointer.
        unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &raw mut mono) };
        let mono_us = mono.tv_sec * 1_000_000 + mono.tv_nsec / 1000;
        let ts_us = ts.tv_sec * 1_000_000 + ts.tv_usec;
        let age = (mono_us - ts_us).clamp(0, 10_000_000) as u64;
        Ok(Some((now_us().saturating_sub(age), seq)))
    }

    /// Captures until `stop`, handing the newest frame to `sink` once per `period`: its
    /// centre `size×size` crop, or with `full` (a calibration undistorts the frames, and its
    /// table needs the whole frame) the whole frame's luma.
    pub fn run(
        mut self,
        sink: &FrameSink,
        (size, full): (usize, bool),
        period: Duration,
        stop: &AtomicBool,
    ) {
        let mut last: Option<Instant> = None;
        let (cw, ch) = if full {
            (self.width, self.height)
        } else {
            (size, size)
        };
        while !stop.load(Ordering::Acquire) {
            let mut out = vec![0u8; cw * ch];
            match self.next_frame(Duration::from_millis(200), (cw, ch), &mut out) {
                Ok(Some((capture_us, seq))) => {
                    // Half a camera frame of tolerance so a 30 fps camera at 125 ms keeps pace.
                    if last.is_some_and(|t| t.elapsed() + period / 8 < period) {
                        continue;
                    }
                    last = Some(Instant::now());
                    sink.publish(Frame {
                        seq,
                        capture_us,
                        arrival_us: now_us(),
                        width: cw,
                        height: ch,
                        pixels: out,
                    });
                }
                Ok(None) => {}
                Err(e) => {
                    tracing::error!("camera: {e}");
                    std::thread::sleep(Duration::from_millis(200));
                }
            }
        }
    }
}

impl Drop for Device {
    #[expect(unsafe_code, reason = "munmap/close of our own mapping and fd")]
    fn drop(&mut self) {
        if self.streaming {
            let mut ty: libc::c_int = BUF_TYPE_VIDEO_CAPTURE as libc::c_int;
            ioctl(self.fd, VIDIOC_STREAMOFF, &mut ty);
        }
        for &(ptr, len) in &self.maps {
            // SAFETY: each (ptr, len) came from a successful mmap and is unmapped once.
            unsafe { libc::munmap(ptr, len) };
        }
        // SAFETY: our fd, closed once.
        unsafe { libc::close(self.fd) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yuyv_crop_takes_the_luma_of_the_centre() {
        // 4×2 YUYV, stride 8: Y = 10·row + col, chroma 200/201.
        let (w, h) = (4usize, 2usize);
        let mut src = Vec::new();
        for r in 0..h {
            for c in (0..w).step_by(2) {
                src.extend_from_slice(&[(10 * r + c) as u8, 200, (10 * r + c + 1) as u8, 201]);
            }
        }
        let mut out = [0u8; 4];
        yuyv_crop(&src, w, h, 2 * w, (2, 2), &mut out).unwrap();
        assert_eq!(out, [1, 2, 11, 12]);
    }

    #[test]
    fn grey_crop_honours_the_stride() {
        // 3×3 image in a stride of 5 (2 bytes of padding per row).
        let src = [1, 2, 3, 99, 99, 4, 5, 6, 99, 99, 7, 8, 9];
        let mut out = [0u8; 1];
        grey_crop(&src, 3, 3, 5, (1, 1), &mut out).unwrap();
        assert_eq!(out, [5]);
        let mut out = [0u8; 4];
        grey_crop(&src, 3, 3, 5, (2, 2), &mut out).unwrap();
        assert_eq!(out, [1, 2, 4, 5]);
        // The whole frame (a calibration undistorts it), and a crop that is not square.
        let mut out = [0u8; 9];
        grey_crop(&src, 3, 3, 5, (3, 3), &mut out).unwrap();
        assert_eq!(out, [1, 2, 3, 4, 5, 6, 7, 8, 9]);
        let mut out = [0u8; 3];
        grey_crop(&src, 3, 3, 5, (3, 1), &mut out).unwrap();
        assert_eq!(out, [4, 5, 6]);
    }

    #[test]
    fn short_buffers_and_small_images_are_errors() {
        let mut out = [0u8; 4];
        assert!(yuyv_crop(&[0; 7], 2, 2, 4, (2, 2), &mut out).is_err());
        assert!(grey_crop(&[0; 9], 3, 3, 3, (4, 4), &mut [0u8; 16]).is_err());
    }

    #[test]
    fn a_missing_device_is_a_clear_error() {
        let e = Device::open(
            Path::new("/dev/video-does-not-exist"),
            640,
            480,
            PixelFormat::Yuyv,
            30.0,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("/dev/video-does-not-exist") && e.contains("no such device"),
            "{e}"
        );
    }
}
