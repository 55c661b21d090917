//! The coordinator's picture of the swarm and its assignment policy, with no networking:
//! events go in ([`SwarmView::worker_up`], [`SwarmView::status`], [`SwarmView::fix`], ...),
//! assignments come out of [`SwarmView::plan`]. Time is passed in, so tests need no clock.
//!
//! Policy, in order: a drone goes to a live worker whose map covers its last fix (any live
//! worker when none does or its position is unknown); it stays where it is while that worker
//! is alive and covers it (its track lives there); a new or orphaned drone goes to the
//! candidate with the fewest drones per unit of capacity; an overloaded worker sheds one drone
//! per plan to a less loaded candidate; each worker's capacity is shared equally among its
//! drones as their maximum frame rate, so the offered load stays below what it can serve.

use std::collections::{BTreeMap, HashMap};
use std::time::{Duration, Instant};

use wildfix_protocol::{
    Assignment, DroneId, DroneSummary, EdgeStatus, Fix, FixStatus, FleetReport, LastFix, LatLon,
    Metres, WorkerId, MAX_ASSIGNED_FPS, MAX_LISTED_DRONES, MAX_LISTED_WORKERS,
};

/// Tunables of the policy.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyParams {
    /// Share of a worker's capacity handed out as frame rates (the rest absorbs bursts).
    pub headroom: f32,
    /// Lowest rate ever granted, Hz: a drone keeps some fixes however loaded the swarm is.
    pub min_rate_hz: f32,
    /// Highest rate granted, Hz.
    pub max_rate_hz: f32,
    /// After (re)starting, assignments wait this long so heartbeats can say who serves whom.
    pub warmup: Duration,
    /// A drone moved for load is not moved again for load within this time.
    pub move_cooldown: Duration,
    /// An offline drone is forgotten after this long.
    pub forget_after: Duration,
    /// A rate change smaller than this fraction is not worth telling the drone.
    pub rate_hysteresis: f32,
}

impl Default for PolicyParams {
    fn default() -> Self {
        Self {
            headroom: 0.8,
            min_rate_hz: 0.05,
            max_rate_hz: 10.0,
            warmup: Duration::from_millis(1500),
            move_cooldown: Duration::from_secs(5),
            forget_after: Duration::from_secs(60),
            rate_hysteresis: 0.1,
        }
    }
}

/// Capacity assumed for a live worker before its first heartbeat, frames per second.
const UNKNOWN_CAPACITY_FPS: f32 = 1.0;

#[derive(Debug, Clone)]
struct WorkerState {
    status: Option<EdgeStatus>,
}

impl WorkerState {
    fn capacity(&self) -> f32 {
        self.status
            .as_ref()
            .map_or(UNKNOWN_CAPACITY_FPS, |s| s.capacity_fps)
            .max(0.01)
    }

    fn covers(&self, p: Option<LatLon>) -> bool {
        match (p, &self.status) {
            (Some(p), Some(s)) => s.coverage.contains(p),
            _ => false,
        }
    }
}

#[derive(Debug, Clone)]
struct DroneState {
    online: bool,
    /// When it went offline.
    offline_since: Option<Instant>,
    last_fix: Option<(LatLon, Metres, Instant)>,
    assignment: Option<Assignment>,
    moved_at: Option<Instant>,
}

/// Everything the coordinator knows, rebuilt from liveliness and heartbeats after a restart.
#[derive(Debug)]
pub struct SwarmView {
    params: PolicyParams,
    started: Instant,
    workers: BTreeMap<WorkerId, WorkerState>,
    drones: BTreeMap<DroneId, DroneState>,
}

impl SwarmView {
    /// An empty view starting at `now`.
    pub fn new(params: PolicyParams, now: Instant) -> Self {
        Self {
            params,
            started: now,
            workers: BTreeMap::new(),
            drones: BTreeMap::new(),
        }
    }

    /// A worker's liveliness token appeared.
    pub fn worker_up(&mut self, id: WorkerId) {
        self.workers
            .entry(id)
            .or_insert(WorkerState { status: None });
    }

    /// A worker's liveliness token disappeared: it is dead or gone.
    pub fn worker_down(&mut self, id: &WorkerId) {
        self.workers.remove(id);
    }

