//! The multi-drone load test behind `cargo run --release -p tests --bin loadtest`: a Zenoh
//! router, M edge workers and the coordinator as child processes (so faults are real process
//! kills), N drones replaying simulated flights through the router from this process, optional
//! fault injection, and one summary.
//!
//! Children are this same binary started as `loadtest node <role>`; they exit when their
//! stdin closes, so a crashed parent leaves no orphans.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use serde_json::{json, Value};
use wildfix_agent::net::{free_loopback_endpoint, Mode, ZenohOptions};
use wildfix_agent::replay::{replay, Pacing, ReplayConfig};
use wildfix_agent::rows::FrameRow;
use wildfix_agent::source::{self, Capture};
use wildfix_edge::config::ServiceConfig;
use wildfix_edge::coordinator::{self, Coordinator, CoordinatorConfig};
use wildfix_edge::service::EdgeServer;
use wildfix_engine::engine::{self, EngineConfig, ExtractorKind};
use wildfix_engine::map::Map;
use wildfix_engine::map_index::IndexParams;
use wildfix_engine::simulate::{self, SimConfig, METADATA_FILE};
use wildfix_protocol::{decode_assignment, encode, keys, Assignment, DroneId, WorkerId};
use zenoh::query::{ConsolidationMode, QueryTarget, Reply};
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

use crate::sample_map;

/// A fix further than this from the truth counts as wrong (the thesis' threshold).
const WRONG_M: f64 = 50.0;
/// Simulated flights shared among the drones (each drone has its own track on the edge).
const FLIGHTS: usize = 4;
/// The flooding drone's rate and how long it floods.
const FLOOD_HZ: f64 = 50.0;
const FLOOD_LENGTH: Duration = Duration::from_secs(10);

type BoxError = Box<dyn std::error::Error + Send + Sync>;

/// A fault to inject, at a time after the drones start.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fault {
    /// SIGKILL the worker serving the most drones.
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

/// One load run.
#[derive(Debug, Clone)]
pub struct LoadConfig {
    /// Simulated drones.
    pub drones: usize,
    /// Edge worker processes.
    pub workers: usize,
    /// Capture rate of each drone, Hz.
    pub rate_hz: f64,
    /// Flight length, seconds.
    pub seconds: f64,
    /// Engine threads per worker.
    pub engine_threads: usize,
    /// Per-frame answer timeout on the drones.
    pub timeout: Duration,
    /// Faults to inject.
    pub faults: Vec<ScheduledFault>,
    /// Give each worker only a west-to-east slice of the map's tiles instead of the whole
    /// map, so the coordinator must assign by region and move drones between workers.
    pub split_map: bool,
    /// Scratch folder (map cache, simulated flights).
    pub work_dir: PathBuf,
}

/// The figures of a run; `to_json` is the loadtest's last line.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct LoadReport {
    /// Drones flown (the flooder and the rogue client not included).
    pub drones: usize,
    /// Workers started.
    pub workers: usize,
    /// Frames the drones captured.
    pub frames_captured: usize,
    /// Frames that went out to the edge.
    pub frames_sent: usize,
    /// Frames answered with a position.
    pub fixes: usize,
    /// Frames answered without one: the engine's no-fix, a refusal, a timeout or no edge.
    pub no_fix: usize,
    /// Of `no_fix`, timeouts and edge-unavailable answers on the drone side.
    pub link_no_fix: usize,
    /// Frames dropped by the edge (queue full, stale) or by the drone's own send queue.
    pub dropped: usize,
    /// Of `dropped`, those the edge dropped (they count as sent too).
    pub edge_dropped: usize,
    /// Frames not sent because the coordinator's grant was lower than the capture rate.
    pub throttled: usize,
    /// Frames with no row at all; must be 0.
    pub unanswered: usize,
    /// Fixes within 50 m of truth, percent of frames sent.
    pub localized_pct: f64,
    /// Fixes further than 50 m from truth.
    pub wrong: usize,
    /// Mean error of the fixes, metres.
    pub mae_m: f64,
    /// Round-trip percentiles of answered frames, milliseconds.
    pub p50_ms: f64,
    /// 95th percentile.
    pub p95_ms: f64,
    /// 99th percentile.
    pub p99_ms: f64,
    /// Median wait in the edge's queue of answered frames, milliseconds.
    pub edge_queue_p50_ms: f64,
    /// Median edge time (queue + engine) of answered frames, milliseconds.
    pub edge_total_p50_ms: f64,
    /// Times a drone was moved from one worker to another (by region, load or a death).
    pub worker_moves: usize,
    /// Per fault, what was measured (e.g. reassignment time).
    pub faults: BTreeMap<String, Value>,
}

