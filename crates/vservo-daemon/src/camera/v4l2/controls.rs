//! What the camera may change by itself, fixed when the daemon opens it (issue 14): automatic
//! exposure, gain, white balance and focus change the image between frames (a registration
//! nuisance the realism bank measures), so each is switched to manual at its current value;
//! and the frame rate is set (`VIDIOC_S_PARM`), so that the exposure priority cannot lower it.
//! Each outcome is reported for the log: a control the device does not have is not an error
//! (many cameras have no focus motor), one it refuses is a warning.

use super::{READ, WRITE, ioc};

/// `struct v4l2_control`.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy)]
pub(super) struct Control {
    pub(super) id: u32,
    pub(super) value: i32,
}

pub(super) const VIDIOC_G_CTRL: u64 = ioc(READ | WRITE, 27, size_of::<Control>());
pub(super) const VIDIOC_S_CTRL: u64 = ioc(READ | WRITE, 28, size_of::<Control>());

const CID_BASE: u32 = 0x0098_0900;
const CID_CAMERA_CLASS_BASE: u32 = 0x009a_0900;
const CID_AUTO_WHITE_BALANCE: u32 = CID_BASE + 12;
const CID_AUTOGAIN: u32 = CID_BASE + 18;
const CID_GAIN: u32 = CID_BASE + 19;
const CID_WHITE_BALANCE_TEMPERATURE: u32 = CID_BASE + 26;
const CID_EXPOSURE_AUTO: u32 = CID_CAMERA_CLASS_BASE + 1;
const CID_EXPOSURE_ABSOLUTE: u32 = CID_CAMERA_CLASS_BASE + 2;
const CID_EXPOSURE_AUTO_PRIORITY: u32 = CID_CAMERA_CLASS_BASE + 3;
const CID_FOCUS_ABSOLUTE: u32 = CID_CAMERA_CLASS_BASE + 10;
const CID_FOCUS_AUTO: u32 = CID_CAMERA_CLASS_BASE + 12;
/// `V4L2_EXPOSURE_MANUAL`.
const EXPOSURE_MANUAL: i32 = 1;

/// One automatic control: its name, its id, the value that turns it off, and the manual
/// value it leaves in use (reported).
struct Lock {
    name: &'static str,
    id: u32,
    off: i32,
    holds: Option<(&'static str, u32)>,
}

const LOCKS: [Lock; 5] = [
    Lock {
        name: "auto exposure",
        id: CID_EXPOSURE_AUTO,
        off: EXPOSURE_MANUAL,
        holds: Some(("exposure_absolute", CID_EXPOSURE_ABSOLUTE)),
    },
    Lock {
        name: "exposure priority (frame rate lowered for exposure)",
        id: CID_EXPOSURE_AUTO_PRIORITY,
        off: 0,
        holds: None,
    },
    Lock {
        name: "auto gain",
        id: CID_AUTOGAIN,
        off: 0,
        holds: Some(("gain", CID_GAIN)),
    },
    Lock {
        name: "auto white balance",
        id: CID_AUTO_WHITE_BALANCE,
        off: 0,
        holds: Some(("white_balance_temperature", CID_WHITE_BALANCE_TEMPERATURE)),
    },
    Lock {
        name: "auto focus",
        id: CID_FOCUS_AUTO,
        off: 0,
        holds: Some(("focus_absolute", CID_FOCUS_ABSOLUTE)),
    },
];

/// Reads and writes controls by id; errors are `errno` values (the device's ioctls, or a
/// fake one in tests).
pub(super) trait Controls {
    fn get(&mut self, id: u32) -> Result<i32, i32>;
    fn set(&mut self, id: u32, value: i32) -> Result<(), i32>;
}

/// What locking one control did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) enum Outcome {
    /// Switched off (or already off); the manual value in use, when the device reports one.
    Locked {
        /// The manual control and its value, e.g. `("exposure_absolute", 156)`.
        holds: Option<(&'static str, i32)>,
    },
    /// The device has no such control (`EINVAL`).
    Absent,
    /// The device has it but refused to switch it off (its `errno`).
    Refused(i32),
}

/// One control's report, for the log.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) struct Report {
    /// The control, e.g. `auto exposure`.
    pub(super) name: &'static str,
    /// What happened.
    pub(super) outcome: Outcome,
}