    /// A heartbeat. A worker is only considered alive through its token, so a heartbeat of an
    /// unknown worker is kept only once its token is seen. Drones it lists that the view has no
    /// assignment for are adopted as assigned to it: that is how a restarted coordinator keeps
    /// the assignments it made before.
    pub fn status(&mut self, status: EdgeStatus) {
        let Some(worker) = self.workers.get_mut(&status.worker_id) else {
            return;
        };
        for drone in &status.drones {
            let state = self.drones.entry(drone.clone()).or_insert(DroneState {
                online: false,
                offline_since: None,
                last_fix: None,
                assignment: None,
                moved_at: None,
            });
            if state.assignment.is_none() {
                state.assignment = Some(Assignment {
                    drone_id: drone.clone(),
                    worker_id: Some(status.worker_id.clone()),
                    max_frame_rate_hz: self.params.min_rate_hz,
                });
            }
        }
        worker.status = Some(status);
    }

    /// A drone's presence token appeared.
    pub fn drone_up(&mut self, id: DroneId) {
        let state = self.drones.entry(id).or_insert(DroneState {
            online: true,
            offline_since: None,
            last_fix: None,
            assignment: None,
            moved_at: None,
        });
        state.online = true;
        state.offline_since = None;
    }

    /// A drone's presence token disappeared (landed, or its link is lost).
    pub fn drone_down(&mut self, id: &DroneId, now: Instant) {
        if let Some(state) = self.drones.get_mut(id) {
            state.online = false;
            state.offline_since = Some(now);
        }
    }

    /// A fix published by a worker: where the drone roughly is.
    pub fn fix(&mut self, fix: &Fix, now: Instant) {
        if let (FixStatus::Fix(p), Some(state)) = (&fix.status, self.drones.get_mut(&fix.drone_id))
        {
            state.last_fix = Some((p.point, p.horizontal_error, now));
        }
    }

    /// The current assignment of a drone.
    pub fn assignment(&self, drone: &DroneId) -> Option<&Assignment> {
        self.drones.get(drone).and_then(|d| d.assignment.as_ref())
    }

    /// Every online drone's current assignment (what is re-published periodically).
    pub fn assignments(&self) -> impl Iterator<Item = &Assignment> {
        self.drones
            .values()
            .filter(|d| d.online)
            .filter_map(|d| d.assignment.as_ref())
    }

    /// Re-plans and returns the assignments that changed (a new worker, or a rate change
    /// worth telling). Nothing during the warm-up after a (re)start.
    pub fn plan(&mut self, now: Instant) -> Vec<Assignment> {
        let forget = self.params.forget_after;
        self.drones.retain(|_, d| {
            d.offline_since
                .is_none_or(|t| now.duration_since(t) < forget)
        });
        if now.duration_since(self.started) < self.params.warmup {
            return Vec::new();
        }
        let mut load = self.loads();
        let mut moved_for_load = false;
        let ids: Vec<DroneId> = self
            .drones
            .iter()
            .filter(|(_, d)| d.online)
            .map(|(id, _)| id.clone())
            .collect();
        let mut target: HashMap<DroneId, Option<WorkerId>> = HashMap::new();
        for id in &ids {
            let drone = &self.drones[id];
            let position = drone.last_fix.map(|(p, _, _)| p);
            let candidates = self.candidates(position);
            let current = drone
                .assignment
                .as_ref()
                .and_then(|a| a.worker_id.clone())
                .filter(|w| candidates.contains(w));
            let cooled = drone
                .moved_at
                .is_none_or(|t| now.duration_since(t) >= self.params.move_cooldown);
            let chosen = match current {
                Some(w) if moved_for_load || !cooled => Some(w),
                Some(w) => {
                    // Shed load: move to a candidate that would be clearly less loaded.
                    let better = self.least_loaded(&candidates, &load, Some(&w));
                    match better {
                        Some(b)
                            if per_capacity(&load, &self.workers, &b, 1)
                                < per_capacity(&load, &self.workers, &w, 0) =>
                        {
                            moved_for_load = true;
                            Some(b)
                        }
                        _ => Some(w),
                    }
                }
                None => self.least_loaded(&candidates, &load, None),
            };
            let previous = drone.assignment.as_ref().and_then(|a| a.worker_id.clone());
            if chosen != previous {
                if let Some(n) = previous.as_ref().and_then(|p| load.get_mut(p)) {
                    *n = n.saturating_sub(1);
                }
                if let Some(c) = &chosen {
                    *load.entry(c.clone()).or_default() += 1;
                }
            }
            target.insert(id.clone(), chosen);
        }
        let mut changed = Vec::new();
        for id in ids {
            let chosen = target.remove(&id).flatten();
            let rate = match &chosen {
                Some(w) => {
                    let n = load.get(w).copied().unwrap_or(1).max(1) as f32;
                    (self.workers[w].capacity() * self.params.headroom / n).clamp(
                        self.params.min_rate_hz,
                        self.params.max_rate_hz.min(MAX_ASSIGNED_FPS),
                    )
                }
                None => self.params.min_rate_hz,
            };
            let hysteresis = self.params.rate_hysteresis;
            let Some(drone) = self.drones.get_mut(&id) else {
                continue;
            };
            let same = drone.assignment.as_ref().is_some_and(|a| {
                a.worker_id == chosen
                    && (a.max_frame_rate_hz - rate).abs() <= hysteresis * a.max_frame_rate_hz
            });
            if same {
                continue;
            }
            let moved = drone
                .assignment
                .as_ref()
                .is_some_and(|a| a.worker_id.is_some() && a.worker_id != chosen);
            if moved {
                drone.moved_at = Some(now);
            }
            let assignment = Assignment {
                drone_id: id,
                worker_id: chosen,
                max_frame_rate_hz: rate,
            };
            drone.assignment = Some(assignment.clone());
            changed.push(assignment);
        }
        changed
    }