impl LoadReport {
    /// One JSON object on one line.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_else(|e| format!("{{\"error\":\"{e}\"}}"))
    }
}

/// A child role of the load test.
#[derive(Debug, Clone)]
pub enum Node {
    /// A Zenoh router listening on the endpoint.
    Router {
        /// Where to listen.
        listen: String,
    },
    /// An edge worker on a map cache, a client of the router.
    Worker {
        /// Its id.
        id: WorkerId,
        /// The router.
        connect: String,
        /// Map cache from `build-map`.
        map: PathBuf,
        /// Engine threads.
        threads: usize,
    },
    /// The coordinator, a client of the router.
    Coordinator {
        /// The router.
        connect: String,
    },
}

/// Runs a child role until stdin closes (the parent quits or drops it).
///
/// # Errors
/// When the role cannot start.
pub fn run_node(node: Node) -> Result<(), BoxError> {
    let client = |connect: String| ZenohOptions {
        mode: Mode::Client,
        connect: vec![connect],
        ..ZenohOptions::default()
    };
    // Each role holds its handle until stdin closes.
    let hold: Box<dyn std::any::Any> = match node {
        Node::Router { listen } => Box::new(
            ZenohOptions {
                mode: Mode::Router,
                listen: vec![listen],
                ..ZenohOptions::default()
            }
            .open()?,
        ),
        Node::Worker {
            id,
            connect,
            map,
            threads,
        } => {
            wildfix_engine::onnx::init_runtime()?;
            let localizer = engine::build(&EngineConfig::new(map), |_, _| {})?;
            let config = ServiceConfig {
                zenoh: client(connect),
                worker_id: id,
                workers: threads,
                ..ServiceConfig::default()
            };
            Box::new(EdgeServer::start(&config, Arc::new(localizer))?)
        }
        Node::Coordinator { connect } => Box::new(Coordinator::start(&CoordinatorConfig {
            zenoh: client(connect),
            ..CoordinatorConfig::default()
        })?),
    };
    println!("ready");
    let mut sink = Vec::new();
    let _ = std::io::stdin().read_to_end(&mut sink);
    drop(hold);
    Ok(())
}

/// A child process of this binary; killed when dropped.
struct Proc {
    name: String,
    args: Vec<String>,
    child: Child,
}

impl Proc {
    fn spawn(name: &str, args: Vec<String>) -> Result<Self, BoxError> {
        let child = Command::new(std::env::current_exe()?)
            .arg("node")
            .args(&args)
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .spawn()?;
        Ok(Self {
            name: name.to_owned(),
            args,
            child,
        })
    }

    /// SIGKILL: no goodbye to anyone, as when a machine or process dies.
    fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    fn respawn(&mut self) -> Result<(), BoxError> {
        self.kill();
        *self = Self::spawn(&self.name, self.args.clone())?;
        Ok(())
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill();
    }
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

/// Assignments as observed by an outside session, with when they arrived.
#[derive(Default)]
struct AssignmentLog {
    seen: Mutex<Vec<(Instant, Assignment)>>,
}

impl AssignmentLog {
    fn record(&self, s: &Sample) {
        if let Ok(a) = decode_assignment(&s.payload().to_bytes()) {
            lock(&self.seen).push((Instant::now(), a));
        }
    }

    /// Each drone's latest worker before `t`.
    fn workers_at(&self, t: Instant) -> BTreeMap<DroneId, Option<WorkerId>> {
        let mut out = BTreeMap::new();
        for (at, a) in lock(&self.seen).iter().filter(|(at, _)| *at <= t) {
            let _ = at;
            out.insert(a.drone_id.clone(), a.worker_id.clone());
        }
        out
    }

