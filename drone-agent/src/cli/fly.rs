//! `fly`: live flight. Frames come from the camera (`--camera`: an RTSP stream, a V4L2
//! device, a folder it writes into), attitude and height from the flight controller's
//! telemetry at each frame's capture time, and every fix goes back to it. The options may
//! come from a file (`--config drone.json5`, see [`super::config`]).

use std::error::Error;
use std::path::PathBuf;
use std::time::Duration;

use clap::Args;

use wildfix_agent::camera::{self, CameraOptions, CameraSpec};
use wildfix_agent::live::{self, LiveConfig};
use wildfix_agent::stop::Stop;
use wildfix_agent::AgentError;

use super::flight::FlightArgs;
use super::mavlink::MavlinkArgs;

/// `fly`.
#[derive(Args)]
pub struct FlyArgs {
    /// The flight's options from a JSON5 file: an object keyed by these options' long names
    /// (`camera`, `connect`, `mavlink`, ...); options given here override it.
    #[arg(long)]
    config: Option<PathBuf>,
    #[command(flatten)]
    flight: FlightArgs,
    #[command(flatten)]
    mavlink: MavlinkArgs,
    /// The camera: `rtsp://HOST[:PORT]/PATH` (H.264), `v4l2:/dev/videoN` (MJPEG or YUYV;
    /// needs the cargo feature `v4l2`), or the folder it writes JPEGs into (`folder:DIR`, the
    /// same as `--dji-folder DIR`).
    #[arg(long, conflicts_with = "dji_folder")]
    camera: Option<CameraSpec>,
    /// The lens's horizontal field of view in degrees, for stream frames (default: the
    /// engine measures it from the match).
    #[arg(long)]
    hfov_deg: Option<f64>,
    /// Send only frames taken at most this long ago (by this computer's clock); older ones,
    /// and photos without a capture time, become "not sent" rows.
    #[arg(long, default_value_t = 2.0)]
    max_photo_age_s: f64,
    /// Localize on this computer against this map (a `build-map` cache of the flight's area)
    /// while no edge answers, from the track of the edge's fixes.
    #[cfg(feature = "onboard")]
    #[arg(long)]
    onboard_map: Option<PathBuf>,
    /// Time budget of a frame localized onboard, milliseconds.
    #[cfg(feature = "onboard")]
    #[arg(long, default_value_t = 1500, requires = "onboard_map")]
    onboard_budget_ms: u64,
    /// Stop after this many seconds (default: until SIGINT/SIGTERM).
    #[arg(long, visible_alias = "duration")]
    duration_s: Option<f64>,
}

impl FlyArgs {
    /// Opens the camera (a bad one is reported before anything waits on the autopilot),
    /// waits for the flight controller, then flies until `stop` or `--duration-s`.
    pub fn run(self, stop: &Stop) -> Result<(), Box<dyn Error>> {
        let live = self.live()?;
        let spec = self.camera()?;
        let options = CameraOptions {
            hfov_deg: self.hfov_deg,
        };
        let mut camera = camera::open(&spec, &options)?;
        #[cfg(feature = "onboard")]
        let mut onboard = self
            .onboard_map
            .as_deref()
            .map(|map| live::Onboard::open(map, Duration::from_millis(self.onboard_budget_ms)))
            .transpose()?;
        #[cfg(not(feature = "onboard"))]
        let mut onboard: Option<live::Onboard> = None;
        let fc = self.mavlink.open()?.ok_or("fly needs --mavlink")?;
        fc.link.wait_for_heartbeat(Duration::from_secs(10))?;
        self.flight.fly(
            stop,
            format!("camera {spec}"),
            Some(&fc.forward),
            |config, record| {
                live::fly(
                    camera.as_mut(),
                    onboard.as_mut(),
                    &live,
                    config,
                    &fc.link,
                    &fc.forward,
                    record,
                )
            },
        )?;
        Ok(())
    }

    fn camera(&self) -> Result<CameraSpec, AgentError> {
        match (&self.camera, &self.flight.dji_folder) {
            (Some(spec), _) => Ok(spec.clone()),
            (None, Some(dir)) => Ok(CameraSpec::Folder(dir.clone())),
            (None, None) => Err(AgentError::Invalid(
                "fly needs a camera: give --camera (or --dji-folder; replay plays datasets)".into(),
            )),
        }
    }

    /// The photo age and duration limits.
    fn live(&self) -> Result<LiveConfig, AgentError> {
        Ok(LiveConfig {
            max_photo_age: seconds(self.max_photo_age_s, "--max-photo-age-s")?,
            duration: self
                .duration_s
                .map(|s| seconds(s, "--duration-s"))
                .transpose()?,
        })
    }
}

/// A duration of `s` seconds for the option `name`.
fn seconds(s: f64, name: &str) -> Result<Duration, AgentError> {
    Duration::try_from_secs_f64(s)
        .ok()
        .filter(|d| !d.is_zero())
        .ok_or_else(|| AgentError::Invalid(format!("{name} must be > 0 seconds, got {s}")))
}
