//! What the operator sees: each drone's track, last fix and recent no-fixes, each worker's
//! last status, the coordinator's grants. Fed by the Zenoh subscriptions, read by the web
//! page (as a snapshot, then as events) and the GeoJSON export. Every collection is bounded:
//! a site's publishers decide how many drones and workers there are, not how much memory
//! the view takes.

use std::collections::{BTreeMap, BTreeSet, VecDeque};

use serde::Serialize;
use serde_json::{json, Value};
use wildfix_geo::UnixMicros;
use wildfix_protocol::{
    DroneId, EdgeStatus, Fix, FixStatus, FleetReport, WorkerId, MAX_LISTED_DRONES,
    MAX_LISTED_WORKERS,
};

/// Fixes kept per track: an hour at 1 Hz (older points drop off the start)...
pub const MAX_TRACK_POINTS: usize = 3600;
/// ...and over all tracks together (beyond it the longest tracks give up their oldest), so a
/// page's snapshot and the GeoJSON stay a few MB whatever the fleet.
pub const MAX_POINTS: usize = 100_000;
/// A drone not heard of this long makes way for a new one once the view is full.
const DRONE_FORGOTTEN_MS: u64 = 600_000;
/// Recent no-fixes kept per drone, for the map's markers and their reasons.
pub const MAX_NO_FIX_MARKS: usize = 50;
/// A worker silent this long (its status is sent every second) is forgotten.
const WORKER_FORGOTTEN_US: u64 = 60_000_000;

/// One fix on a track.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct TrackPoint {
    /// The frame's sequence number.
    pub seq: u64,
    /// Latitude, degrees.
    pub lat: f64,
    /// Longitude, degrees.
    pub lon: f64,
    /// The fix's horizontal error estimate, metres.
    pub error_m: f64,
    /// When this view received it, Unix milliseconds.
    pub t_ms: u64,
}

/// A frame that gave no position, placed where the drone was last fixed (if ever).
#[derive(Debug, Clone, Serialize)]
pub struct NoFixMark {
    /// The frame's sequence number.
    pub seq: u64,
    /// Machine-readable code (`too_few_inliers`, ... or a drop's `queue_full`, ...).
    pub code: &'static str,
    /// Human-readable reason.
    pub reason: String,
    /// Whether the edge dropped the frame unprocessed (else the engine found no fix).
    pub dropped: bool,
    /// The drone's last fixed position when it happened.
    pub at: Option<(f64, f64)>,
    /// When this view received it, Unix milliseconds.
    pub t_ms: u64,
}

/// One drone as the operator sees it.
#[derive(Debug, Default)]
struct DroneView {
    /// The worker that answered its last frame.
    worker: Option<WorkerId>,
    track: VecDeque<TrackPoint>,
    no_fixes: VecDeque<NoFixMark>,
    /// The coordinator's grant, when there is a coordinator.
    granted_hz: Option<f32>,
    last_answer_ms: u64,
}

impl DroneView {
    fn last_fix(&self) -> Option<&TrackPoint> {
        self.track.back()
    }
}

/// One worker's last status.
#[derive(Debug)]
struct WorkerView {
    status: EdgeStatus,
    at_us: u64,
}

/// The whole picture.
#[derive(Debug, Default)]
pub struct Picture {
    drones: BTreeMap<DroneId, DroneView>,
    workers: BTreeMap<WorkerId, WorkerView>,
    /// Fixes held over all tracks.
    points: usize,
    /// Workers named in answers (bounded like `workers`: metric labels come from them).
    answering: BTreeSet<WorkerId>,
    /// When the coordinator last answered a fleet query.
    fleet_at_us: Option<u64>,
    /// Number of the last event: a page ignores events its snapshot already holds.
    events: u64,
    /// Whether the view has joined the site.
    joined: bool,
}

/// Why an answer or a status was not taken in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ignored {
    /// The view already follows [`MAX_LISTED_DRONES`] drones, all heard of recently.
    TooManyDrones,
    /// The view already knows [`MAX_LISTED_WORKERS`] workers.
    TooManyWorkers,
}

