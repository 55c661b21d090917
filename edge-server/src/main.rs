//! `edge-server`: the command-line front end of the wildfix localization engine.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use clap::builder::{PossibleValue, PossibleValuesParser, TypedValueParser};
use clap::{Args, Parser, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

use wildfix_dataset::{read_photo_metadata, write_results_csv, PathPolicy, ResultRow, Summary};
use wildfix_engine::batch::{self, BatchOptions};
use wildfix_engine::engine::{self, EngineConfig, ExtractorKind, MatcherKind, MethodKind};
use wildfix_engine::map::Map;
use wildfix_engine::map_index::IndexParams;
use wildfix_engine::EngineError;
use wildfix_geo::Prior;
use wildfix_geo::{LatLon, Metres};
use wildfix_sim::{simulate, SimConfig};

use wildfix_agent::replay::Pacing;
use wildfix_edge::config::ServiceConfig;
use wildfix_edge::coordinator::{self, Coordinator, CoordinatorConfig};
use wildfix_edge::demo::{self, DemoOptions};
use wildfix_edge::service::EdgeServer;
use wildfix_edge::site::{self, Roster, SiteConfig};
use wildfix_edge::ServiceError;
use wildfix_net::{Mode, ZenohOptions};
use wildfix_protocol::{DroneId, WorkerId};
use zenoh::Wait;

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
        #[arg(long, value_parser = choice::<ExtractorKind>(), default_value_t)]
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
    /// Coordinate the swarm until Ctrl-C: assign drones to workers, share capacity as frame
    /// rates, answer fleet queries.
    Coordinate(SessionArgs),
    /// Print the fleet as the coordinator sees it: drones, their worker, last fix, worker load.
    Fleet {
        #[command(flatten)]
        session: SessionArgs,
        /// Give up after this long without an answer, milliseconds.
        #[arg(long, default_value_t = 3000)]
        timeout_ms: u64,
    },
    /// Run a Zenoh router until Ctrl-C from a zenohd-format JSON5 file (the one `zenohd -c`
    /// takes, e.g. from `site-config`).
    Router {
        /// Router configuration file.
        #[arg(long)]
        config: PathBuf,
    },
    /// Write the router configuration of a secured site: mutual TLS and per-drone,
    /// per-worker access control.
    SiteConfig(SiteConfigArgs),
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
    /// Zenoh role: peer, client or router.
    #[arg(long)]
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

/// How a coordinator or operator console joins the site.
#[derive(Args)]
struct SessionArgs {
    /// JSON5 session options (mode, listen, connect, TLS); the options below override it.
    #[arg(long)]
    session: Option<PathBuf>,
    /// Endpoint(s) to connect to, e.g. the site router tls/10.0.0.2:7447.
    #[arg(long)]
    connect: Vec<String>,
    /// Endpoint(s) to listen on.
    #[arg(long)]
    listen: Vec<String>,
    /// Zenoh role: peer, client or router.
    #[arg(long)]
    mode: Option<Mode>,
}

impl SessionArgs {
    fn options(self) -> Result<ZenohOptions, ServiceError> {
        let mut options = match &self.session {
            Some(path) => {
                let bad = |e: String| ServiceError::Config(format!("{}: {e}", path.display()));
                let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
                json5::from_str(&text).map_err(|e| bad(e.to_string()))?
            }
            None => ZenohOptions::default(),
        };
        if !self.connect.is_empty() {
            options.connect = self.connect;
        }
        if !self.listen.is_empty() {
            options.listen = self.listen;
        }
        options.mode = self.mode.unwrap_or(options.mode);
        Ok(options)
    }
}

#[derive(Args)]
struct SiteConfigArgs {
    /// Drone ids (certificate common names), comma-separated.
    #[arg(long, value_delimiter = ',', required = true)]
    drones: Vec<DroneId>,
    /// Edge worker ids, comma-separated.
    #[arg(long, value_delimiter = ',', required = true)]
    workers: Vec<WorkerId>,
    /// Coordinator name(s).
    #[arg(long, value_delimiter = ',')]
    coordinator: Vec<String>,
    /// Operator console names.
    #[arg(long, value_delimiter = ',')]
    operators: Vec<String>,
    /// Folder of ca.crt, router.crt and router.key on the router's host.
    #[arg(long)]
    pki: PathBuf,
    /// TLS endpoint(s) to listen on.
    #[arg(long, default_value = "tls/0.0.0.0:7447")]
    listen: Vec<String>,
    /// Host names/IPs clients reach the router by (router.crt's SANs, make-test-pki.sh's
    /// ROUTER_HOSTS), comma-separated: no client may be named after one.
    #[arg(long, value_delimiter = ',', default_value = site::DEFAULT_ROUTER_HOST)]
    router_hosts: Vec<String>,
    /// Configuration file to write.
    #[arg(long)]
    out: PathBuf,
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
    /// Read the metadata's files even when they are absolute, have `..` or lead out of the
    /// images folder (by default such rows are refused).
    #[arg(long)]
    allow_outside_paths: bool,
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
    #[arg(long, value_parser = choice::<MethodKind>(), default_value_t)]
    method: MethodKind,
    /// Keypoint extractor of the deep method.
    #[arg(long, value_parser = choice::<ExtractorKind>(), default_value_t)]
    extractor: ExtractorKind,
    /// Descriptor matcher of the deep method.
    #[arg(long, value_parser = choice::<MatcherKind>(), default_value_t)]
    matcher: MatcherKind,
    #[command(flatten)]
    index: IndexArgs,
}

/// An engine choice on the command line: the names are the engine's, the help is the CLI's.
trait Choice: Copy + std::str::FromStr<Err = EngineError> + Send + Sync + 'static {
    const ALL: &'static [Self];
    fn name(self) -> &'static str;
    fn help(self) -> &'static str;
}

