//! The multi-drone load test behind `cargo run --release -p tests --bin loadtest`: a Zenoh
//! router, M edge workers and the coordinator as child processes (so faults are real process
//! kills), N drones replaying simulated flights through the router from this process, optional
//! fault injection, and one summary.
//!
//! Children are this same binary started as `loadtest node <role>`; they exit when their
//! stdin closes, so a crashed parent leaves no orphans.

mod faults;
mod memory;
mod nodes;
mod summary;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde_json::Value;
use wildfix_agent::replay::{replay, Pacing, ReplayConfig};
use wildfix_agent::rows::FrameRow;
use wildfix_agent::source::{self, Capture};
use wildfix_dataset::PathPolicy;
use wildfix_edge::coordinator;
use wildfix_engine::engine::{self, ExtractorKind};
use wildfix_engine::map::{Map, MapSpec, TileSet};
use wildfix_engine::map_index::IndexParams;
use wildfix_net::{free_loopback_endpoint, Mode, ZenohOptions};
use wildfix_protocol::{keys, DroneId};
use wildfix_sim::{simulate, SimConfig, METADATA_FILE};
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

use crate::{sample_map, wait_tokens};
use faults::AssignmentLog;
pub use faults::{Fault, ScheduledFault};
pub use nodes::{log_children_as, run_node, Node};
use nodes::{Proc, Site};

/// A fix further than this from the truth counts as wrong (the thesis' threshold).
const WRONG_M: f64 = 50.0;
/// Simulated flights shared among the drones (each drone has its own track on the edge).
const FLIGHTS: usize = 4;

type BoxError = Box<dyn std::error::Error + Send + Sync>;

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
    /// Inject the fault schedule again every this many seconds (a soak), offsets from the
    /// start of each period; `None`: once.
    pub repeat_faults_s: Option<f64>,
    /// Give each worker only a west-to-east slice of the map's tiles instead of the whole
    /// map, so the coordinator must assign by region and move drones between workers.
    pub split_map: bool,
    /// Scratch folder (map cache, simulated flights).
    pub work_dir: PathBuf,
    /// The router's endpoint, for an operator console to join the run; `None`: a free
    /// loopback port.
    pub router: Option<String>,
    /// Fly only once a line arrives on stdin (when a console that must see every frame has
    /// joined the site).
    pub wait_for_start: bool,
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
    /// Frames dropped by the edge (queue full, stale, cancelled) or by the drone's own send
    /// queue.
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
    /// Per fault, what was measured (e.g. reassignment time); a repeated fault's later
    /// injections as `name#2`, `name#3`, ...
    pub faults: BTreeMap<String, Value>,
    /// Per site process (router, workers, coordinator): resident memory after warm-up, at
    /// the end and at the peak, and its growth, sampled every second.
    pub memory: Value,
}

impl LoadReport {
    /// One JSON object on one line.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_else(|e| format!("{{\"error\":\"{e}\"}}"))
    }
}

