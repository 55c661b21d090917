//! What the dispatcher keeps per drone besides its queue: the frame rate the coordinator
//! granted it (enforced with a token bucket) and the estimate of its clock offset.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use wildfix_protocol::DroneId;

/// Frames a drone may send back to back within its grant.
const BURST: f64 = 2.0;
/// The bucket refills this much faster than the grant: the agent's own pacing allows 5% of
/// capture jitter, which must never be answered as over the grant.
const RATE_SLACK: f64 = 1.1;
/// A grant not re-published for this long is forgotten (the coordinator re-publishes every
/// grant each second): with no coordinator, no limit.
const GRANT_TTL: Duration = Duration::from_secs(10);

struct Bucket {
    rate_hz: f64,
    tokens: f64,
    refilled: Instant,
    granted: Instant,
}

/// The coordinator's grants, as published on `wildfix/uav/*/assignment`.
#[derive(Default)]
pub struct Grants {
    buckets: HashMap<DroneId, Bucket>,
    pruned: Option<Instant>,
}

impl Grants {
    /// The coordinator granted `drone` at most `rate_hz` frames per second.
    pub fn grant(&mut self, drone: &DroneId, rate_hz: f32, now: Instant) {
        if self
            .pruned
            .is_none_or(|t| now.duration_since(t) >= Duration::from_secs(1))
        {
            self.buckets
                .retain(|_, b| now.duration_since(b.granted) < GRANT_TTL);
            self.pruned = Some(now);
        }
        let rate_hz = f64::from(rate_hz);
        self.buckets
            .entry(drone.clone())
            .and_modify(|b| {
                b.rate_hz = rate_hz;
                b.granted = now;
            })
            .or_insert(Bucket {
                rate_hz,
                tokens: BURST,
                refilled: now,
                granted: now,
            });
    }

    /// Whether a frame of `drone` arriving now is within its grant (always, with no grant
    /// known); the grant if it is not.
    pub fn over_grant(&mut self, drone: &DroneId, now: Instant) -> Option<f64> {
        let b = self
            .buckets
            .get_mut(drone)
            .filter(|b| now.duration_since(b.granted) < GRANT_TTL)?;
        let elapsed = now.duration_since(b.refilled).as_secs_f64();
        b.tokens = (b.tokens + elapsed * b.rate_hz * RATE_SLACK).min(BURST);
        b.refilled = now;
        if b.tokens >= 1.0 {
            b.tokens -= 1.0;
            None
        } else {
            Some(b.rate_hz)
        }
    }
}

/// The offset estimate is the best sample of the current and the previous window.
const CLOCK_WINDOW: Duration = Duration::from_secs(5);

struct Offset {
    best_us: i64,
    window_start: Instant,
    previous_us: Option<i64>,
    seen: Instant,
}

/// Each drone's clock offset, from the frames it sends.
#[derive(Default)]
pub struct ClockOffsets {
    drones: HashMap<DroneId, Offset>,
}

impl ClockOffsets {
    /// A frame of `drone` left it at `sent_us` on its own clock (capture time plus age at
    /// send) and arrived at `received_us` on the edge's. Their difference is the offset minus
    /// the network delay: the largest over a few seconds is the best estimate.
    pub fn sample(&mut self, drone: &DroneId, sent_us: u64, received_us: u64, now: Instant) {
        let sample = i64::try_from(i128::from(sent_us) - i128::from(received_us)).unwrap_or(
            if sent_us > received_us {
                i64::MAX
            } else {
                i64::MIN
            },
        );
        let o = self.drones.entry(drone.clone()).or_insert(Offset {
            best_us: sample,
            window_start: now,
            previous_us: None,
            seen: now,
        });
        let age = now.duration_since(o.window_start);
        if age >= CLOCK_WINDOW {
            o.previous_us = (age < 2 * CLOCK_WINDOW).then_some(o.best_us);
            o.best_us = sample;
            o.window_start = now;
        } else {
            o.best_us = o.best_us.max(sample);
        }
        o.seen = now;
    }

    /// The drone's clock minus the edge's, milliseconds, if it sent frames recently.
    pub fn offset_ms(&self, drone: &DroneId) -> Option<i64> {
        let o = self.drones.get(drone)?;
        Some(o.best_us.max(o.previous_us.unwrap_or(i64::MIN)) / 1000)
    }

    /// Forgets drones unseen for `idle`.
    pub fn forget_idle(&mut self, now: Instant, idle: Duration) {
        self.drones.retain(|_, o| now.duration_since(o.seen) < idle);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn id(s: &str) -> DroneId {
        DroneId::new(s).unwrap()
    }

    #[test]
    fn grant_allows_a_burst_then_its_rate() {
        let mut g = Grants::default();
        let t0 = Instant::now();
        let a = id("a");
        assert_eq!(g.over_grant(&a, t0), None, "no grant, no limit");
        g.grant(&a, 1.0, t0);
        assert_eq!(g.over_grant(&a, t0), None);
        assert_eq!(g.over_grant(&a, t0), None);
        assert_eq!(g.over_grant(&a, t0), Some(1.0), "beyond the burst");
        // Sending exactly at the grant is always allowed.
        for s in 1..100 {
            assert_eq!(g.over_grant(&a, t0 + Duration::from_secs(s)), None);
            g.grant(&a, 1.0, t0 + Duration::from_secs(s));
        }
        // Twice the grant: about every other frame is over it.
        let t1 = t0 + Duration::from_secs(100);
        let over = (0..40)
            .filter(|i| {
                let at = t1 + Duration::from_millis(500 * i);
                g.grant(&a, 1.0, at);
                g.over_grant(&a, at).is_some()
            })
            .count();
        assert!((15..=22).contains(&over), "{over}");
        // A grant the coordinator stopped re-publishing lapses.
        assert_eq!(g.over_grant(&a, t1 + Duration::from_secs(30)), None);
    }

    #[test]
    fn offset_is_the_best_recent_sample() {
        let mut c = ClockOffsets::default();
        let t0 = Instant::now();
        let d = id("d");
        let edge_us = 1_700_000_000_000_000u64;
        // The drone is 3 s behind; network delays of 40, 5 and 80 ms.
        for (i, delay_ms) in [40u64, 5, 80].into_iter().enumerate() {
            let at = t0 + Duration::from_secs(i as u64);
            let received = edge_us + i as u64 * 1_000_000;
            c.sample(&d, received - 3_000_000 - delay_ms * 1000, received, at);
        }
        assert_eq!(c.offset_ms(&d), Some(-3_005));
        // The clock is stepped forward an hour: the estimate follows within two windows.
        for s in 3..20u64 {
            let received = edge_us + s * 1_000_000;
            c.sample(
                &d,
                received + 3_600_000_000 - 20_000,
                received,
                t0 + Duration::from_secs(s),
            );
        }
        assert_eq!(c.offset_ms(&d), Some(3_599_980));
        c.forget_idle(t0 + Duration::from_secs(100), Duration::from_secs(60));
        assert_eq!(c.offset_ms(&d), None);
    }
}
