//! What `replay` and `fly` share: the flight's options (the drone, its photos, the edge, the
//! uplink, the results CSV) and the flight run around the sending, in which every frame's
//! row is printed and written to the results CSV as the frame ends, and the flight summed up.

use std::fmt::Display;
use std::path::PathBuf;
use std::time::Duration;

use clap::Args;

use wildfix_agent::prepare::DEFAULT_MAX_BYTES;
use wildfix_agent::replay::{Pacing, ReplayConfig};
use wildfix_agent::rows::{self, FrameRow};
use wildfix_agent::source::{self, Photos};
use wildfix_agent::stop::Stop;
use wildfix_agent::AgentError;
use wildfix_autopilot::forward::Forwarder;
use wildfix_dataset::{write_track_file, PathPolicy, Summary};
use wildfix_net::{Mode, TlsFiles, ZenohOptions};
use wildfix_protocol::DroneId;

/// The flight's options.
#[derive(Args)]
pub struct FlightArgs {
    /// This drone's id (A-Z, a-z, 0-9, '_', '-').
    #[arg(long)]
    id: DroneId,
    /// WildNav `photo_metadata.csv` (replay).
    #[arg(long, conflicts_with = "dji_folder")]
    photos: Option<PathBuf>,
    /// Folder of the images (default: the folder of the metadata file).
    #[arg(long, requires = "photos")]
    images: Option<PathBuf>,
    /// Read the metadata's images even when their names are absolute, have `..` or lead out
    /// of the images folder (by default such a row stops the run).
    #[arg(long, requires = "photos")]
    allow_outside_paths: bool,
    /// Folder of DJI JPEGs: attitude and altitude from their XMP, truth from EXIF GPS
    /// (replay); the folder the camera writes into, watched for new photos (fly: the same as
    /// `--camera folder:DIR`).
    #[arg(long)]
    pub dji_folder: Option<PathBuf>,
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
    /// Give up on a frame's answer after this long. Sent with the frame: the edge stops
    /// working on it then, less 200 ms for the way there and back (so below ~300 ms the
    /// engine has no time left for it).
    #[arg(long, default_value_t = 2000)]
    timeout_ms: u64,
    /// Frames waiting to be sent at most; the oldest is dropped for a newer one.
    #[arg(long, default_value_t = 1)]
    queue: usize,
    /// Results CSV to write, one row per frame, each flushed as the frame ends.
    #[arg(long)]
    out: PathBuf,
    /// Also write the fixes as a track when the flight ends: GeoJSON (`.geojson`), KML
    /// (`.kml`) or GPX (`.gpx`), by the file's extension; repeat for several.
    #[arg(long)]
    track_out: Vec<PathBuf>,
}

impl FlightArgs {
    /// The recorded flight of `--photos` or `--dji-folder`, for `replay`.
    pub fn recorded(&self) -> Result<Photos, AgentError> {
        match (&self.photos, &self.dji_folder) {
            (Some(csv), _) => {
                let paths = if self.allow_outside_paths {
                    PathPolicy::Anywhere
                } else {
                    PathPolicy::Confined
                };
                source::open_wildnav(csv, self.images.as_deref(), paths)
            }
            (None, Some(dir)) => source::open_dji_folder(dir),
            (None, None) => Err(AgentError::Invalid("give --photos or --dji-folder".into())),
        }
    }

    /// The agent's settings for this flight, which ends early when `stop` is set.
    fn config(&self, stop: &Stop) -> ReplayConfig {
        let link = ZenohOptions {
            mode: self.mode,
            connect: self.connect.clone(),
            tls: self
                .pki
                .as_deref()
                .map(|dir| TlsFiles::in_pki_dir(dir, self.id.as_str())),
            ..ZenohOptions::default()
        };
        ReplayConfig {
            timeout: Duration::from_millis(self.timeout_ms),
            pacing: if self.rate == 0.0 {
                Pacing::Lockstep
            } else {
                Pacing::Rate(self.rate)
            },
            max_bytes: self.max_bytes,
            queue_len: self.queue,
            stop: stop.clone(),
            ..ReplayConfig::new(self.id.clone(), link)
        }
    }

    /// Flies: announces `drone ID: {what} to EDGES` and sends the frames with `send`, which is
    /// given the agent's settings and the callback for each row as it ends, and returns all
    /// the rows. Each row is printed and written to `--out` as it ends (the first write error
    /// stops the flight and is returned); then come the forwarder's counts, if the fixes went
    /// to one, and the summary.
    pub fn fly(
        &self,
        stop: &Stop,
        what: impl Display,
        forward: Option<&Forwarder>,
        send: impl FnOnce(&ReplayConfig, &mut dyn FnMut(&FrameRow)) -> Result<Vec<FrameRow>, AgentError>,
    ) -> Result<(), AgentError> {
        let config = self.config(stop);
        println!("drone {}: {what} to {}", self.id, self.connect.join(", "));
        let mut csv = rows::CsvWriter::create(&self.out)?;
        let mut write_error = None;
        let mut record = |row: &FrameRow| {
            println!("{}", row.describe());
            if write_error.is_none() {
                if let Err(e) = csv.write(row) {
                    eprintln!("error: {e}; stopping");
                    stop.stop();
                    write_error = Some(e);
                }
            }
        };
        let rows = send(&config, &mut record)?;
        if let Some(e) = write_error {
            return Err(e);
        }
        if let Some(forward) = forward {
            println!("GPS_INPUT: {:?}", forward.stats());
        }
        if stop.is_stopped() {
            println!("stopped by a signal after {} frames", rows.len());
        }
        println!("wrote {}", self.out.display());
        let results = rows::result_rows(&rows);
        for path in &self.track_out {
            write_track_file(path, self.id.as_str(), &results)?;
            println!("wrote {}", path.display());
        }
        println!("{}", Summary::from_rows(&results));
        Ok(())
    }
}
