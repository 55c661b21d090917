//! `drone-agent`: replays a flight to a wildfix edge server over Zenoh, forwards the fixes
//! to a flight controller over MAVLink, flies live, and flies offboard missions.

use std::error::Error;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Duration;

use clap::{Args, Parser, Subcommand};

use wildfix_autopilot::connection::{FcLink, MavAddress};
use wildfix_autopilot::forward::{ForwardConfig, Forwarder};
use wildfix_autopilot::gate::GateConfig;
use wildfix_autopilot::gps_input::GpsInputConfig;
use wildfix_autopilot::mission;
use wildfix_autopilot::modes::Autopilot;
use wildfix_autopilot::offboard::{self, OffboardConfig, OnFailure};
use wildfix_autopilot::safety::Profile;
use wildfix_net::{Mode, TlsFiles, ZenohOptions};
use wildfix_protocol::Metres;

use wildfix_agent::live::{self, LiveConfig};
use wildfix_agent::prepare::DEFAULT_MAX_BYTES;
use wildfix_agent::replay::{self, Pacing, ReplayConfig};
use wildfix_agent::rows;
use wildfix_agent::stop::Stop;
use wildfix_agent::{source, AgentError};
use wildfix_dataset::PathPolicy;
use wildfix_protocol::DroneId;

#[derive(Parser)]
#[command(
    name = "drone-agent",
    version,
    about = "Sends drone frames to a wildfix edge server and records the fixes"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Replay a recorded flight (WildNav dataset or DJI photo folder) as live frames;
    /// with --mavlink, the fixes also go to a flight controller as GPS_INPUT.
    Replay {
        #[command(flatten)]
        flight: FlightArgs,
        #[command(flatten)]
        mavlink: MavlinkArgs,
    },
    /// Fly live: photos from the source, attitude and height from the flight controller's
    /// telemetry, every fix to the flight controller.
    Fly {
        #[command(flatten)]
        flight: FlightArgs,
        #[command(flatten)]
        mavlink: MavlinkArgs,
        #[command(flatten)]
        live: LiveArgs,
    },
    /// Fly a local waypoint mission in PX4 offboard / ArduPilot GUIDED behind the safety
    /// relay, once the pilot has armed.
    Offboard(OffboardArgs),
}

#[derive(Args)]
struct MavlinkArgs {
    /// Flight controller: udpout:HOST:PORT, udpin:HOST:PORT or serial:DEVICE:BAUD.
    #[arg(long)]
    mavlink: Option<MavAddress>,
    /// Most GPS_INPUT messages per second.
    #[arg(long, default_value_t = 5.0, requires = "mavlink")]
    mavlink_rate: f64,
    /// Never send a fix older than this (capture to send).
    #[arg(long, default_value_t = 1000, requires = "mavlink")]
    max_fix_age_ms: u64,
    /// GPS_INPUT gps_id (0 = GPS1).
    #[arg(long, default_value_t = 0, requires = "mavlink")]
    gps_id: u8,
    /// Also send NMEA GGA/RMC to udpout:HOST:PORT or serial:DEVICE:BAUD.
    #[arg(long, requires = "mavlink")]
    nmea: Option<MavAddress>,
}

/// `fly` watches --dji-folder, the folder the camera writes into.
#[derive(Args)]
struct LiveArgs {
    /// Send only photos whose EXIF capture time is at most this old (by this computer's
    /// clock); older ones, and photos without a capture time, become "not sent" rows.
    #[arg(long, default_value_t = 2.0)]
    max_photo_age_s: f64,
    /// Stop after this many seconds (default: until SIGINT/SIGTERM).
    #[arg(long)]
    duration_s: Option<f64>,
}

#[derive(Args)]
struct OffboardArgs {
    /// Flight controller: udpout:HOST:PORT, udpin:HOST:PORT or serial:DEVICE:BAUD.
    #[arg(long)]
    mavlink: MavAddress,
    /// The flight controller's firmware.
    #[arg(long, value_enum)]
    autopilot: Autopilot,
    /// Waypoints, one per line: north_m,east_m,up_m from the take-off point.
    #[arg(long)]
    mission: PathBuf,
    /// Safety relay limits.
    #[arg(long, value_enum, default_value_t)]
    profile: Profile,
    /// Fraction of the relay's step limit the setpoint moves per tick, in (0, 1].
    #[arg(long, default_value_t = 0.5)]
    speed_factor: f64,
    /// Setpoints per second (PX4 leaves offboard below 2).
    #[arg(long, default_value_t = 5.0)]
    setpoint_rate: f64,
    /// Take-off height above the arming point, metres.
    #[arg(long, default_value_t = 1.0)]
    takeoff_m: f64,
    /// What to command when a safety check fails.
    #[arg(long, value_enum, default_value_t)]
    on_failure: OnFailure,
    /// Hold and give up after this many seconds.
    #[arg(long, default_value_t = 600)]
    max_duration_s: u64,
}