/// The map.csv of each worker: the sample map, or with `split`, its tile columns (tiles with
/// the same western edge) cut into `workers` west-to-east slices that share their border
/// column, so a drone crossing from one slice to the next is covered by both for a while
/// (in `dir`, with copies of the tiles: a map.csv may only name files in its own folder).
fn worker_maps(dir: &Path, workers: usize, split: bool) -> Result<Vec<PathBuf>, BoxError> {
    if !split || workers < 2 {
        return Ok(vec![sample_map(); workers]);
    }
    let map = TileSet::from_csv(&sample_map())?;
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
    for t in &map.tiles {
        let copy = dir.join(&t.file);
        if !copy.exists() {
            std::fs::copy(map.tile_path(t), copy)?;
        }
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
                    t.file,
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
        engine::build_index(
            &MapSpec::path(csv),
            extractor.as_ref(),
            IndexParams::default(),
            |_, _| {},
        )?
        .save(&cache)?;
        caches.push(cache);
    }
    let map = Map::from_csv(&sample_map())?;
    let frames = (config.rate_hz * config.seconds).ceil().max(1.0) as usize;
    let mut flights = Vec::new();
    for k in 0..FLIGHTS.min(config.drones.max(1)) {
        let out = dir.join(format!("flight{k}"));
        std::fs::create_dir_all(&out)?;
        simulate(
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
        // Held in memory: the drones fly the same few flights.
        flights.push(
            source::open_wildnav(&out.join(METADATA_FILE), None, PathPolicy::Confined)?
                .collect::<Result<_, _>>()?,
        );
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
    let router_ep = match &config.router {
        Some(endpoint) => endpoint.clone(),
        None => free_loopback_endpoint()?,
    };
    let router = Proc::spawn(
        "router",
        vec!["router".into(), "--listen".into(), router_ep.clone()],
    )?;
    std::thread::sleep(Duration::from_millis(300));
    let workers: Vec<Proc> = (0..config.workers)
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
    let coordinator = Proc::spawn(
        "coordinator",
        vec!["coordinator".into(), "--connect".into(), router_ep.clone()],
    )?;
    let mut site = Site {
        router,
        workers,
        coordinator,
    };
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
    if config.wait_for_start {
        println!("waiting for a line on stdin to start flying");
        // End of input starts it too.
        std::io::stdin().read_line(&mut String::new())?;
    }

    let done = Arc::new(AtomicU64::new(0));
    let fixes = Arc::new(AtomicU64::new(0));
    let start = Instant::now();
    let mut measured = BTreeMap::new();
    let mut memory = memory::MemoryLog::default();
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
        // Faults, memory samples and progress from this thread while the drones fly.
        let mut pending = fault_schedule(config);
        let mut next_sample = start;
        let total = config.drones as u64 * flights[0].len() as u64;
        let mut next_progress = start + Duration::from_secs(5);
        let mut clients = Vec::new();
        while handles.iter().any(|h| !h.is_finished()) {
            let now = Instant::now();
            if let Some(f) = pending.first().copied() {
                if now.duration_since(start).as_secs_f64() >= f.at_s {
                    pending.remove(0);
                    println!("{:>5.1} s: fault {:?}", f.at_s, f.fault);
                    if f.fault.is_client() {
                        let (observer, flight) = (&observer, &flights[0]);
                        clients.push(
                            scope.spawn(move || faults::misbehave(f.fault, observer, flight)),
                        );
                    } else if let Some((name, result)) =
                        faults::inject(f.fault, config, &mut site, &observer, &log)
                    {
                        println!("fault {name}: {result}");
                        insert_numbered(&mut measured, name, result);
                    }
                }
            }
            if now >= next_sample {
                memory.sample(now.duration_since(start).as_secs_f64(), site.pids());
                next_sample = now + Duration::from_secs(1);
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
        for client in clients {
            if let Ok(Some((name, result))) = client.join() {
                println!("fault {name}: {result}");
                insert_numbered(&mut measured, name, result);
            }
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
    let mut report = summary::summarize(&rows, expected);
    report.workers = config.workers;
    report.worker_moves = log.moves();
    if let Some(flood) = measured.get_mut("flood") {
        faults::compare_during(flood, &rows);
    }
    report.faults = measured;
    report.memory = memory.to_json();
    let _ = observer.close().wait();
    Ok(report)
}

/// The faults in the order they are due: the schedule once, or repeated every period until
/// the flight ends.
fn fault_schedule(config: &LoadConfig) -> Vec<ScheduledFault> {
    let periods = match config.repeat_faults_s {
        Some(p) if p > 0.0 => (config.seconds / p).ceil() as usize,
        _ => 1,
    };
    let period = config.repeat_faults_s.unwrap_or(0.0);
    let mut all: Vec<ScheduledFault> = (0..periods)
        .flat_map(|k| {
            config.faults.iter().map(move |f| ScheduledFault {
                at_s: f.at_s + k as f64 * period,
                ..*f
            })
        })
        .filter(|f| periods == 1 || f.at_s < config.seconds)
        .collect();
    all.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
    all
}

/// Adds a fault's figures under its name, or `name#N` for its N-th injection.
fn insert_numbered(measured: &mut BTreeMap<String, Value>, name: String, result: Value) {
    let key = (1..)
        .map(|n| {
            if n == 1 {
                name.clone()
            } else {
                format!("{name}#{n}")
            }
        })
        .find(|k| !measured.contains_key(k))
        .unwrap_or(name);
    measured.insert(key, result);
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

/// Where the load test keeps its scratch files by default.
pub fn default_work_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("target/loadtest")
}
