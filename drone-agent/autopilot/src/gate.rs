//! When a fix may go to the autopilot: at most at the output rate, each fix at most once,
//! never older than the maximum fix age, and never out of time order. Between fixes nothing
//! is sent: a GPS that repeats a stale position as new would mislead the EKF.
//!
//! Times are microseconds since the Unix epoch of an injected clock, so tests need no sleeps.

use std::time::Duration;

use super::gps_input::TimedFix;

/// Output rate and age limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GateConfig {
    /// Shortest time between two messages (1 / output rate).
    pub min_interval: Duration,
    /// Oldest a fix may be (capture to send) and still be sent.
    pub max_age: Duration,
}

impl GateConfig {
    /// A gate for `rate_hz` messages a second at most and fixes up to `max_age` old.
    ///
    /// # Errors
    /// The reason, when the rate is not a positive number or the age is zero.
    pub fn new(rate_hz: f64, max_age: Duration) -> Result<Self, String> {
        if !(rate_hz.is_finite() && rate_hz > 0.0) {
            return Err(format!("output rate must be > 0 Hz, got {rate_hz}"));
        }
        if max_age.is_zero() {
            return Err("maximum fix age must be > 0".into());
        }
        Ok(Self {
            min_interval: Duration::from_secs_f64(1.0 / rate_hz),
            max_age,
        })
    }
}

/// Why a fix was not sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Discard {
    /// It was older than the maximum age when it could have gone out.
    TooOld {
        /// Its age then.
        age: Duration,
    },
    /// A newer fix arrived before the rate allowed this one out.
    Superseded,
    /// It was taken before the last fix sent.
    OutOfOrder,
}

/// The gate's state: the last send and the fix waiting for its slot.
#[derive(Debug, Clone)]
pub struct OutputGate {
    config: GateConfig,
    last_sent_at: Option<u64>,
    last_fix_time: Option<u64>,
    pending: Option<TimedFix>,
}

/// What [`OutputGate::offer`] decided.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Offered {
    /// The fix to send now, if any.
    pub send: Option<TimedFix>,
    /// A fix discarded by this offer (the offered one or the one it replaced).
    pub discarded: Option<(TimedFix, Discard)>,
}

impl OutputGate {
    /// An empty gate.
    pub fn new(config: GateConfig) -> Self {
        Self {
            config,
            last_sent_at: None,
            last_fix_time: None,
            pending: None,
        }
    }

    /// Offers a new fix at `now_us`: sent at once when the rate allows, else kept until
    /// [`Self::poll`] finds its slot (replacing an older waiting fix).
    pub fn offer(&mut self, fix: TimedFix, now_us: u64) -> Offered {
        if self.last_fix_time.is_some_and(|t| fix.time_us <= t) {
            return Offered {
                send: None,
                discarded: Some((fix, Discard::OutOfOrder)),
            };
        }
        let replaced = self
            .pending
            .replace(fix)
            .map(|old| (old, Discard::Superseded));
        let (send, too_old) = self.take_due(now_us);
        Offered {
            send,
            discarded: too_old.or(replaced),
        }
    }

    /// The waiting fix, when its slot has come; or why it was discarded.
    pub fn poll(&mut self, now_us: u64) -> (Option<TimedFix>, Option<(TimedFix, Discard)>) {
        self.take_due(now_us)
    }

    /// When the waiting fix may go out, if one is waiting.
    pub fn next_due_us(&self) -> Option<u64> {
        self.pending.map(|_| self.slot_us())
    }

    fn slot_us(&self) -> u64 {
        self.last_sent_at
            .map_or(0, |t| t + self.config.min_interval.as_micros() as u64)
    }

    fn take_due(&mut self, now_us: u64) -> (Option<TimedFix>, Option<(TimedFix, Discard)>) {
        let Some(fix) = self.pending else {
            return (None, None);
        };
        let age = Duration::from_micros(now_us.saturating_sub(fix.time_us));
        if age > self.config.max_age {
            self.pending = None;
            return (None, Some((fix, Discard::TooOld { age })));
        }
        if now_us < self.slot_us() {
            return (None, None);
        }
        self.pending = None;
        self.last_sent_at = Some(now_us);
        self.last_fix_time = Some(fix.time_us);
        (Some(fix), None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use wildfix_protocol::{Degrees, LatLon, Metres, Position};

    fn fix(time_us: u64) -> TimedFix {
        TimedFix {
            time_us,
            position: Position {
                point: LatLon::new(0.0, 0.0).unwrap(),
                horizontal_error: Metres(1.0),
                heading: Degrees(0.0),
                velocity: None,
                inliers: 50,
                confidence: 0.8,
            },
            onboard: false,
        }
    }

    fn gate() -> OutputGate {
        // 2 Hz, fixes up to 1 s old.
        OutputGate::new(GateConfig::new(2.0, Duration::from_secs(1)).unwrap())
    }

    #[test]
    fn rate_limits_and_keeps_the_newest() {
        let mut g = gate();
        assert_eq!(
            g.offer(fix(1_000_000), 1_100_000).send,
            Some(fix(1_000_000))
        );
        // 100 ms later: too early, waits for the slot at 1.6 s.
        let o = g.offer(fix(1_150_000), 1_200_000);
        assert_eq!((o.send, o.discarded), (None, None));
        assert_eq!(g.next_due_us(), Some(1_600_000));
        // A newer one replaces it.
        let o = g.offer(fix(1_300_000), 1_350_000);
        assert_eq!(o.discarded, Some((fix(1_150_000), Discard::Superseded)));
        assert_eq!(g.poll(1_500_000), (None, None));
        assert_eq!(g.poll(1_600_000).0, Some(fix(1_300_000)));
        // Sent once: nothing more until a new fix.
        assert_eq!(g.poll(5_000_000), (None, None));
        assert_eq!(g.next_due_us(), None);
    }

    #[test]
    fn old_and_out_of_order_fixes_are_never_sent() {
        let mut g = gate();
        let o = g.offer(fix(1_000_000), 2_500_000);
        assert_eq!(
            o.discarded,
            Some((
                fix(1_000_000),
                Discard::TooOld {
                    age: Duration::from_millis(1500)
                }
            ))
        );
        assert_eq!(
            g.offer(fix(3_000_000), 3_100_000).send,
            Some(fix(3_000_000))
        );
        assert_eq!(
            g.offer(fix(2_900_000), 4_000_000).discarded,
            Some((fix(2_900_000), Discard::OutOfOrder))
        );
        // A waiting fix that ages out while waiting for its slot is dropped.
        let _ = g.offer(fix(3_200_000), 3_300_000);
        assert!(matches!(
            g.poll(4_300_000),
            (None, Some((_, Discard::TooOld { .. })))
        ));
        assert!(GateConfig::new(0.0, Duration::from_secs(1)).is_err());
        assert!(GateConfig::new(5.0, Duration::ZERO).is_err());
    }
}
