//! `drone-agent`: replays a flight to a wildfix edge server over Zenoh.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::{Args, Parser, Subcommand};

use wildfix_agent::net::{Mode, ZenohOptions};
use wildfix_agent::prepare::DEFAULT_MAX_BYTES;
use wildfix_agent::replay::{self, Pacing, ReplayConfig};
use wildfix_agent::rows;
use wildfix_agent::{source, AgentError};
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
    /// Replay a recorded flight (WildNav dataset or DJI photo folder) as live frames.
    Replay(ReplayArgs),
}

#[derive(Args)]
struct ReplayArgs {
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
    /// Folder of DJI JPEGs: attitude and altitude from their XMP, truth from EXIF GPS.
    #[arg(long)]
    dji_folder: Option<PathBuf>,
    /// Edge endpoint(s) to connect to, e.g. tcp/192.168.1.10:7447.
    #[arg(long, required = true)]
    connect: Vec<String>,
    /// Zenoh role of the agent.
    #[arg(long, value_enum, default_value_t)]
    mode: Mode,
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
    /// Results CSV to write (one row per frame).
    #[arg(long)]
    out: PathBuf,
}

fn run(args: ReplayArgs) -> Result<(), AgentError> {
    let captures = match (&args.photos, &args.dji_folder) {
        (Some(csv), _) => source::load_wildnav(csv, args.images.as_deref())?,
        (None, Some(dir)) => source::load_dji_folder(dir)?,
        (None, None) => return Err(AgentError::Invalid("give --photos or --dji-folder".into())),
    };
    let link = ZenohOptions {
        mode: args.mode,
        connect: args.connect.clone(),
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
        ..ReplayConfig::new(args.id.clone(), link)
    };
    println!(
        "drone {}: {} frames to {}",
        args.id,
        captures.len(),
        args.connect.join(", ")
    );
    let rows = replay::replay(&captures, &config, |row| println!("{}", row.describe()))?;
    rows::write_csv(&args.out, &rows)?;
    println!("wrote {}", args.out.display());
    println!("{}", rows::summary(&rows));
    Ok(())
}

fn main() -> ExitCode {
    wildfix_agent::net::init_logging();
    let Cli {
        command: Command::Replay(args),
    } = Cli::parse();
    match run(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
