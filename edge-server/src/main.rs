//! `edge-server`: the command-line front end of the wildfix localization engine.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

use wildfix_engine::batch::{self, BatchOptions};
use wildfix_engine::engine::{self, EngineConfig, ExtractorKind, MatcherKind, MethodKind};
use wildfix_engine::geo::{LatLon, Metres};
use wildfix_engine::map::Map;
use wildfix_engine::map_index::IndexParams;
use wildfix_engine::photo::{read_photo_metadata, Prior};
use wildfix_engine::report::{self, Summary};
use wildfix_engine::simulate::{self, SimConfig};
use wildfix_engine::EngineError;

use wildfix_agent::net::Mode;
use wildfix_agent::replay::Pacing;
use wildfix_edge::config::ServiceConfig;
use wildfix_edge::demo::{self, DemoOptions};
use wildfix_edge::service::EdgeServer;
use wildfix_edge::ServiceError;
use wildfix_protocol::WorkerId;

#[derive(Parser)]
#[command(
    name = "edge-server",
    version,
    about = "GNSS-free position fixes from drone photos and a satellite map"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Extract map features once and write the versioned cache file.
    BuildMap {
        /// WildNav `map.csv`.
        #[arg(long)]
        map: PathBuf,
        /// Cache file to write.
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        index: IndexArgs,
        /// Extractor the cache is for.
        #[arg(long, value_enum, default_value_t)]
        extractor: ExtractorKind,
    },
    /// Localize every photo of a WildNav dataset and write results.csv.
    Localize(LocalizeArgs),
    /// Render simulated drone photos with truth from a map.
    Simulate {
        /// WildNav `map.csv`.
        #[arg(long)]
        map: PathBuf,
        /// Output folder (photos + photo_metadata.csv).
        #[arg(long)]
        out: PathBuf,
        /// Number of photos.
        #[arg(long, default_value_t = 50)]
        count: usize,
        /// Random seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// A continuous flight instead of independent positions.
        #[arg(long)]
        track: bool,
        /// Share of photos placed over holes or outside the map.
        #[arg(long)]
        out_of_map_fraction: Option<f64>,
        /// Systematic compass error written into the metadata, degrees.
        #[arg(long)]
        heading_bias_deg: Option<f64>,
    },
    /// Serve fixes to drones over Zenoh until Ctrl-C.
    Serve(ServeArgs),
    /// Edge server and drone agent in one process over loopback, on the bundled sample flight.
    Demo(DemoArgs),
}

#[derive(Args)]
struct ServeArgs {
    /// WildNav `map.csv` or a cache from `build-map`.
    #[arg(long)]
    map: PathBuf,
    /// JSON5 service config; the options below override it.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Endpoint(s) to listen on, e.g. tcp/0.0.0.0:7447.
    #[arg(long)]
    listen: Vec<String>,
    /// Endpoint(s) to connect to (a router, or other peers).
    #[arg(long)]
    connect: Vec<String>,
    /// Zenoh role.
    #[arg(long, value_enum)]
    mode: Option<Mode>,
    /// This worker's id.
    #[arg(long)]
    worker_id: Option<WorkerId>,
    /// Engine threads (0 = one per core).
    #[arg(long)]
    workers: Option<usize>,
    /// Frames captured longer ago than this are dropped as stale, milliseconds.
    #[arg(long)]
    stale_after_ms: Option<u64>,
    /// Frames waiting for a worker at most.
    #[arg(long)]
    queue_bound: Option<usize>,
}

#[derive(Args)]
struct DemoArgs {
    /// WildNav `map.csv`.
    #[arg(long, default_value = "data/sample/map/map.csv")]
    map: PathBuf,
    /// Dataset folder of real photos replayed after the simulated flight.
    #[arg(long, default_value = "data/sample/real")]
    real: PathBuf,
    /// Output folder.
    #[arg(long, default_value = "out/demo")]
    out: PathBuf,
    /// Frames of the simulated flight.
    #[arg(long, default_value_t = 40)]
    count: usize,
    /// Capture rate in Hz; 0 sends each frame right after the previous answer.
    #[arg(long, default_value_t = 0.0)]
    rate: f64,
}

#[derive(Args)]
struct IndexArgs {
    /// Map resolution features are extracted at, metres per pixel.
    #[arg(long, default_value_t = IndexParams::default().gsd.0)]
    gsd: f64,
}