/// What changed with one answer, as the page's event.
pub type Event = Value;

impl Picture {
    /// Records one answer; the event to push to pages.
    pub fn answer(&mut self, fix: &Fix, now: UnixMicros) -> Result<Event, Ignored> {
        let t_ms = now.0 / 1000;
        if !self.drones.contains_key(&fix.drone_id) && self.drones.len() >= MAX_LISTED_DRONES {
            let points = &mut self.points;
            self.drones.retain(|_, d| {
                let keep = t_ms.saturating_sub(d.last_answer_ms) < DRONE_FORGOTTEN_MS;
                if !keep {
                    *points -= d.track.len();
                }
                keep
            });
            if self.drones.len() >= MAX_LISTED_DRONES {
                return Err(Ignored::TooManyDrones);
            }
        }
        if !self.answering.contains(&fix.worker_id) {
            if self.answering.len() >= MAX_LISTED_WORKERS {
                return Err(Ignored::TooManyWorkers);
            }
            self.answering.insert(fix.worker_id.clone());
        }
        self.events += 1;
        let n = self.events;
        let drone = self.drones.entry(fix.drone_id.clone()).or_default();
        drone.worker = Some(fix.worker_id.clone());
        drone.last_answer_ms = t_ms;
        let (id, worker) = (fix.drone_id.as_str(), fix.worker_id.as_str());
        let (code, reason, dropped) = match &fix.status {
            FixStatus::Fix(p) => {
                let point = TrackPoint {
                    seq: fix.seq,
                    lat: p.point.lat_deg(),
                    lon: p.point.lon_deg(),
                    error_m: p.horizontal_error.0,
                    t_ms,
                };
                if drone.track.len() == MAX_TRACK_POINTS {
                    drone.track.pop_front();
                } else {
                    self.points += 1;
                }
                drone.track.push_back(point);
                let event =
                    json!({"type": "fix", "n": n, "drone": id, "worker": worker, "fix": point});
                self.trim_points();
                return Ok(event);
            }
            FixStatus::NoFix { code, reason } => (code.as_str(), reason.clone(), false),
            FixStatus::Dropped { reason } => (
                reason.as_str(),
                format!("dropped: {}", reason.as_str()),
                true,
            ),
        };
        let mark = NoFixMark {
            seq: fix.seq,
            code,
            reason,
            dropped,
            at: drone.last_fix().map(|p| (p.lat, p.lon)),
            t_ms,
        };
        let event = json!({"type": "nofix", "n": n, "drone": id, "worker": worker, "mark": mark});
        if drone.no_fixes.len() == MAX_NO_FIX_MARKS {
            drone.no_fixes.pop_front();
        }
        drone.no_fixes.push_back(mark);
        Ok(event)
    }

    /// Drops the oldest fixes of the longest tracks while all tracks hold more than
    /// [`MAX_POINTS`].
    fn trim_points(&mut self) {
        while self.points > MAX_POINTS {
            let Some(longest) = self.drones.values_mut().max_by_key(|d| d.track.len()) else {
                return;
            };
            longest.track.pop_front();
            self.points -= 1;
        }
    }

    /// Records a worker's status; the workers forgotten meanwhile (silent for a minute).
    pub fn status(
        &mut self,
        status: EdgeStatus,
        now: UnixMicros,
    ) -> Result<Vec<WorkerId>, Ignored> {
        let mut forgotten = Vec::new();
        self.workers.retain(|id, w| {
            let keep = now.0.saturating_sub(w.at_us) < WORKER_FORGOTTEN_US;
            if !keep {
                forgotten.push(id.clone());
            }
            keep
        });
        if !self.workers.contains_key(&status.worker_id) && self.workers.len() >= MAX_LISTED_WORKERS
        {
            return Err(Ignored::TooManyWorkers);
        }
        self.workers.insert(
            status.worker_id.clone(),
            WorkerView {
                status,
                at_us: now.0,
            },
        );
        Ok(forgotten)
    }

