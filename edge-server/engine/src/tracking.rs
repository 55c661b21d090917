//! Tracking along a flight: the previous fix and the velocity between fixes predict where the
//! next photo was taken, so it is matched against a small region (faster, and a far-away
//! look-alike cannot win). When the prior fails, the map is searched again without it (through
//! retrieval), and a fix found so starts a new track. The headings the fixes recover also
//! calibrate the compass: its bias (often 15-30 deg, steady over a flight) is taken out of the
//! next photo's heading, so the first attempt is usually the right one and no refinement is
//! needed.

use crate::localizer::{Localizer, PhotoRequest};
use crate::outcome::Outcome;
use wildfix_geo::Fix;
use wildfix_geo::Prior;
use wildfix_geo::{EastNorth, Heading, LatLon, Metres};

/// How the prior grows with time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackerParams {
    /// Prior radius right after a fix, metres.
    pub base_radius_m: f64,
    /// Speed bound used before a velocity is known, m/s.
    pub max_speed_mps: f64,
    /// Unmodelled acceleration once a velocity is known, m/s^2.
    pub max_accel_mps2: f64,
    /// Beyond this gap since the last fix, the prior is dropped.
    pub max_gap_s: f64,
}

impl Default for TrackerParams {
    fn default() -> Self {
        Self {
            base_radius_m: 30.0,
            max_speed_mps: 20.0,
            max_accel_mps2: 3.0,
            max_gap_s: 30.0,
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct TrackPoint {
    t: f64,
    position: LatLon,
    error: Metres,
}

/// Per-drone state: last fix and velocity estimate.
#[derive(Debug, Clone, Default)]
pub struct Tracker {
    params: TrackerParams,
    last: Option<TrackPoint>,
    velocity: Option<EastNorth>,
    /// Recovered minus reported heading, smoothed over the fixes, degrees.
    compass_bias_deg: Option<f64>,
}

impl Tracker {
    /// A tracker with no history.
    pub fn new(params: TrackerParams) -> Self {
        Self {
            params,
            last: None,
            velocity: None,
            compass_bias_deg: None,
        }
    }

    /// The compass bias learnt so far (recovered minus reported heading), degrees.
    pub fn compass_bias_deg(&self) -> Option<f64> {
        self.compass_bias_deg
    }

    /// Takes in a fix's recovered heading against the photo's reported one.
    fn learn_compass(&mut self, reported_deg: f64, fix: &Fix) {
        let Some(reported) = Heading::from_degrees(reported_deg) else {
            return;
        };
        let observed = fix.heading.difference(reported);
        // Half-way steps: steady within a couple of fixes, not flung by one bad heading.
        let bias = self.compass_bias_deg.unwrap_or(observed);
        let step = match (Heading::from_degrees(observed), Heading::from_degrees(bias)) {
            (Some(o), Some(b)) => o.difference(b),
            _ => 0.0,
        };
        // Kept in (-180, 180].
        self.compass_bias_deg =
            Heading::from_degrees(bias + 0.5 * step).map(|h| h.difference(Heading::default()));
    }

    /// Velocity over ground (metres per second east/north), once two fixes are known.
    pub fn velocity(&self) -> Option<EastNorth> {
        self.velocity
    }

    /// The predicted position at time `t` (seconds) with a radius that contains it.
    pub fn prior(&self, t: f64) -> Option<Prior> {
        let last = self.last?;
        let dt = t - last.t;
        if !(0.0..=self.params.max_gap_s).contains(&dt) {
            return None;
        }
        let (centre, spread) = match self.velocity {
            Some(v) => {
                let moved = EastNorth {
                    east: Metres(v.east.0 * dt),
                    north: Metres(v.north.0 * dt),
                };
                (
                    last.position.moved_by(moved).ok()?,
                    0.5 * self.params.max_accel_mps2 * dt * dt + 2.0 * dt,
                )
            }
            None => (last.position, self.params.max_speed_mps * dt),
        };
        Some(Prior {
            centre,
            radius: Metres(self.params.base_radius_m + 3.0 * last.error.0 + spread),
        })
    }

    /// Forgets the last fix and the velocity (not the compass bias): the next fix starts a
    /// new track.
    fn restart(&mut self) {
        self.last = None;
        self.velocity = None;
    }

    /// Takes in the fix of the photo taken at `t`; no-fixes leave the track to widen.
    pub fn update(&mut self, t: f64, fix: &Fix) {
        if let Some(last) = self.last {
            let dt = t - last.t;
            if dt > 0.0 && dt <= self.params.max_gap_s {
                let d = last.position.offset_to(fix.position);
                let v = EastNorth {
                    east: Metres(d.east.0 / dt),
                    north: Metres(d.north.0 / dt),
                };
                // Light smoothing: a single noisy fix must not fling the prior away.
                self.velocity = Some(match self.velocity {
                    Some(old) => EastNorth {
                        east: Metres(0.5 * (old.east.0 + v.east.0)),
                        north: Metres(0.5 * (old.north.0 + v.north.0)),
                    },
                    None => v,
                });
            } else {
                self.velocity = None;
            }
        }
        self.last = Some(TrackPoint {
            t,
            position: fix.position,
            error: fix.error_estimate,
        });
    }

    /// Localizes the photo taken at `t` with the track's prior (unless the request has its
    /// own), falling back to a search without it when the prior gives no fix; a fix that
    /// search finds restarts the track.
    pub fn localize(&mut self, localizer: &Localizer, request: &PhotoRequest, t: f64) -> Outcome {
        let prior = request.prior.or_else(|| self.prior(t));
        let reported_yaw = request.yaw_deg;
        let request = &PhotoRequest {
            yaw_deg: request
                .yaw_deg
                .map(|yaw| yaw + self.compass_bias_deg.unwrap_or(0.0)),
            ..request.clone()
        };
        let mut outcome = match prior {
            Some(prior) => localizer.localize(&PhotoRequest {
                prior: Some(prior),
                ..request.clone()
            }),
            None => localizer.localize(request),
        };
        if outcome.result.is_err() && prior.is_some() && request.prior.is_none() {
            let global = localizer.localize(request);
            if global.result.is_ok() {
                // Found beyond the prior's reach: a new track starts there. The jump averaged
                // into the velocity would throw the next priors hundreds of metres off.
                self.restart();
            }
            let mut times = outcome.times;
            times += global.times;
            outcome = Outcome {
                result: global.result,
                times,
                shortlist: global.shortlist,
            };
        }
        if let Ok(fix) = &outcome.result {
            self.update(t, fix);
            if let Some(yaw) = reported_yaw {
                self.learn_compass(yaw, fix);
            }
        }
        outcome
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fix(p: LatLon) -> Fix {
        Fix {
            position: p,
            error_estimate: Metres(2.0),
            confidence: 0.9,
            heading: Heading::default(),
            inliers: 100,
        }
    }

    #[test]
    fn prior_follows_velocity_and_widens() {
        let mut tr = Tracker::new(TrackerParams::default());
        assert!(tr.prior(0.0).is_none());
        let a = LatLon::new(60.40, 22.46).unwrap();
        tr.update(0.0, &fix(a));
        let p = tr.prior(1.0).unwrap();
        assert_eq!(p.centre, a);
        assert!((p.radius.0 - (30.0 + 6.0 + 20.0)).abs() < 1e-9);
        let b = a
            .moved_by(EastNorth {
                east: Metres(10.0),
                north: Metres(0.0),
            })
            .unwrap();
        tr.update(1.0, &fix(b));
        let v = tr.velocity().unwrap();
        assert!((v.east.0 - 10.0).abs() < 1e-6 && v.north.0.abs() < 1e-6);
        let p = tr.prior(2.0).unwrap();
        assert!((b.offset_to(p.centre).east.0 - 10.0).abs() < 1e-6);
        assert!(
            tr.prior(1.0 + 31.0).is_none(),
            "too old a fix gives no prior"
        );
        assert!(tr.prior(0.5).is_none(), "no prior backwards in time");
    }

    #[test]
    fn a_restarted_track_starts_at_its_next_fix() {
        let mut tr = Tracker::new(TrackerParams::default());
        let a = LatLon::new(60.40, 22.46).unwrap();
        let east = |m| {
            a.moved_by(EastNorth {
                east: Metres(m),
                north: Metres(0.0),
            })
            .unwrap()
        };
        tr.update(0.0, &fix(a));
        tr.update(1.0, &fix(east(10.0)));
        // Relocalized 500 m on: without the restart the velocity would average in 500 m/s.
        tr.restart();
        let far = east(510.0);
        tr.update(2.0, &fix(far));
        assert!(tr.velocity().is_none());
        let p = tr.prior(3.0).unwrap();
        assert_eq!(p.centre, far);
        assert!((p.radius.0 - (30.0 + 6.0 + 20.0)).abs() < 1e-9);
        tr.update(3.0, &fix(east(520.0)));
        assert!((tr.velocity().unwrap().east.0 - 10.0).abs() < 1e-6);
    }

    #[test]
    fn compass_bias_is_learnt_across_north() {
        let mut tr = Tracker::new(TrackerParams::default());
        let a = LatLon::new(60.40, 22.46).unwrap();
        // Reported 350, recovered 10: the compass reads 20 deg low.
        for _ in 0..6 {
            tr.learn_compass(
                350.0,
                &Fix {
                    heading: Heading::from_degrees(10.0).unwrap(),
                    ..fix(a)
                },
            );
        }
        assert!((tr.compass_bias_deg().unwrap() - 20.0).abs() < 1e-9);
        // One wild heading moves it half-way at most.
        tr.learn_compass(
            0.0,
            &Fix {
                heading: Heading::from_degrees(200.0).unwrap(),
                ..fix(a)
            },
        );
        assert!((tr.compass_bias_deg().unwrap() - 20.0).abs() <= 90.0 + 1e-9);
    }
}