impl Choice for ExtractorKind {
    const ALL: &'static [Self] = Self::ALL;
    fn name(self) -> &'static str {
        self.name()
    }
    fn help(self) -> &'static str {
        match self {
            Self::Xfeat => "XFeat on ONNX Runtime (the CPU default)",
            Self::Aliked => "ALIKED-n16 on ONNX Runtime (slower; a GPU path)",
        }
    }
}

impl Choice for MatcherKind {
    const ALL: &'static [Self] = Self::ALL;
    fn name(self) -> &'static str {
        self.name()
    }
    fn help(self) -> &'static str {
        match self {
            Self::Mnn => "Mutual nearest neighbour (the cheap CPU path)",
            Self::Lightglue => {
                "MNN to search, then the learned LightGlue matcher of the chosen extractor \
                 (LighterGlue for XFeat) on regions of at most a few thousand map keypoints"
            }
        }
    }
}

impl Choice for MethodKind {
    const ALL: &'static [Self] = Self::ALL;
    fn name(self) -> &'static str {
        self.name()
    }
    fn help(self) -> &'static str {
        match self {
            Self::Deep => "Deep local features (default)",
            Self::Template => {
                "Normalised cross-correlation of photo patches (the thesis' template-matching \
                 baseline)"
            }
        }
    }
}

/// Parses one of `T`'s names; help lists each with its description.
fn choice<T: Choice>() -> impl TypedValueParser<Value = T> {
    PossibleValuesParser::new(
        T::ALL
            .iter()
            .map(|&k| PossibleValue::new(Choice::name(k)).help(k.help())),
    )
    .try_map(|s| s.parse::<T>())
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

fn localize(args: &LocalizeArgs) -> Result<(), ServiceError> {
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
        paths: if args.allow_outside_paths {
            PathPolicy::Anywhere
        } else {
            PathPolicy::Confined
        },
    };
    println!(
        "method: {}, {} photos",
        localizer.method_name(),
        photos.len()
    );
    let rows = batch::run(&localizer, &photos, &images, options, |row| {
        let what = match (&row.outcome.result, row.to_row().error_m()) {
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
    let rows: Vec<ResultRow> = rows.iter().map(batch::Localized::to_row).collect();
    write_results_csv(&args.out, &rows)?;
    println!("{}", Summary::from_rows(&rows));
    if let Some(dir) = &args.plot {
        for p in wildfix_eval::write_plots(dir, &rows)? {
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
    wait_for_ctrl_c()?;
    println!("stopping: answering the frames in flight");
    server.shutdown();
    Ok(())
}

/// Blocks until Ctrl-C or SIGTERM (systemd's and podman's stop), or until they cannot be
/// waited for, which is reported.
fn wait_for_ctrl_c() -> Result<(), ServiceError> {
    let waited = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| ServiceError::Config(format!("cannot wait for Ctrl-C: {e}")))?
        .block_on(async {
            let mut term =
                tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
            tokio::select! {
                r = tokio::signal::ctrl_c() => r,
                _ = term.recv() => Ok(()),
            }
        });
    if let Err(e) = waited {
        eprintln!("cannot wait for Ctrl-C ({e}); stopping");
    }
    Ok(())
}

fn coordinate(session: SessionArgs) -> Result<(), ServiceError> {
    let config = CoordinatorConfig {
        zenoh: session.options()?,
        ..CoordinatorConfig::default()
    };
    let coordinator = Coordinator::start(&config)?;
    println!("coordinator running; Ctrl-C to stop (drones keep their assignments)");
    wait_for_ctrl_c()?;
    coordinator.shutdown();
    Ok(())
}

fn fleet(session: SessionArgs, timeout: Duration) -> Result<(), ServiceError> {
    let session = session.options()?.open()?;
    let report = coordinator::fetch_fleet(&session, timeout);
    if let Err(e) = session.close().wait() {
        tracing::warn!("session not closed cleanly: {e}");
    }
    print!("{}", coordinator::render_fleet(&report?));
    Ok(())
}

fn run_router(config: &Path) -> Result<(), ServiceError> {
    let router = site::run_router(site::load_router_config(config)?)?;
    println!(
        "router {} running {}; Ctrl-C to stop",
        router.zid(),
        config.display()
    );
    wait_for_ctrl_c()?;
    router.close().wait().map_err(|source| ServiceError::Zenoh {
        what: "cannot close the router",
        source,
    })
}

fn write_site_config(args: SiteConfigArgs) -> Result<(), ServiceError> {
    let roster = Roster {
        drones: args.drones,
        workers: args.workers,
        coordinators: args.coordinator,
        operators: args.operators,
    };
    let site = SiteConfig {
        router_hosts: args.router_hosts,
        ..SiteConfig::new(roster, args.listen, &args.pki)
    };
    let text = site.to_json5()?;
    std::fs::write(&args.out, text)
        .map_err(|e| ServiceError::Config(format!("{}: {e}", args.out.display())))?;
    println!("wrote {}", args.out.display());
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
        Command::Localize(args) => localize(&args),
        Command::Serve(args) => serve(args),
        Command::Demo(args) => run_demo(args),
        Command::Coordinate(session) => coordinate(session),
        Command::Fleet {
            session,
            timeout_ms,
        } => fleet(session, Duration::from_millis(timeout_ms)),
        Command::Router { config } => run_router(&config),
        Command::SiteConfig(args) => write_site_config(args),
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
            let photos = simulate(&map, &cfg, &out, |done| pb.set_position(done as u64))?;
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
    wildfix_net::init_logging();
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