    /// Records that the view has joined the site (the page says so).
    pub fn joined(&mut self) {
        self.joined = true;
    }

    /// Records the coordinator's fleet report: each known drone's grant.
    pub fn fleet(&mut self, report: &FleetReport, now: UnixMicros) {
        self.fleet_at_us = Some(now.0);
        for d in &report.drones {
            if let Some(drone) = self.drones.get_mut(&d.drone_id) {
                drone.granted_hz = Some(d.max_frame_rate_hz);
            }
        }
    }

    /// The side panel's figures (workers and drones with ages), pushed every second.
    pub fn panel(&self, now: UnixMicros) -> Event {
        let age_s = |t_us: u64| now.0.saturating_sub(t_us) as f64 / 1e6;
        let workers: Vec<Value> = self
            .workers
            .iter()
            .map(|(id, w)| {
                let s = &w.status;
                json!({
                    "id": id.as_str(),
                    "capacity_fps": s.capacity_fps,
                    "fps": s.frames_per_s,
                    "queue": s.queue_depth,
                    "p50_ms": s.latency_ms.p50,
                    "p95_ms": s.latency_ms.p95,
                    "status_age_s": age_s(w.at_us),
                })
            })
            .collect();
        let drones: Vec<Value> = self
            .drones
            .iter()
            .map(|(id, d)| {
                json!({
                    "id": id.as_str(),
                    "worker": d.worker.as_ref().map(WorkerId::as_str),
                    "granted_hz": d.granted_hz,
                    "fix_age_s": d.last_fix().map(|p| age_s(p.t_ms * 1000)),
                })
            })
            .collect();
        json!({
            "type": "panel",
            "workers": workers,
            "drones": drones,
            "coordinator_age_s": self.fleet_at_us.map(age_s),
            "joined": self.joined,
        })
    }

    /// Everything a page starts from: every track and mark, then the panel.
    pub fn snapshot(&self, now: UnixMicros) -> Event {
        let drones: Vec<Value> = self
            .drones
            .iter()
            .map(|(id, d)| {
                json!({
                    "id": id.as_str(),
                    "worker": d.worker.as_ref().map(WorkerId::as_str),
                    "track": d.track,
                    "no_fixes": d.no_fixes,
                })
            })
            .collect();
        json!({"type": "state", "n": self.events, "drones": drones, "panel": self.panel(now)})
    }

    /// RFC 7946 FeatureCollection: a Point per drone at its last fix (drone, worker,
    /// error_m, age_s) and a LineString per track of two fixes or more.
    pub fn geojson(&self, now: UnixMicros) -> Value {
        let position = |p: &TrackPoint| json!([round7(p.lon), round7(p.lat)]);
        let mut features = Vec::new();
        for (id, d) in &self.drones {
            let worker = d.worker.as_ref().map(WorkerId::as_str);
            if let Some(last) = d.last_fix() {
                features.push(json!({
                    "type": "Feature",
                    "geometry": {"type": "Point", "coordinates": position(last)},
                    "properties": {
                        "drone": id.as_str(),
                        "worker": worker,
                        "error_m": last.error_m,
                        "age_s": now.0.saturating_sub(last.t_ms * 1000) as f64 / 1e6,
                        "seq": last.seq,
                    },
                }));
            }
            if d.track.len() >= 2 {
                features.push(json!({
                    "type": "Feature",
                    "geometry": {
                        "type": "LineString",
                        "coordinates": d.track.iter().map(position).collect::<Vec<_>>(),
                    },
                    "properties": {"drone": id.as_str(), "worker": worker, "fixes": d.track.len()},
                }));
            }
        }
        json!({"type": "FeatureCollection", "features": features})
    }
}

/// GeoJSON positions to 7 decimals (1 cm), as RFC 7946 recommends not carrying more.
fn round7(v: f64) -> f64 {
    (v * 1e7).round() / 1e7
}

