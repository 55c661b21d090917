//! The faults a load run can inject, and what each one measures.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use parking_lot::Mutex;
use serde_json::{json, Value};
use wildfix_agent::rows::FrameRow;
use wildfix_agent::source::Capture;
use wildfix_edge::coordinator;
use wildfix_protocol::{decode_assignment, encode, keys, Assignment, DroneId, WorkerId};
use zenoh::query::{ConsolidationMode, QueryTarget, Reply};
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

use super::nodes::Site;
use super::LoadConfig;
use crate::wait_tokens;
use wildfix_dataset::summary::percentile;
use wildfix_geo::UnixMicros;

/// The flooding drone's rate and how long it floods.
const FLOOD_HZ: f64 = 50.0;
const FLOOD_LENGTH: Duration = Duration::from_secs(10);

/// A fault to inject, at a time after the drones start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fault {
    /// SIGKILL the worker serving the most drones; it is started again once its drones
    /// have moved (as its service manager would), so a soak can kill workers repeatedly.
    KillWorker,
    /// SIGKILL the router and start it again on the same port.
    RestartRouter,
    /// SIGKILL the coordinator, start a new one a second later.
    KillCoordinator,
    /// A drone that ignores its grant and sends frames at 50 Hz for 10 s.
    Flood,
    /// A client sending malformed frames at 20 Hz for 5 s.
    Rogue,
}

impl Fault {
    /// A misbehaving client that runs alongside the flight, rather than a process fault.
    pub(super) fn is_client(self) -> bool {
        matches!(self, Self::Flood | Self::Rogue)
    }
}

impl std::str::FromStr for Fault {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "kill-worker" => Ok(Self::KillWorker),
            "restart-router" => Ok(Self::RestartRouter),
            "kill-coordinator" => Ok(Self::KillCoordinator),
            "flood" => Ok(Self::Flood),
            "rogue" => Ok(Self::Rogue),
            _ => Err(format!(
                "unknown fault {s:?} (kill-worker, restart-router, kill-coordinator, flood, rogue)"
            )),
        }
    }
}

/// `fault@seconds`, e.g. `kill-worker@10`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScheduledFault {
    /// What.
    pub fault: Fault,
    /// Seconds after the drones start.
    pub at_s: f64,
}

impl std::str::FromStr for ScheduledFault {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (fault, at) = s
            .split_once('@')
            .ok_or_else(|| format!("{s:?}: expected FAULT@SECONDS"))?;
        let at_s: f64 = at.parse().map_err(|e| format!("{s:?}: {e}"))?;
        Ok(Self {
            fault: fault.parse()?,
            at_s,
        })
    }
}

/// Assignments as observed by an outside session, with when they arrived.
#[derive(Default)]
pub(super) struct AssignmentLog {
    seen: Mutex<Vec<(Instant, Assignment)>>,
}

impl AssignmentLog {
    pub(super) fn record(&self, s: &Sample) {
        if let Ok(a) = decode_assignment(&s.payload().to_bytes()) {
            self.seen.lock().push((Instant::now(), a));
        }
    }

    /// Each drone's latest worker before `t`.
    fn workers_at(&self, t: Instant) -> BTreeMap<DroneId, Option<WorkerId>> {
        let mut out = BTreeMap::new();
        for (at, a) in self.seen.lock().iter().filter(|(at, _)| *at <= t) {
            let _ = at;
            out.insert(a.drone_id.clone(), a.worker_id.clone());
        }
        out
    }

    /// How often a drone was told a worker other than the one it had.
    pub(super) fn moves(&self) -> usize {
        let mut last: BTreeMap<&DroneId, &WorkerId> = BTreeMap::new();
        let seen = self.seen.lock();
        let mut moves = 0;
        for (_, a) in seen.iter() {
            if let Some(w) = &a.worker_id {
                if last.insert(&a.drone_id, w).is_some_and(|old| old != w) {
                    moves += 1;
                }
            }
        }
        moves
    }

    /// When `drone` was first told a worker other than `from` (and not "any") after `t`.
    fn moved_after(&self, drone: &DroneId, from: &WorkerId, t: Instant) -> Option<Instant> {
        self.seen
            .lock()
            .iter()
            .find(|(at, a)| {
                *at > t && &a.drone_id == drone && a.worker_id.as_ref().is_some_and(|w| w != from)
            })
            .map(|(at, _)| *at)
    }
}