#[derive(Args)]
struct FlightArgs {
    /// This drone's id (A-Z, a-z, 0-9, '_', '-').
    #[arg(long)]
    id: DroneId,
    /// WildNav `photo_metadata.csv`.
    #[arg(
        long,
        conflicts_with = "dji_folder",
        required_unless_present = "dji_folder"
    )]
    photos: Option<PathBuf>,
    /// Folder of the images (default: the folder of the metadata file).
    #[arg(long, requires = "photos")]
    images: Option<PathBuf>,
    /// Read the metadata's images even when their names are absolute, have `..` or lead out
    /// of the images folder (by default such a row stops the run).
    #[arg(long, requires = "photos")]
    allow_outside_paths: bool,
    /// Folder of DJI JPEGs: attitude and altitude from their XMP, truth from EXIF GPS
    /// (replay); the folder the camera writes into, watched for new photos (fly).
    #[arg(long)]
    dji_folder: Option<PathBuf>,
    /// Edge endpoint(s) to connect to, e.g. tcp/192.168.1.10:7447.
    #[arg(long, required = true)]
    connect: Vec<String>,
    /// Zenoh role of the agent: peer, client or router.
    #[arg(long, default_value_t)]
    mode: Mode,
    /// Folder with `ca.crt`, `<id>.crt` and `<id>.key`: mutual TLS to a secured site router
    /// (`tls/...` endpoints; see docs/SECURITY.md).
    #[arg(long)]
    pki: Option<PathBuf>,
    /// Capture rate in Hz; 0 sends each frame right after the previous answer.
    #[arg(long, default_value_t = 1.0)]
    rate: f64,
    /// Byte budget of one frame's JPEG.
    #[arg(long, default_value_t = DEFAULT_MAX_BYTES)]
    max_bytes: usize,
    /// Give up on a frame's answer after this long.
    #[arg(long, default_value_t = 2000)]
    timeout_ms: u64,
    /// Frames waiting to be sent at most; the oldest is dropped for a newer one.
    #[arg(long, default_value_t = 1)]
    queue: usize,
    /// Results CSV to write, one row per frame, each flushed as the frame ends.
    #[arg(long)]
    out: PathBuf,
}