    /// Online drones assigned to each live worker.
    fn loads(&self) -> HashMap<WorkerId, usize> {
        let mut load: HashMap<WorkerId, usize> =
            self.workers.keys().map(|w| (w.clone(), 0)).collect();
        for d in self.drones.values().filter(|d| d.online) {
            if let Some(w) = d.assignment.as_ref().and_then(|a| a.worker_id.as_ref()) {
                if let Some(n) = load.get_mut(w) {
                    *n += 1;
                }
            }
        }
        load
    }

    /// Live workers covering `position`, or all live workers when none does.
    fn candidates(&self, position: Option<LatLon>) -> Vec<WorkerId> {
        let covering: Vec<WorkerId> = self
            .workers
            .iter()
            .filter(|(_, w)| w.covers(position))
            .map(|(id, _)| id.clone())
            .collect();
        if covering.is_empty() {
            self.workers.keys().cloned().collect()
        } else {
            covering
        }
    }

    /// The candidate other than `except` with the fewest drones per capacity once one is added.
    fn least_loaded(
        &self,
        candidates: &[WorkerId],
        load: &HashMap<WorkerId, usize>,
        except: Option<&WorkerId>,
    ) -> Option<WorkerId> {
        candidates
            .iter()
            .filter(|w| Some(*w) != except)
            .min_by(|a, b| {
                per_capacity(load, &self.workers, a, 1).total_cmp(&per_capacity(
                    load,
                    &self.workers,
                    b,
                    1,
                ))
            })
            .cloned()
    }

    /// The fleet as operators see it at `now`.
    pub fn report(&self, now: Instant) -> FleetReport {
        FleetReport {
            coordinator_uptime_s: now.duration_since(self.started).as_secs(),
            workers: self
                .workers
                .values()
                .filter_map(|w| w.status.clone())
                .take(MAX_LISTED_WORKERS)
                .collect(),
            drones: self
                .drones
                .iter()
                .take(MAX_LISTED_DRONES)
                .map(|(id, d)| DroneSummary {
                    drone_id: id.clone(),
                    worker_id: d.assignment.as_ref().and_then(|a| a.worker_id.clone()),
                    max_frame_rate_hz: d.assignment.as_ref().map_or(0.0, |a| a.max_frame_rate_hz),
                    online: d.online,
                    last_fix: d.last_fix.map(|(point, err, at)| LastFix {
                        point,
                        horizontal_error: err,
                        age_ms: u64::try_from(now.duration_since(at).as_millis())
                            .unwrap_or(u64::MAX),
                    }),
                })
                .collect(),
        }
    }
}