#[cfg(test)]
mod tests {
    use super::*;
    use wildfix_geo::{Degrees, LatLon, Metres};
    use wildfix_protocol::{DropReason, LatencyBreakdown, NoFixCode, Position};

    fn answer(drone: &str, seq: u64, status: FixStatus) -> Fix {
        Fix {
            drone_id: DroneId::new(drone).unwrap(),
            seq,
            worker_id: WorkerId::new("w1").unwrap(),
            status,
            latency: LatencyBreakdown::default(),
        }
    }

    fn fixed(lat: f64, lon: f64) -> FixStatus {
        FixStatus::Fix(Position {
            point: LatLon::new(lat, lon).unwrap(),
            horizontal_error: Metres(2.5),
            heading: Degrees(10.0),
            velocity: None,
            inliers: 120,
            confidence: 0.9,
        })
    }

    #[test]
    fn tracks_fixes_and_places_no_fixes_at_the_last_one() {
        let mut p = Picture::default();
        let now = UnixMicros(1_000_000_000);
        let e = p.answer(&answer("d1", 1, fixed(60.4, 22.4)), now).unwrap();
        assert_eq!(e["type"], "fix");
        p.answer(&answer("d1", 2, fixed(60.401, 22.401)), now)
            .unwrap();
        let e = p
            .answer(
                &answer(
                    "d1",
                    3,
                    FixStatus::NoFix {
                        code: NoFixCode::TooFewInliers,
                        reason: "12 inliers < 30".into(),
                    },
                ),
                now,
            )
            .unwrap();
        assert_eq!(e["mark"]["code"], "too_few_inliers");
        assert_eq!(e["mark"]["at"], json!([60.401, 22.401]));
        let e = p
            .answer(
                &answer(
                    "d2",
                    1,
                    FixStatus::Dropped {
                        reason: DropReason::QueueFull,
                    },
                ),
                now,
            )
            .unwrap();
        assert_eq!(e["mark"]["at"], Value::Null, "never fixed: no place");
        let g = p.geojson(now);
        let kinds: Vec<&str> = g["features"]
            .as_array()
            .unwrap()
            .iter()
            .map(|f| f["geometry"]["type"].as_str().unwrap())
            .collect();
        assert_eq!(kinds, ["Point", "LineString"], "d2 has no fix: no feature");
        assert_eq!(
            g["features"][0]["geometry"]["coordinates"],
            json!([22.401, 60.401]),
            "lon, lat"
        );
    }

    #[test]
    fn bounded_whatever_the_publishers_send() {
        let mut p = Picture::default();
        let now = UnixMicros(1);
        for seq in 0..(MAX_TRACK_POINTS as u64 + 10) {
            p.answer(&answer("d1", seq, fixed(60.4, 22.4)), now)
                .unwrap();
        }
        assert_eq!(
            p.drones[&DroneId::new("d1").unwrap()].track.len(),
            MAX_TRACK_POINTS
        );
        assert_eq!(
            p.drones[&DroneId::new("d1").unwrap()].track[0].seq,
            10,
            "the oldest dropped"
        );
        for i in 0..MAX_LISTED_DRONES + 5 {
            for seq in 0..300 {
                let _ = p.answer(&answer(&format!("x{i}"), seq, fixed(60.4, 22.4)), now);
            }
        }
        assert_eq!(p.drones.len(), MAX_LISTED_DRONES);
        assert_eq!(
            p.answer(&answer("late", 0, fixed(60.4, 22.4)), now),
            Err(Ignored::TooManyDrones)
        );
        let held: usize = p.drones.values().map(|d| d.track.len()).sum();
        assert_eq!(held, MAX_POINTS);
        assert_eq!(p.points, MAX_POINTS);
        // Drones silent for ten minutes make way.
        let later = UnixMicros(now.0 + DRONE_FORGOTTEN_MS * 1000);
        assert!(p
            .answer(&answer("late", 0, fixed(60.4, 22.4)), later)
            .is_ok());
        assert_eq!(p.drones.len(), 1);
        assert_eq!(p.points, 1);
    }
}