/// Injects a process fault (kill a worker, restart the router, kill the coordinator) and
/// says what it measured; `None` for the misbehaving-client faults (`misbehave`).
pub(super) fn inject(
    fault: Fault,
    config: &LoadConfig,
    site: &mut Site,
    observer: &Session,
    log: &AssignmentLog,
) -> Option<(String, Value)> {
    let quote = |s: String| json!({ "error": s });
    Some(match fault {
        Fault::KillWorker => {
            let before = log.workers_at(Instant::now());
            let mut per_worker: BTreeMap<WorkerId, Vec<DroneId>> = BTreeMap::new();
            for (d, w) in &before {
                if let Some(w) = w {
                    per_worker.entry(w.clone()).or_default().push(d.clone());
                }
            }
            let Some((victim, drones)) = per_worker.into_iter().max_by_key(|(_, d)| d.len()) else {
                return Some(("kill_worker".into(), quote("no worker had drones".into())));
            };
            let Some(proc) = site.workers.iter_mut().find(|p| p.name == victim.as_str()) else {
                return Some(("kill_worker".into(), quote(format!("{victim} not ours"))));
            };
            let t = Instant::now();
            proc.kill();
            // Wait up to 5 s for every drone of the victim to be told another worker.
            let deadline = t + Duration::from_secs(5);
            let mut worst: Option<Duration> = Some(Duration::ZERO);
            for d in &drones {
                let moved = loop {
                    if let Some(at) = log.moved_after(d, &victim, t) {
                        break Some(at.duration_since(t));
                    }
                    if Instant::now() >= deadline {
                        break None;
                    }
                    std::thread::sleep(Duration::from_millis(20));
                };
                worst = match (worst, moved) {
                    (Some(w), Some(m)) => Some(w.max(m)),
                    _ => None,
                };
            }
            let restarted = proc.respawn().map_err(|e| e.to_string()).err();
            let result = json!({
                "worker": victim.as_str(),
                "drones": drones.len(),
                "reassigned_max_ms": worst.map(|w| (w.as_secs_f64() * 1e3).round()),
                "restart_error": restarted,
            });
            ("kill_worker".into(), result)
        }
        Fault::RestartRouter => {
            let t = Instant::now();
            let result = site
                .router
                .respawn()
                .map_err(|e| e.to_string())
                .and_then(|()| {
                    // Back when the workers' and coordinator's tokens are seen again.
                    let back = wait_tokens(observer, keys::ALL_EDGES, 1, Duration::from_secs(20))
                        && wait_tokens(observer, keys::COORDINATOR, 1, Duration::from_secs(20));
                    if back {
                        Ok(t.elapsed())
                    } else {
                        Err("site not back within 20 s".into())
                    }
                });
            let text = match result {
                Ok(d) => json!({ "site_back_ms": (d.as_secs_f64() * 1e3).round() }),
                Err(e) => quote(e),
            };
            ("restart_router".into(), text)
        }
        Fault::KillCoordinator => {
            let before = log.workers_at(Instant::now());
            site.coordinator.kill();
            std::thread::sleep(Duration::from_secs(1));
            let t = Instant::now();
            if let Err(e) = site.coordinator.respawn() {
                return Some(("kill_coordinator".into(), quote(e.to_string())));
            }
            // Rebuilt when the fleet report lists every drone with a worker again.
            let deadline = t + Duration::from_secs(10);
            let rebuilt = loop {
                let report = coordinator::fetch_fleet(observer, Duration::from_millis(500));
                let complete = report.as_ref().is_ok_and(|r| {
                    r.drones
                        .iter()
                        .filter(|d| d.online && d.worker_id.is_some())
                        .count()
                        >= config.drones
                });
                if complete {
                    break Some(t.elapsed());
                }
                if Instant::now() >= deadline {
                    break None;
                }
                std::thread::sleep(Duration::from_millis(100));
            };
            // Give the new coordinator a plan or two, then count who changed worker.
            std::thread::sleep(Duration::from_millis(500));
            let after = log.workers_at(Instant::now());
            let moved = before
                .iter()
                .filter(|(d, w)| after.get(*d).is_some_and(|a| a != *w))
                .count();
            (
                "kill_coordinator".into(),
                json!({
                    "view_rebuilt_ms": rebuilt.map(|d| (d.as_secs_f64() * 1e3).round()),
                    "drones_moved": moved,
                }),
            )
        }
        // Misbehaving clients run alongside the flight: see `misbehave`.
        Fault::Flood | Fault::Rogue => return None,
    })
}

/// Runs a misbehaving-client fault (flood, rogue) to its end and says what it measured;
/// `None` for the process faults, which `inject` handles.
pub(super) fn misbehave(
    fault: Fault,
    session: &Session,
    flight: &[Capture],
) -> Option<(String, Value)> {
    match fault {
        Fault::Flood => Some((
            "flood".into(),
            flood(session, flight, FLOOD_HZ, FLOOD_LENGTH),
        )),
        Fault::Rogue => Some(("rogue".into(), rogue(session, 20.0, Duration::from_secs(5)))),
        Fault::KillWorker | Fault::RestartRouter | Fault::KillCoordinator => None,
    }
}