    /// How often a drone was told a worker other than the one it had.
    fn moves(&self) -> usize {
        let mut last: BTreeMap<&DroneId, &WorkerId> = BTreeMap::new();
        let seen = lock(&self.seen);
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
        lock(&self.seen)
            .iter()
            .find(|(at, a)| {
                *at > t && &a.drone_id == drone && a.worker_id.as_ref().is_some_and(|w| w != from)
            })
            .map(|(at, _)| *at)
    }
}

/// Waits until `want` liveliness tokens answer on `key`.
fn wait_tokens(session: &Session, key: &str, want: usize, patience: Duration) -> bool {
    let deadline = Instant::now() + patience;
    while Instant::now() < deadline {
        let n = session
            .liveliness()
            .get(key)
            .timeout(Duration::from_millis(500))
            .wait()
            .map(|r| {
                std::iter::from_fn(|| r.recv().ok())
                    .filter(|r| r.result().is_ok())
                    .count()
            })
            .unwrap_or(0);
        if n >= want {
            return true;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    false
}

fn now_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| u64::try_from(d.as_micros()).unwrap_or(u64::MAX))
}

/// The map.csv of each worker: the sample map, or with `split`, its tile columns (tiles with
/// the same western edge) cut into `workers` west-to-east slices that share their border
/// column, so a drone crossing from one slice to the next is covered by both for a while
/// (absolute tile paths, in `dir`).
fn worker_maps(dir: &Path, workers: usize, split: bool) -> Result<Vec<PathBuf>, BoxError> {
    if !split || workers < 2 {
        return Ok(vec![sample_map(); workers]);
    }
    let map = Map::from_csv(&sample_map())?;
    let mut columns: Vec<f64> = map.tiles.iter().map(|t| t.top_left.lon_deg()).collect();
    columns.sort_by(f64::total_cmp);
    columns.dedup_by(|a, b| (*a - *b).abs() < 1e-4);
    if columns.len() < workers + 1 {
        return Err(format!(
            "--split-map: {} tile columns cannot give {workers} overlapping slices",
            columns.len()
        )
        .into());
    }
    // Slice i spans columns [i*step, i*step + width), neighbours sharing one column.
    let step = (columns.len() - 1) / workers;
    (0..workers)
        .map(|i| {
            let (from, to) = (columns[i * step], columns[(i + 1) * step]);
            let mut csv = String::from(
                "Filename,Top_left_lat,Top_left_lon,Bottom_right_lat,Bottom_right_long\n",
            );
            for t in map
                .tiles
                .iter()
                .filter(|t| (from - 1e-4..=to + 1e-4).contains(&t.top_left.lon_deg()))
            {
                csv += &format!(
                    "{},{},{},{},{}\n",
                    map.tile_path(t).display(),
                    t.top_left.lat_deg(),
                    t.top_left.lon_deg(),
                    t.bottom_right.lat_deg(),
                    t.bottom_right.lon_deg()
                );
            }
            let path = dir.join(format!("map_w{i}.csv"));
            std::fs::write(&path, csv)?;
            Ok(path)
        })
        .collect()
}

/// Simulated flights over the sample map and each worker's map cache, in the work folder.
fn prepare(config: &LoadConfig) -> Result<(Vec<PathBuf>, Vec<Vec<Capture>>), BoxError> {
    let dir = &config.work_dir;
    std::fs::create_dir_all(dir)?;
    wildfix_engine::onnx::init_runtime()?;
    let extractor = engine::extractor(ExtractorKind::default())?;
    let mut caches = Vec::new();
    for (i, csv) in worker_maps(dir, config.workers, config.split_map)?
        .iter()
        .enumerate()
    {
        let cache = dir.join(format!("map_w{i}.wfx"));
        engine::build_index(csv, extractor.as_ref(), IndexParams::default(), |_, _| {})?
            .save(&cache)?;
        caches.push(cache);
    }
    let map = Map::from_csv(&sample_map())?;
    let frames = (config.rate_hz * config.seconds).ceil().max(1.0) as usize;
    let mut flights = Vec::new();
    for k in 0..FLIGHTS.min(config.drones.max(1)) {
        let out = dir.join(format!("flight{k}"));
        std::fs::create_dir_all(&out)?;
        simulate::simulate(
            &map,
            &SimConfig {
                count: frames,
                seed: 100 + k as u64,
                track: true,
                out_of_map_fraction: 0.0,
                ..SimConfig::default()
            },
            &out,
            |_| {},
        )?;
        flights.push(source::load_wildnav(&out.join(METADATA_FILE), None)?);
    }
    Ok((caches, flights))
}

/// Runs the load test and returns its figures. Progress goes to stdout.
///
/// # Errors
/// When the map, flights or child processes cannot be prepared.
pub fn run(config: &LoadConfig) -> Result<LoadReport, BoxError> {
    println!(
        "preparing: map cache and {} simulated flights of {:.0} s at {} Hz",
        FLIGHTS.min(config.drones.max(1)),
        config.seconds,
        config.rate_hz
    );
    let (caches, flights) = prepare(config)?;
    let router_ep = free_loopback_endpoint()?;
    let mut router = Proc::spawn(
        "router",
        vec!["router".into(), "--listen".into(), router_ep.clone()],
    )?;
    std::thread::sleep(Duration::from_millis(300));
    let mut workers: Vec<Proc> = (0..config.workers)
        .map(|i| {
            Proc::spawn(
                &format!("w{i}"),
                vec![
                    "worker".into(),
                    "--id".into(),
                    format!("w{i}"),
                    "--connect".into(),
                    router_ep.clone(),
                    "--map".into(),
                    caches[i].display().to_string(),
                    "--threads".into(),
                    config.engine_threads.to_string(),
                ],
            )
        })
        .collect::<Result<_, _>>()?;
    let mut coordinator = Proc::spawn(
        "coordinator",
        vec!["coordinator".into(), "--connect".into(), router_ep.clone()],
    )?;
    let observer_options = ZenohOptions {
        mode: Mode::Client,
        connect: vec![router_ep.clone()],
        ..ZenohOptions::default()
    };
    let observer = open_retrying(&observer_options, Duration::from_secs(10))?;
    if !wait_tokens(
        &observer,
        keys::ALL_EDGES,
        config.workers,
        Duration::from_secs(60),
    ) || !wait_tokens(&observer, keys::COORDINATOR, 1, Duration::from_secs(10))
    {
        return Err("workers or coordinator did not come up within a minute".into());
    }
    let log = Arc::new(AssignmentLog::default());
    let log_cb = log.clone();
    let _assignments = observer
        .declare_subscriber(keys::ALL_ASSIGNMENTS)
        .callback(move |s: Sample| log_cb.record(&s))
        .wait()?;
    println!(
        "site up: router {router_ep}, {} workers x {} engine threads, coordinator; flying {} drones at {} Hz for {:.0} s",
        config.workers, config.engine_threads, config.drones, config.rate_hz, config.seconds
    );

    let done = Arc::new(AtomicU64::new(0));
    let fixes = Arc::new(AtomicU64::new(0));
    let start = Instant::now();
    let mut faults = BTreeMap::new();
    let rows: Vec<Vec<FrameRow>> = std::thread::scope(|scope| -> Result<_, BoxError> {
        let mut handles = Vec::new();
        for i in 0..config.drones {
            let captures = &flights[i % flights.len()];
            let (done, fixes) = (done.clone(), fixes.clone());
            let link = observer_options.clone();
            let drone = DroneId::new(format!("d{i:03}"))?;
            let stagger = Duration::from_secs_f64(i as f64 / config.drones as f64 / config.rate_hz);
            handles.push(scope.spawn(move || {
                std::thread::sleep(stagger);
                let replay_config = ReplayConfig {
                    timeout: config.timeout,
                    pacing: Pacing::Rate(config.rate_hz),
                    ..ReplayConfig::new(drone, link)
                };
                replay(captures, &replay_config, |row| {
                    done.fetch_add(1, Ordering::Relaxed);
                    if row.is_fix() {
                        fixes.fetch_add(1, Ordering::Relaxed);
                    }
                })
            }));
        }
        // Faults and progress from this thread while the drones fly.
        let mut pending: Vec<ScheduledFault> = config.faults.clone();
        pending.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
        let total = config.drones as u64 * flights[0].len() as u64;
        let mut next_progress = start + Duration::from_secs(5);
        while handles.iter().any(|h| !h.is_finished()) {
            let now = Instant::now();
            if let Some(f) = pending.first().copied() {
                if now.duration_since(start).as_secs_f64() >= f.at_s {
                    pending.remove(0);
                    let (name, result) = inject(
                        f.fault,
                        config,
                        &mut router,
                        &mut workers,
                        &mut coordinator,
                        &observer,
                        &log,
                        &flights[0],
                    );
                    println!("fault {name} at {:.1} s: {result}", f.at_s);
                    faults.insert(name, result);
                }
            }
            if now >= next_progress {
                println!(
                    "{:>5.1} s: {}/{} frames done, {} fixes",
                    now.duration_since(start).as_secs_f64(),
                    done.load(Ordering::Relaxed),
                    total,
                    fixes.load(Ordering::Relaxed)
                );
                next_progress = now + Duration::from_secs(5);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .map_err(|_| BoxError::from("a drone thread panicked"))?
                    .map_err(BoxError::from)
            })
            .collect()
    })?;
    // What an operator's `edge-server fleet` prints at the end of the flight.
    match coordinator::fetch_fleet(&observer, Duration::from_secs(2)) {
        Ok(fleet) => print!("{}", coordinator::render_fleet(&fleet)),
        Err(e) => println!("fleet report: {e}"),
    }
    let expected = flights[0].len();
    let mut report = summarize(&rows, expected);
    report.workers = config.workers;
    report.worker_moves = log.moves();
    if let Some(flood) = faults.get_mut("flood") {
        compare_during(flood, &rows);
    }
    report.faults = faults;
    let _ = observer.close().wait();
    Ok(report)
}

fn open_retrying(options: &ZenohOptions, patience: Duration) -> Result<Session, BoxError> {
    let deadline = Instant::now() + patience;
    loop {
        match options.open() {
            Ok(s) => return Ok(s),
            Err(e) if Instant::now() >= deadline => return Err(e.into()),
            Err(_) => std::thread::sleep(Duration::from_millis(200)),
        }
    }
}

/// Injects one fault and says what it measured.
#[allow(clippy::too_many_arguments)]
fn inject(
    fault: Fault,
    config: &LoadConfig,
    router: &mut Proc,
    workers: &mut [Proc],
    coordinator: &mut Proc,
    observer: &Session,
    log: &AssignmentLog,
    flight: &[Capture],
) -> (String, Value) {
    let quote = |s: String| json!({ "error": s });
    match fault {
        Fault::KillWorker => {
            let before = log.workers_at(Instant::now());
            let mut per_worker: BTreeMap<WorkerId, Vec<DroneId>> = BTreeMap::new();
            for (d, w) in &before {
                if let Some(w) = w {
                    per_worker.entry(w.clone()).or_default().push(d.clone());
                }
            }
            let Some((victim, drones)) = per_worker.into_iter().max_by_key(|(_, d)| d.len()) else {
                return ("kill_worker".into(), quote("no worker had drones".into()));
            };
            let Some(proc) = workers.iter_mut().find(|p| p.name == victim.as_str()) else {
                return ("kill_worker".into(), quote(format!("{victim} not ours")));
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
            let result = json!({
                "worker": victim.as_str(),
                "drones": drones.len(),
                "reassigned_max_ms": worst.map(|w| (w.as_secs_f64() * 1e3).round()),
            });
            ("kill_worker".into(), result)
        }
        Fault::RestartRouter => {
            let t = Instant::now();
            let result = router.respawn().map_err(|e| e.to_string()).and_then(|()| {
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
            coordinator.kill();
            std::thread::sleep(Duration::from_secs(1));
            let t = Instant::now();
            if let Err(e) = coordinator.respawn() {
                return ("kill_coordinator".into(), quote(e.to_string()));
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
        Fault::Flood => (
            "flood".into(),
            flood(observer, flight, FLOOD_HZ, FLOOD_LENGTH),
        ),
        Fault::Rogue => (
            "rogue".into(),
            rogue(observer, 20.0, Duration::from_secs(5)),
        ),
    }
}

/// A drone that ignores its grant: valid frames at `hz` for `length`, answers counted.
fn flood(session: &Session, flight: &[Capture], hz: f64, length: Duration) -> Value {
    let drone = DroneId::new("flooder").unwrap_or_else(|_| unreachable!("a valid literal id"));
    let answered = Arc::new(AtomicU64::new(0));
    let mut sent = 0u64;
    let start = Instant::now();
    let start_us = now_us();
    while start.elapsed() < length {
        let capture = &flight[sent as usize % flight.len()];
        let Ok(frame) =
            wildfix_agent::prepare::build_frame(capture, &drone, sent, now_us(), 150_000)
        else {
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
                .callback(once(move |_| {
                    answered.fetch_add(1, Ordering::Relaxed);
                }))
                .wait();
            sent += 1;
        }
        std::thread::sleep(Duration::from_secs_f64(1.0 / hz));
    }
    std::thread::sleep(Duration::from_secs(2));
    json!({
        "sent": sent,
        "answered": answered.load(Ordering::Relaxed),
        "window_us": [start_us, now_us()],
    })
}

/// Malformed frames at `hz` for `length`; how many were refused with a reason.
fn rogue(session: &Session, hz: f64, length: Duration) -> Value {
    let refused = Arc::new(AtomicU64::new(0));
    let mut sent = 0u64;
    let start = Instant::now();
    let garbage: [&[u8]; 3] = [b"not a frame", b"WF\x00\x02\x01\xff\xff\xff", &[0u8; 3000]];
    while start.elapsed() < length {
        let refused = refused.clone();
        let _ = session
            .get(keys::frame(
                &DroneId::new("rogue").unwrap_or_else(|_| unreachable!("a valid literal id")),
            ))
            .payload(garbage[sent as usize % garbage.len()].to_vec())
            .target(QueryTarget::BestMatching)
            .consolidation(ConsolidationMode::None)
            .timeout(Duration::from_secs(2))
            .callback(once(move |reply: Reply| {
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
    std::thread::sleep(Duration::from_secs(2));
    json!({ "sent": sent, "refused_with_reason": refused.load(Ordering::Relaxed) })
}

/// Adds the honest drones' p95 round trip inside the fault's `window_us` and before it.
fn compare_during(fault: &mut Value, rows: &[Vec<FrameRow>]) {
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
            .map(|r| r.round_trip().as_secs_f64() * 1e3)
            .collect();
        v.sort_by(f64::total_cmp);
        percentile(&v, 0.95).round()
    };
    fault["others_p95_ms_before"] = json!(p95(&|t| t < from));
    fault["others_p95_ms_during"] = json!(p95(&|t| (from..=to).contains(&t)));
}

/// A reply callback that only looks at a query's first reply (several workers may answer).
fn once(f: impl Fn(Reply) + Send + Sync + 'static) -> impl Fn(Reply) + Send + Sync + 'static {
    let first = std::sync::atomic::AtomicBool::new(true);
    move |reply| {
        if first.swap(false, Ordering::Relaxed) {
            f(reply);
        }
    }
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    let rank = ((sorted.len().saturating_sub(1)) as f64 * p).round() as usize;
    sorted.get(rank).copied().unwrap_or(0.0)
}

/// The figures of the drones' rows (`expected` frames per drone).
fn summarize(rows: &[Vec<FrameRow>], expected: usize) -> LoadReport {
    let mut r = LoadReport {
        drones: rows.len(),
        frames_captured: rows.len() * expected,
        ..LoadReport::default()
    };
    let mut rtts = Vec::new();
    let (mut queue_ms, mut edge_ms) = (Vec::new(), Vec::new());
    let mut errors = Vec::new();
    let mut localized = 0usize;
    for drone in rows {
        r.unanswered += expected.saturating_sub(drone.len());
        for row in drone {
            let reason = row.reason.as_deref().unwrap_or("");
            let sent = row.server.is_some() || !row.round_trip().is_zero();
            if reason.starts_with("throttled:") {
                r.throttled += 1;
                continue;
            }
            if reason == "lost by the agent" {
                r.unanswered += 1;
                continue;
            }
            if !sent {
                r.dropped += 1;
                continue;
            }
            r.frames_sent += 1;
            rtts.push(row.round_trip().as_secs_f64() * 1e3);
            if let Some(server) = row.server {
                queue_ms.push(server.queue_us as f64 / 1e3);
                edge_ms.push(server.total_us as f64 / 1e3);
            }
            if row.is_fix() {
                r.fixes += 1;
                if let Some(e) = row.row.error_m() {
                    errors.push(e);
                    if e <= WRONG_M {
                        localized += 1;
                    } else {
                        r.wrong += 1;
                    }
                }
            } else if row.server.is_some() && reason.starts_with("dropped:") {
                r.dropped += 1;
                r.edge_dropped += 1;
            } else {
                r.no_fix += 1;
                if row.server.is_none() {
                    r.link_no_fix += 1;
                }
            }
        }
    }
    rtts.sort_by(f64::total_cmp);
    r.p50_ms = percentile(&rtts, 0.50);
    r.p95_ms = percentile(&rtts, 0.95);
    r.p99_ms = percentile(&rtts, 0.99);
    for v in [&mut queue_ms, &mut edge_ms] {
        v.sort_by(f64::total_cmp);
    }
    r.edge_queue_p50_ms = percentile(&queue_ms, 0.5);
    r.edge_total_p50_ms = percentile(&edge_ms, 0.5);
    r.mae_m = if errors.is_empty() {
        0.0
    } else {
        errors.iter().sum::<f64>() / errors.len() as f64
    };
    r.localized_pct = if r.frames_sent == 0 {
        0.0
    } else {
        100.0 * localized as f64 / r.frames_sent as f64
    };
    r
}

/// Where the load test keeps its scratch files by default.
pub fn default_work_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("target/loadtest")
}