/// Drones per frame-per-second of capacity on `worker`, with `extra` more drones.
fn per_capacity(
    load: &HashMap<WorkerId, usize>,
    workers: &BTreeMap<WorkerId, WorkerState>,
    worker: &WorkerId,
    extra: usize,
) -> f32 {
    let n = load.get(worker).copied().unwrap_or(0) + extra;
    let capacity = workers
        .get(worker)
        .map_or(UNKNOWN_CAPACITY_FPS, WorkerState::capacity);
    n as f32 / capacity
}

#[cfg(test)]
mod tests {
    use super::*;
    use wildfix_protocol::{Area, Degrees, LatencyBreakdown, LatencyPercentiles, Position};

    fn w(s: &str) -> WorkerId {
        WorkerId::new(s).unwrap()
    }
    fn d(s: &str) -> DroneId {
        DroneId::new(s).unwrap()
    }
    fn area(lat0: f64, lat1: f64) -> Area {
        Area {
            north_west: LatLon::new(lat1, 22.0).unwrap(),
            south_east: LatLon::new(lat0, 23.0).unwrap(),
        }
    }
    fn status(id: &str, capacity: f32, coverage: Area, drones: &[&str]) -> EdgeStatus {
        EdgeStatus {
            worker_id: w(id),
            capacity_fps: capacity,
            coverage,
            frames_per_s: 0.0,
            queue_depth: 0,
            latency_ms: LatencyPercentiles::default(),
            drones: drones.iter().map(|s| d(s)).collect(),
            clocks: Vec::new(),
            uptime_s: 1,
        }
    }
    fn fix_at(drone: &str, lat: f64) -> Fix {
        Fix {
            drone_id: d(drone),
            seq: 0,
            worker_id: w("w1"),
            status: FixStatus::Fix(Position {
                point: LatLon::new(lat, 22.5).unwrap(),
                horizontal_error: Metres(2.0),
                heading: Degrees(0.0),
                velocity: None,
                inliers: 100,
                confidence: 0.9,
            }),
            latency: LatencyBreakdown::default(),
        }
    }
    /// A view past its warm-up, with workers and online drones.
    fn view(workers: &[(&str, f32, Area)], drones: &[&str]) -> (SwarmView, Instant) {
        let t0 = Instant::now();
        let mut v = SwarmView::new(PolicyParams::default(), t0);
        for (id, cap, cov) in workers {
            v.worker_up(w(id));
            v.status(status(id, *cap, *cov, &[]));
        }
        for id in drones {
            v.drone_up(d(id));
        }
        (v, t0 + Duration::from_secs(2))
    }
    fn worker_of(v: &SwarmView, drone: &str) -> Option<String> {
        v.assignment(&d(drone))
            .and_then(|a| a.worker_id.as_ref())
            .map(|w| w.as_str().to_owned())
    }

    #[test]
    fn nothing_during_warmup_then_balanced_by_capacity() {
        let all = area(0.0, 90.0);
        let (mut v, t) = view(
            &[("a", 4.0, all), ("b", 4.0, all)],
            &["d1", "d2", "d3", "d4"],
        );
        assert!(v.plan(t - Duration::from_secs(1)).is_empty());
        let changed = v.plan(t);
        assert_eq!(changed.len(), 4);
        let on_a = ["d1", "d2", "d3", "d4"]
            .iter()
            .filter(|x| worker_of(&v, x).as_deref() == Some("a"))
            .count();
        assert_eq!(on_a, 2);
        // Two drones share 4 fps * 0.8 headroom.
        assert!(changed
            .iter()
            .all(|a| (a.max_frame_rate_hz - 1.6).abs() < 1e-4));
        // A second plan with nothing new changes nothing.
        assert!(v.plan(t + Duration::from_millis(200)).is_empty());
    }