/// Where the fixes of a flight go besides the results CSV.
enum Output<'a> {
    /// Nowhere.
    Csv,
    /// A replay's fixes to a flight controller.
    Replay(&'a Forwarder),
    /// Live: photos from a watched folder, attitude from the flight controller, fixes back
    /// to it.
    Live(&'a FcLink, &'a Forwarder, &'a LiveArgs),
}

fn run(args: &FlightArgs, output: Output<'_>, stop: &Stop) -> Result<(), AgentError> {
    let live = match (&output, &args.dji_folder) {
        (Output::Live(_, _, live), Some(folder)) => Some(LiveConfig {
            folder: folder.clone(),
            max_photo_age: seconds(live.max_photo_age_s, "--max-photo-age-s")?,
            duration: live
                .duration_s
                .map(|s| seconds(s, "--duration-s"))
                .transpose()?,
        }),
        (Output::Live(..), None) => {
            return Err(AgentError::Invalid(
                "fly watches the camera's folder: give --dji-folder (replay plays datasets)".into(),
            ))
        }
        _ => None,
    };
    let photos = match (&live, &args.photos, &args.dji_folder) {
        (Some(_), _, _) => None,
        (None, Some(csv), _) => {
            let paths = if args.allow_outside_paths {
                PathPolicy::Anywhere
            } else {
                PathPolicy::Confined
            };
            Some(source::open_wildnav(csv, args.images.as_deref(), paths)?)
        }
        (None, None, Some(dir)) => Some(source::open_dji_folder(dir)?),
        (None, None, None) => {
            return Err(AgentError::Invalid("give --photos or --dji-folder".into()))
        }
    };
    let link = ZenohOptions {
        mode: args.mode,
        connect: args.connect.clone(),
        tls: args
            .pki
            .as_deref()
            .map(|dir| TlsFiles::in_pki_dir(dir, args.id.as_str())),
        ..ZenohOptions::default()
    };
    let config = ReplayConfig {
        timeout: Duration::from_millis(args.timeout_ms),
        pacing: if args.rate == 0.0 {
            Pacing::Lockstep
        } else {
            Pacing::Rate(args.rate)
        },
        max_bytes: args.max_bytes,
        queue_len: args.queue,
        stop: stop.clone(),
        ..ReplayConfig::new(args.id.clone(), link)
    };
    match (&live, &photos) {
        (Some(live), _) => println!(
            "drone {}: watching {} to {}",
            args.id,
            live.folder.display(),
            args.connect.join(", ")
        ),
        (None, photos) => println!(
            "drone {}: {} frames to {}",
            args.id,
            photos.as_ref().map_or(0, ExactSizeIterator::len),
            args.connect.join(", ")
        ),
    }
    // Each row goes to the file as its frame ends; the first write error ends the run.
    let mut csv = rows::CsvWriter::create(&args.out)?;
    let mut write_error = None;
    let mut record = |row: &rows::FrameRow| {
        println!("{}", row.describe());
        if write_error.is_none() {
            if let Err(e) = csv.write(row) {
                eprintln!("error: {e}; stopping");
                stop.stop();
                write_error = Some(e);
            }
        }
    };
    let (rows, forward) = match (output, &live, photos) {
        (Output::Live(fc, forward, _), Some(live), _) => (
            live::fly(live, &config, fc, forward, record)?,
            Some(forward),
        ),
        (Output::Replay(forward), _, Some(photos)) => {
            let rows = replay::replay(photos, &config, |row| {
                live::forward_fix(forward, row);
                record(row);
            })?;
            (rows, Some(forward))
        }
        (_, _, photos) => (
            replay::replay(photos.into_iter().flatten(), &config, record)?,
            None,
        ),
    };
    if let Some(e) = write_error {
        return Err(e);
    }
    if let Some(forward) = forward {
        println!("GPS_INPUT: {:?}", forward.stats());
    }
    if stop.is_stopped() {
        println!("stopped by a signal after {} frames", rows.len());
    }
    println!("wrote {}", args.out.display());
    println!("{}", rows::summary(&rows));
    Ok(())
}

/// A duration of `s` seconds for the option `name`.
fn seconds(s: f64, name: &str) -> Result<Duration, AgentError> {
    Duration::try_from_secs_f64(s)
        .ok()
        .filter(|d| !d.is_zero())
        .ok_or_else(|| AgentError::Invalid(format!("{name} must be > 0 seconds, got {s}")))
}

/// Opens the flight controller link and the forwarder for `args`.
fn forwarder(
    address: &MavAddress,
    args: &MavlinkArgs,
) -> Result<(Arc<FcLink>, Forwarder), Box<dyn Error>> {
    let fc = Arc::new(FcLink::open(address)?);
    let config = ForwardConfig {
        gate: GateConfig::new(
            args.mavlink_rate,
            Duration::from_millis(args.max_fix_age_ms),
        )?,
        gps: GpsInputConfig {
            gps_id: args.gps_id,
            ..GpsInputConfig::default()
        },
        nmea: args.nmea.clone(),
    };
    let forward = Forwarder::new(fc.clone(), &config)?;
    Ok((fc, forward))
}

fn fly_offboard(args: &OffboardArgs, stop: &Stop) -> Result<(), Box<dyn Error>> {
    let waypoints = mission::load(&args.mission)?;
    let config = OffboardConfig {
        speed_factor: args.speed_factor,
        setpoint_rate_hz: args.setpoint_rate,
        takeoff_height: Metres(args.takeoff_m),
        on_failure: args.on_failure,
        max_duration: Duration::from_secs(args.max_duration_s),
        ..OffboardConfig::new(args.autopilot, args.profile)
    };
    config.nav_config()?;
    let fc = FcLink::open(&args.mavlink)?;
    println!(
        "offboard: {} waypoints, {} on {}; waiting for the pilot to arm",
        waypoints.len(),
        args.autopilot,
        args.mavlink
    );
    let end = offboard::run(&fc, waypoints, &config, |tick| stop.sleep_until(tick))?;
    println!("offboard: {end:?}");
    Ok(())
}

fn dispatch(command: Command) -> Result<(), Box<dyn Error>> {
    // Installed first, so a signal during the start-up ends the run cleanly too.
    let stop = Stop::on_signals()?;
    match command {
        Command::Replay { flight, mavlink } => match &mavlink.mavlink {
            Some(address) => {
                let (_fc, forward) = forwarder(address, &mavlink)?;
                Ok(run(&flight, Output::Replay(&forward), &stop)?)
            }
            None => Ok(run(&flight, Output::Csv, &stop)?),
        },
        Command::Fly {
            flight,
            mavlink,
            live,
        } => {
            let address = mavlink.mavlink.as_ref().ok_or("fly needs --mavlink")?;
            let (fc, forward) = forwarder(address, &mavlink)?;
            fc.wait_for_heartbeat(Duration::from_secs(10))?;
            Ok(run(&flight, Output::Live(&fc, &forward, &live), &stop)?)
        }
        Command::Offboard(args) => fly_offboard(&args, &stop),
    }
}

fn main() -> ExitCode {
    wildfix_net::init_logging();
    match dispatch(Cli::parse().command) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