/// A drone that ignores its grant: valid frames at `hz` for `length`; how many were answered
/// and how many ended (answered, or finished without an answer when their worker died).
fn flood(session: &Session, flight: &[Capture], hz: f64, length: Duration) -> Value {
    let drone = DroneId::new("flooder").unwrap_or_else(|_| unreachable!("a valid literal id"));
    let answered = Arc::new(AtomicU64::new(0));
    let ended = Arc::new(AtomicU64::new(0));
    let mut sent = 0u64;
    let start = Instant::now();
    let start_us = UnixMicros::now().0;
    while start.elapsed() < length {
        let capture = &flight[sent as usize % flight.len()];
        let Ok(frame) = wildfix_agent::prepare::build_frame(
            capture,
            &drone,
            sent,
            UnixMicros::now().0,
            150_000,
        ) else {
            break;
        };
        if let Ok(bytes) = encode(&frame) {
            let answered = answered.clone();
            let _ = session
                .get(keys::frame(&drone))
                .payload(bytes)
                .target(QueryTarget::BestMatching)
                .consolidation(ConsolidationMode::None)
                .timeout(Duration::from_secs(2))
                .callback(once(&ended, move |_| {
                    answered.fetch_add(1, Ordering::Relaxed);
                }))
                .wait();
            sent += 1;
        }
        std::thread::sleep(Duration::from_secs_f64(1.0 / hz));
    }
    let end_us = UnixMicros::now().0;
    std::thread::sleep(DRAIN);
    json!({
        "sent": sent,
        "answered": answered.load(Ordering::Relaxed),
        "ended": ended.load(Ordering::Relaxed),
        "window_us": [start_us, end_us],
    })
}

/// Malformed frames at `hz` for `length`; how many were answered, how many of those were
/// refused with a reason, and how many ended.
fn rogue(session: &Session, hz: f64, length: Duration) -> Value {
    let refused = Arc::new(AtomicU64::new(0));
    let answered = Arc::new(AtomicU64::new(0));
    let ended = Arc::new(AtomicU64::new(0));
    let mut sent = 0u64;
    let start = Instant::now();
    let garbage: [&[u8]; 3] = [b"not a frame", b"WF\x00\x02\x01\xff\xff\xff", &[0u8; 3000]];
    while start.elapsed() < length {
        let (refused, answered) = (refused.clone(), answered.clone());
        let _ = session
            .get(keys::frame(
                &DroneId::new("rogue").unwrap_or_else(|_| unreachable!("a valid literal id")),
            ))
            .payload(garbage[sent as usize % garbage.len()].to_vec())
            .target(QueryTarget::BestMatching)
            .consolidation(ConsolidationMode::None)
            .timeout(Duration::from_secs(2))
            .callback(once(&ended, move |reply: Reply| {
                answered.fetch_add(1, Ordering::Relaxed);
                let text = reply
                    .result()
                    .err()
                    .and_then(|e| e.payload().try_to_string().ok().map(|s| s.into_owned()));
                if text.is_some_and(|t| t.starts_with("malformed frame")) {
                    refused.fetch_add(1, Ordering::Relaxed);
                }
            }))
            .wait();
        sent += 1;
        std::thread::sleep(Duration::from_secs_f64(1.0 / hz));
    }
    std::thread::sleep(DRAIN);
    json!({
        "sent": sent,
        "answered": answered.load(Ordering::Relaxed),
        "refused_with_reason": refused.load(Ordering::Relaxed),
        "ended": ended.load(Ordering::Relaxed),
    })
}

/// Adds the honest drones' p95 round trip inside the fault's `window_us` and before it.
pub(super) fn compare_during(fault: &mut Value, rows: &[Vec<FrameRow>]) {
    let window = fault["window_us"]
        .as_array()
        .and_then(|w| Some((w.first()?.as_u64()?, w.get(1)?.as_u64()?)));
    let Some((from, to)) = window else {
        return;
    };
    let p95 = |keep: &dyn Fn(u64) -> bool| {
        let mut v: Vec<f64> = rows
            .iter()
            .flatten()
            .filter(|r| r.server.is_some() && keep(r.sent_at_us))
            .map(|r| r.round_trip.as_secs_f64() * 1e3)
            .collect();
        v.sort_by(f64::total_cmp);
        percentile(&v, 95.0).unwrap_or(0.0).round()
    };
    fault["others_p95_ms_before"] = json!(p95(&|t| t < from));
    fault["others_p95_ms_during"] = json!(p95(&|t| (from..=to).contains(&t)));
}

/// Counts a query as ended when Zenoh drops its callback: after the last reply, at its
/// timeout, or when the worker serving it died — every way a query can finish.
struct Ended(Arc<AtomicU64>);

impl Drop for Ended {
    fn drop(&mut self) {
        self.0.fetch_add(1, Ordering::Relaxed);
    }
}

/// A reply callback that only looks at a query's first reply (several workers may answer)
/// and counts the query in `ended` when it finishes.
fn once(
    ended: &Arc<AtomicU64>,
    f: impl Fn(Reply) + Send + Sync + 'static,
) -> impl Fn(Reply) + Send + Sync + 'static {
    let first = AtomicBool::new(true);
    let guard = Ended(ended.clone());
    move |reply| {
        let _ = &guard;
        if first.swap(false, Ordering::Relaxed) {
            f(reply);
        }
    }
}

/// Time for the last queries of a client fault to finish (their timeout, and some).
const DRAIN: Duration = Duration::from_millis(2500);
