//! The wall clock, in one place.

use std::time::{SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};

/// Microseconds since the Unix epoch.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default, Serialize, Deserialize,
)]
pub struct UnixMicros(pub u64);

impl UnixMicros {
    /// This machine's wall clock now (0 before the epoch, saturating far after it).
    pub fn now() -> Self {
        Self(
            SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .map_or(0, |d| u64::try_from(d.as_micros()).unwrap_or(u64::MAX)),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn now_is_after_2020_and_monotone_enough() {
        let a = UnixMicros::now();
        let b = UnixMicros::now();
        assert!(a.0 > 1_577_836_800_000_000, "{a:?}");
        assert!(b >= a);
    }
}