#[derive(Args)]
struct LocalizeArgs {
    /// WildNav `map.csv` or a cache from `build-map`.
    #[arg(long)]
    map: PathBuf,
    /// WildNav `photo_metadata.csv`.
    #[arg(long)]
    photos: PathBuf,
    /// Folder of the images (default: the folder of the metadata file).
    #[arg(long)]
    images: Option<PathBuf>,
    /// results.csv to write.
    #[arg(long)]
    out: PathBuf,
    /// Write the thesis' plots (track, error per photo, error box plot) into this folder.
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Camera horizontal field of view for every photo, overriding EXIF and metadata.
    #[arg(long)]
    hfov_deg: Option<f64>,
    /// Prior latitude for every photo.
    #[arg(long, requires_all = ["prior_lon", "prior_radius_m"])]
    prior_lat: Option<f64>,
    /// Prior longitude.
    #[arg(long)]
    prior_lon: Option<f64>,
    /// Prior radius in metres.
    #[arg(long)]
    prior_radius_m: Option<f64>,
    /// Use the previous fix as the prior of the next photo.
    #[arg(long)]
    track: bool,
    /// Registration method.
    #[arg(long, value_enum, default_value_t)]
    method: MethodKind,
    /// Keypoint extractor of the deep method.
    #[arg(long, value_enum, default_value_t)]
    extractor: ExtractorKind,
    /// Descriptor matcher of the deep method.
    #[arg(long, value_enum, default_value_t)]
    matcher: MatcherKind,
    #[command(flatten)]
    index: IndexArgs,
}

