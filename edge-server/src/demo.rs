//! `edge-server demo`: an edge server and a drone agent in one process, talking Zenoh over
//! loopback, on a flight rendered from the sample map plus the sample's real photos.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use wildfix_agent::replay::{self, Pacing, ReplayConfig};
use wildfix_agent::rows::{self, FrameRow};
use wildfix_agent::source;
use wildfix_dataset::PathPolicy;
use wildfix_engine::engine::{self, EngineConfig};
use wildfix_engine::map::Map;
use wildfix_engine::onnx;
use wildfix_net::{free_loopback_endpoint, ZenohOptions};
use wildfix_protocol::DroneId;
use wildfix_sim::{simulate, SimConfig, METADATA_FILE};

use crate::config::ServiceConfig;
use crate::service::EdgeServer;
use crate::ServiceError;

/// What the demo runs on.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoOptions {
    /// WildNav `map.csv` (the index is built at start).
    pub map: PathBuf,
    /// A WildNav dataset folder (`photo_metadata.csv` + images) replayed after the simulated
    /// flight; `None` for the simulated flight only.
    pub real: Option<PathBuf>,
    /// Output folder: the rendered flight, `fixes.csv` and the plots.
    pub out: PathBuf,
    /// Frames of the simulated flight.
    pub count: usize,
    /// How the agent paces its frames.
    pub pacing: Pacing,
}

/// What the demo produced.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoReport {
    /// One row per frame.
    pub rows: Vec<FrameRow>,
    /// The fixes CSV.
    pub csv: PathBuf,
    /// The plots written.
    pub plots: Vec<PathBuf>,
}

/// Runs the demo, calling `on_row` as each frame's answer arrives.
///
/// # Errors
/// When ONNX Runtime or the models are missing, the map is unusable, the loopback session
/// cannot open or an output file cannot be written.
pub fn run(
    options: &DemoOptions,
    on_row: impl FnMut(&FrameRow),
) -> Result<DemoReport, ServiceError> {
    onnx::init_runtime()?;
    let flight = options.out.join("flight");
    let map = Map::from_csv(&options.map)?;
    // Waypoints stay on the map, so the flight shows tracking; off-map photos are covered
    // by the tests.
    let sim = SimConfig {
        count: options.count,
        track: true,
        out_of_map_fraction: 0.0,
        ..SimConfig::default()
    };
    simulate(&map, &sim, &flight, |_| {})?;
    let simulated = source::open_wildnav(&flight.join(METADATA_FILE), None, PathPolicy::Confined)?;
    let real = options
        .real
        .as_ref()
        .map(|real| source::open_wildnav(&real.join(METADATA_FILE), None, PathPolicy::Confined))
        .transpose()?;
    let localizer = Arc::new(engine::build(&EngineConfig::new(&options.map), |_, _| {})?);

    let endpoint = free_loopback_endpoint()?;
    let edge = ServiceConfig {
        zenoh: ZenohOptions {
            listen: vec![endpoint.clone()],
            ..ZenohOptions::default()
        },
        ..ServiceConfig::default()
    };
    let server = EdgeServer::start(&edge, localizer)?;
    let drone = DroneId::new("demo-1").map_err(|e| ServiceError::Config(e.to_string()))?;
    let agent = ReplayConfig {
        pacing: options.pacing,
        // Real photos without a prior search the whole map at several headings: seconds in a
        // debug build.
        timeout: Duration::from_secs(20),
        ..ReplayConfig::new(
            drone,
            ZenohOptions {
                connect: vec![endpoint],
                ..ZenohOptions::default()
            },
        )
    };
    let replayed = replay::replay(simulated.chain(real.into_iter().flatten()), &agent, on_row);
    server.shutdown();
    let rows = replayed?;

    let csv = options.out.join("fixes.csv");
    rows::write_csv(&csv, &rows)?;
    let plots = wildfix_eval::write_plots(&options.out, &rows::result_rows(&rows))?;
    Ok(DemoReport { rows, csv, plots })
}