impl std::fmt::Display for Report {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.outcome {
            Outcome::Locked {
                holds: Some((n, v)),
            } => write!(f, "{}: off, {n} = {v}", self.name),
            Outcome::Locked { holds: None } => write!(f, "{}: off", self.name),
            Outcome::Absent => write!(f, "{}: not on this device", self.name),
            Outcome::Refused(e) => write!(
                f,
                "{}: the device refused to switch it off ({}); frames may change between \
                 themselves",
                self.name,
                std::io::Error::from_raw_os_error(*e)
            ),
        }
    }
}

/// Switches every automatic control of [`LOCKS`] off, in order (exposure before its
/// priority), and reports each.
pub(super) fn lock(dev: &mut impl Controls) -> [Report; LOCKS.len()] {
    LOCKS.each_ref().map(|l| {
        let outcome = match dev.get(l.id) {
            Err(libc::EINVAL) => Outcome::Absent,
            Err(e) => Outcome::Refused(e),
            Ok(v) if v == l.off => Outcome::Locked {
                holds: held(dev, l),
            },
            Ok(_) => match dev.set(l.id, l.off) {
                Ok(()) => Outcome::Locked {
                    holds: held(dev, l),
                },
                Err(e) => Outcome::Refused(e),
            },
        };
        Report {
            name: l.name,
            outcome,
        }
    })
}

fn held(dev: &mut impl Controls, l: &Lock) -> Option<(&'static str, i32)> {
    let (name, id) = l.holds?;
    dev.get(id).ok().map(|v| (name, v))
}

/// `struct v4l2_fract`.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy)]
pub(super) struct Fract {
    pub(super) numerator: u32,
    pub(super) denominator: u32,
}

/// `struct v4l2_captureparm`.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy)]
pub(super) struct CaptureParm {
    pub(super) capability: u32,
    pub(super) capturemode: u32,
    pub(super) timeperframe: Fract,
    pub(super) extendedmode: u32,
    pub(super) readbuffers: u32,
    pub(super) reserved: [u32; 4],
}

/// `struct v4l2_streamparm`: the type and a 200-byte union.
#[repr(C)]
#[derive(Clone, Copy)]
pub(super) struct StreamParm {
    pub(super) type_: u32,
    pub(super) parm: StreamParmUnion,
}

#[repr(C)]
#[derive(Clone, Copy)]
pub(super) union StreamParmUnion {
    pub(super) capture: CaptureParm,
    raw: [u8; 200],
}

impl StreamParm {
    pub(super) fn capture(type_: u32, timeperframe: Fract) -> Self {
        Self {
            type_,
            parm: StreamParmUnion {
                capture: CaptureParm {
                    timeperframe,
                    ..CaptureParm::default()
                },
            },
        }
    }
}

pub(super) const VIDIOC_G_PARM: u64 = ioc(READ | WRITE, 21, size_of::<StreamParm>());
pub(super) const VIDIOC_S_PARM: u64 = ioc(READ | WRITE, 22, size_of::<StreamParm>());
/// `V4L2_CAP_TIMEPERFRAME`: the driver lets the frame interval be set.
pub(super) const CAP_TIMEPERFRAME: u32 = 0x1000;

const _: () = assert!(size_of::<Control>() == 8);
const _: () = assert!(size_of::<StreamParm>() == 204);