    #[test]
    fn region_first_then_load() {
        let (mut v, t) = view(
            &[
                ("south", 10.0, area(60.0, 60.5)),
                ("north", 1.0, area(60.5, 61.0)),
            ],
            &["d1"],
        );
        v.fix(&fix_at("d1", 60.7), t);
        v.plan(t);
        // The north worker is far more loaded per capacity, but it is the one with the map.
        assert_eq!(worker_of(&v, "d1").as_deref(), Some("north"));
        // The drone flies south into the other worker's region: it moves.
        v.fix(&fix_at("d1", 60.2), t);
        let changed = v.plan(t + Duration::from_millis(200));
        assert_eq!(changed.len(), 1);
        assert_eq!(worker_of(&v, "d1").as_deref(), Some("south"));
    }

    #[test]
    fn dead_worker_drones_are_reassigned_at_the_next_plan() {
        let all = area(0.0, 90.0);
        let (mut v, t) = view(&[("a", 4.0, all), ("b", 4.0, all)], &["d1", "d2"]);
        v.plan(t);
        let victim = worker_of(&v, "d1").unwrap();
        v.worker_down(&w(&victim));
        let changed = v.plan(t + Duration::from_millis(200));
        assert!(changed.iter().any(|a| a.drone_id == d("d1")));
        assert!(v
            .assignments()
            .all(|a| a.worker_id.as_ref().unwrap().as_str() != victim));
        // Everyone on the survivor now shares its capacity.
        assert!(v
            .assignments()
            .all(|a| (a.max_frame_rate_hz - 1.6).abs() < 1e-4));
        // With no worker left, drones are told to use any worker that appears.
        let survivor = worker_of(&v, "d1").unwrap();
        v.worker_down(&w(&survivor));
        v.plan(t + Duration::from_millis(400));
        assert!(v.assignments().all(|a| a.worker_id.is_none()));
    }

    #[test]
    fn overload_sheds_one_drone_per_plan_and_respects_cooldown() {
        let all = area(0.0, 90.0);
        let (mut v, t) = view(&[("a", 4.0, all)], &["d1", "d2", "d3", "d4"]);
        v.plan(t);
        v.worker_up(w("b"));
        v.status(status("b", 4.0, all, &[]));
        let on_b = |v: &SwarmView| {
            v.assignments()
                .filter(|a| a.worker_id.as_ref().map(WorkerId::as_str) == Some("b"))
                .count()
        };
        let mut counts = Vec::new();
        for i in 1..=3 {
            v.plan(t + Duration::from_millis(200 * i));
            counts.push(on_b(&v));
        }
        // One drone per plan until balanced at 2 + 2, then nothing moves.
        assert_eq!(counts, [1, 2, 2]);
    }

    #[test]
    fn restarted_coordinator_adopts_what_workers_report() {
        let all = area(0.0, 90.0);
        let t0 = Instant::now();
        let mut v = SwarmView::new(PolicyParams::default(), t0);
        v.worker_up(w("a"));
        v.worker_up(w("b"));
        v.status(status("a", 4.0, all, &["d1", "d2", "d3"]));
        v.status(status("b", 4.0, all, &["d4"]));
        for id in ["d1", "d2", "d3", "d4"] {
            v.drone_up(d(id));
        }
        let changed = v.plan(t0 + Duration::from_secs(2));
        // Nobody changes worker except at most one load-shedding move; rates are refreshed.
        let moved = changed
            .iter()
            .filter(|a| {
                let before = if a.drone_id == d("d4") { "b" } else { "a" };
                a.worker_id.as_ref().map(WorkerId::as_str) != Some(before)
            })
            .count();
        assert!(moved <= 1, "{changed:?}");
    }

    #[test]
    fn report_lists_workers_drones_and_fix_age() {
        let all = area(0.0, 90.0);
        let (mut v, t) = view(&[("a", 4.0, all)], &["d1"]);
        v.fix(&fix_at("d1", 10.0), t);
        v.plan(t);
        let r = v.report(t + Duration::from_millis(500));
        assert_eq!(r.workers.len(), 1);
        assert_eq!(r.drones[0].worker_id, Some(w("a")));
        assert_eq!(r.drones[0].last_fix.unwrap().age_ms, 500);
        r.validate().unwrap();
        v.drone_down(&d("d1"), t);
        assert!(!v.report(t).drones[0].online);
        v.plan(t + Duration::from_secs(61));
        assert!(v.report(t).drones.is_empty());
    }
}