fn bar(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    pb.set_style(
        ProgressStyle::with_template("{msg:>12} [{bar:40}] {pos}/{len} {elapsed}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    pb.set_message(what.to_string());
    pb
}

fn index_params(args: &IndexArgs) -> IndexParams {
    IndexParams {
        gsd: Metres(args.gsd),
        ..IndexParams::default()
    }
}

fn build_map(
    map: &Path,
    out: &Path,
    index: &IndexArgs,
    kind: ExtractorKind,
) -> Result<(), EngineError> {
    let extractor = engine::extractor(kind)?;
    let pb = bar(0, "map features");
    let index = engine::build_index(
        map,
        extractor.as_ref(),
        index_params(index),
        |done, total| {
            pb.set_length(total as u64);
            pb.set_position(done as u64);
        },
    )?;
    pb.finish();
    index.save(out)?;
    println!(
        "wrote {} ({} keypoints, {} tiles)",
        out.display(),
        index.features.len(),
        index.map.tiles.len()
    );
    Ok(())
}

fn localize(args: &LocalizeArgs) -> Result<(), EngineError> {
    let prior = match (args.prior_lat, args.prior_lon, args.prior_radius_m) {
        (Some(lat), Some(lon), Some(r)) => Some(Prior {
            centre: LatLon::new(lat, lon).map_err(|e| EngineError::Invalid(e.to_string()))?,
            radius: Metres(r),
        }),
        _ => None,
    };
    let config = EngineConfig {
        method: args.method,
        extractor: args.extractor,
        matcher: args.matcher,
        index: index_params(&args.index),
        ..EngineConfig::new(&args.map)
    };
    let pb = bar(0, "map features");
    let localizer = engine::build(&config, |done, total| {
        pb.set_length(total as u64);
        pb.set_position(done as u64);
    })?;
    pb.finish_and_clear();
    let photos = read_photo_metadata(&args.photos)?;
    let images = args.images.clone().unwrap_or_else(|| {
        args.photos
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_default()
    });
    let options = BatchOptions {
        hfov_deg: args.hfov_deg,
        prior,
        track: args.track,
    };
    println!(
        "method: {}, {} photos",
        localizer.method_name(),
        photos.len()
    );
    let rows = batch::run(&localizer, &photos, &images, options, |row| {
        let what = match (&row.outcome.result, row.error_m()) {
            (Ok(fix), Some(err)) => format!(
                "fix {:.7},{:.7} error {err:.1} m (est. {:.1} m)",
                fix.position.lat_deg(),
                fix.position.lon_deg(),
                fix.error_estimate.0
            ),
            (Ok(fix), None) => format!(
                "fix {:.7},{:.7} (est. {:.1} m)",
                fix.position.lat_deg(),
                fix.position.lon_deg(),
                fix.error_estimate.0
            ),
            (Err(reason), _) => format!("no fix: {reason}"),
        };
        println!(
            "{:<24} {what} [{:.0} ms]",
            row.filename,
            row.outcome.times.total.as_secs_f64() * 1e3
        );
    });
    report::write_results_csv(&args.out, &rows)?;
    println!("{}", Summary::from_rows(&rows));
    if let Some(dir) = &args.plot {
        for p in report::write_plots(dir, &rows)? {
            println!("wrote {}", p.display());
        }
    }
    Ok(())
}

fn serve(args: ServeArgs) -> Result<(), ServiceError> {
    let mut config = match &args.config {
        Some(path) => ServiceConfig::load(path)?,
        None => ServiceConfig::default(),
    };
    if !args.listen.is_empty() {
        config.zenoh.listen = args.listen;
    }
    if !args.connect.is_empty() {
        config.zenoh.connect = args.connect;
    }
    config.zenoh.mode = args.mode.unwrap_or(config.zenoh.mode);
    config.worker_id = args.worker_id.unwrap_or(config.worker_id);
    config.workers = args.workers.unwrap_or(config.workers);
    config.stale_after_ms = args.stale_after_ms.unwrap_or(config.stale_after_ms);
    config.queue_bound = args.queue_bound.unwrap_or(config.queue_bound);
    let pb = bar(0, "map features");
    let localizer = engine::build(&EngineConfig::new(&args.map), |done, total| {
        pb.set_length(total as u64);
        pb.set_position(done as u64);
    })?;
    pb.finish_and_clear();
    let server = EdgeServer::start(&config, std::sync::Arc::new(localizer))?;
    println!(
        "edge {} serving wildfix/uav/*/frame on {} ({} engine threads); Ctrl-C to stop",
        config.worker_id,
        config.zenoh.listen.join(", "),
        config.worker_threads()
    );
    let ctrl_c = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| ServiceError::Config(format!("cannot wait for Ctrl-C: {e}")))?
        .block_on(tokio::signal::ctrl_c());
    if let Err(e) = ctrl_c {
        eprintln!("cannot wait for Ctrl-C ({e}); stopping");
    }
    println!("stopping: answering the frames in flight");
    server.shutdown();
    Ok(())
}

fn run_demo(args: DemoArgs) -> Result<(), ServiceError> {
    let options = DemoOptions {
        map: args.map,
        real: Some(args.real),
        out: args.out,
        count: args.count,
        pacing: if args.rate == 0.0 {
            Pacing::Lockstep
        } else {
            Pacing::Rate(args.rate)
        },
    };
    println!(
        "rendering a {}-frame flight, starting the edge and a drone on loopback...",
        options.count
    );
    let report = demo::run(&options, |row| println!("{}", row.describe()))?;
    println!("{}", wildfix_agent::rows::summary(&report.rows));
    println!("wrote {}", report.csv.display());
    for p in &report.plots {
        println!("wrote {}", p.display());
    }
    Ok(())
}

fn run(cli: Cli) -> Result<(), ServiceError> {
    match cli.command {
        Command::BuildMap {
            map,
            out,
            index,
            extractor,
        } => Ok(build_map(&map, &out, &index, extractor)?),
        Command::Localize(args) => Ok(localize(&args)?),
        Command::Serve(args) => serve(args),
        Command::Demo(args) => run_demo(args),
        Command::Simulate {
            map,
            out,
            count,
            seed,
            track,
            out_of_map_fraction,
            heading_bias_deg,
        } => {
            let defaults = SimConfig::default();
            let cfg = SimConfig {
                count,
                seed,
                track,
                out_of_map_fraction: out_of_map_fraction.unwrap_or(defaults.out_of_map_fraction),
                heading_bias_deg: heading_bias_deg.unwrap_or(defaults.heading_bias_deg),
                ..defaults
            };
            let map = Map::from_csv(&map)?;
            std::fs::create_dir_all(&out).map_err(|e| EngineError::io(&out, e))?;
            let pb = bar(count as u64, "rendering");
            let photos = simulate::simulate(&map, &cfg, &out, |done| pb.set_position(done as u64))?;
            pb.finish();
            println!(
                "wrote {} photos and photo_metadata.csv to {}",
                photos.len(),
                out.display()
            );
            Ok(())
        }
    }
}

fn main() -> ExitCode {
    wildfix_agent::net::init_logging();
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