/// The frame interval asked for `hz` frames per second, as a fraction of seconds (1/hz with
/// a denominator in thousandths: 29.97 Hz is 1000/29970).
pub(super) fn time_per_frame(hz: f64) -> Fract {
    let milli = (hz * 1000.0).round().clamp(1.0, f64::from(u32::MAX)) as u32;
    let g = gcd(1000, milli);
    Fract {
        numerator: 1000 / g,
        denominator: milli / g,
    }
}

fn gcd(a: u32, b: u32) -> u32 {
    if b == 0 { a } else { gcd(b, a % b) }
}

#[cfg(test)]
mod tests {
    use std::collections::HashMap;

    use super::*;

    /// A device with some controls, some of which refuse to be set.
    struct Fake {
        values: HashMap<u32, i32>,
        refuse: Vec<u32>,
    }

    impl Controls for Fake {
        fn get(&mut self, id: u32) -> Result<i32, i32> {
            self.values.get(&id).copied().ok_or(libc::EINVAL)
        }
        fn set(&mut self, id: u32, value: i32) -> Result<(), i32> {
            if self.refuse.contains(&id) {
                return Err(libc::EBUSY);
            }
            let v = self.values.get_mut(&id).ok_or(libc::EINVAL)?;
            *v = value;
            Ok(())
        }
    }

    #[test]
    fn automatic_controls_are_switched_off_and_each_outcome_reported() {
        // A webcam: aperture-priority exposure (3), auto gain, auto white balance refusing
        // (busy), no focus motor.
        let mut dev = Fake {
            values: HashMap::from([
                (CID_EXPOSURE_AUTO, 3),
                (CID_EXPOSURE_ABSOLUTE, 156),
                (CID_EXPOSURE_AUTO_PRIORITY, 1),
                (CID_AUTOGAIN, 1),
                (CID_GAIN, 32),
                (CID_AUTO_WHITE_BALANCE, 1),
                (CID_WHITE_BALANCE_TEMPERATURE, 4600),
            ]),
            refuse: vec![CID_AUTO_WHITE_BALANCE],
        };
        let r = lock(&mut dev);
        assert_eq!(
            r.iter().map(|r| r.outcome.clone()).collect::<Vec<_>>(),
            [
                Outcome::Locked {
                    holds: Some(("exposure_absolute", 156))
                },
                Outcome::Locked { holds: None },
                Outcome::Locked {
                    holds: Some(("gain", 32))
                },
                Outcome::Refused(libc::EBUSY),
                Outcome::Absent,
            ]
        );
        assert_eq!(dev.values[&CID_EXPOSURE_AUTO], EXPOSURE_MANUAL);
        assert_eq!(dev.values[&CID_AUTOGAIN], 0);
        assert_eq!(dev.values[&CID_EXPOSURE_AUTO_PRIORITY], 0);
        assert_eq!(dev.values[&CID_AUTO_WHITE_BALANCE], 1, "refused: unchanged");
        assert_eq!(
            r[0].to_string(),
            "auto exposure: off, exposure_absolute = 156"
        );
        assert!(r[3].to_string().contains("refused"), "{}", r[3]);
        assert_eq!(r[4].to_string(), "auto focus: not on this device");
        // Already manual: left alone, still reported.
        let again = lock(&mut dev);
        assert!(matches!(again[0].outcome, Outcome::Locked { .. }));
    }

    #[test]
    fn the_ioctl_numbers_and_layouts_are_the_kernels() {
        // From <linux/videodev2.h> on 64-bit Linux.
        assert_eq!(VIDIOC_G_CTRL, 0xc008_561b);
        assert_eq!(VIDIOC_S_CTRL, 0xc008_561c);
        assert_eq!(VIDIOC_G_PARM, 0xc0cc_5615);
        assert_eq!(VIDIOC_S_PARM, 0xc0cc_5616);
        let f = time_per_frame(30.0);
        assert_eq!((f.numerator, f.denominator), (1, 30));
        let f = time_per_frame(29.97);
        assert_eq!((f.numerator, f.denominator), (100, 2997));
    }
}
