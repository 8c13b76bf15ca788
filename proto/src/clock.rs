//! The link's time base.

use std::time::{SystemTime, UNIX_EPOCH};

/// Microseconds since the UNIX epoch on this machine's clock: the unit of every `*_us` field.
///
/// Both ends of a link must share the time base (one machine in tests; PTP or chrony between a
/// robot PC and the controller). Saturates at 0 for a clock set before 1970.
pub fn now_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_micros()).unwrap_or(u64::MAX))
}
