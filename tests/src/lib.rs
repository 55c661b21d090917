//! Shared fixtures of the end-to-end tests (in `tests/`) and the transport benchmark: the
//! bundled sample map, simulated flights, engines and loopback edge/agent configurations.

#![warn(missing_docs)]

pub mod load;
pub mod peers;

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use wildfix_agent::replay::{Pacing, ReplayConfig};
use wildfix_agent::source::{self, Capture};
use wildfix_dataset::PathPolicy;
use wildfix_edge::config::ServiceConfig;
use wildfix_engine::engine::{self, EngineConfig};
use wildfix_engine::localizer::Localizer;
use wildfix_engine::map::Map;
use wildfix_engine::EngineError;
use wildfix_net::ZenohOptions;
use wildfix_protocol::{
    Altitude, AltitudeSource, Attitude, Degrees, DroneId, Frame, Metres, WorkerId,
};
use wildfix_sim::{simulate, SimConfig, SimPhoto, METADATA_FILE};
use zenoh::{Session, Wait};

/// One test of a test binary at a time: they time message rates and timeouts on a small
/// machine. A failed test does not block the next (parking_lot locks do not poison).
pub fn serial() -> parking_lot::MutexGuard<'static, ()> {
    static LOCK: parking_lot::Mutex<()> = parking_lot::Mutex::new(());
    LOCK.lock()
}

/// The repository root.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The workspace's executable `bin`, built now with `features` (`package/feature`). A test
/// can name only its own package's binaries. Built for the whole workspace, so that features
/// unify as in `cargo test --workspace` and the dependencies built for the tests serve: a
/// no-op when fresh, a link otherwise.
pub fn workspace_binary(bin: &str, features: &[&str]) -> PathBuf {
    let mut cargo = std::process::Command::new(env!("CARGO"));
    // Not the variables cargo set for this test: build scripts that rerun when one changes
    // (ring's) would be rebuilt, and again by the next plain `cargo build`.
    const SET_FOR_THE_TEST: [&str; 6] = [
        "CARGO_PKG_",
        "CARGO_MANIFEST_",
        "CARGO_CRATE_",
        "CARGO_BIN_",
        "CARGO_PRIMARY_",
        "CARGO_TARGET_TMPDIR",
    ];
    for (name, _) in std::env::vars_os() {
        if SET_FOR_THE_TEST
            .iter()
            .any(|p| name.to_string_lossy().starts_with(p))
        {
            cargo.env_remove(name);
        }
    }
    let out = cargo
        .current_dir(repo_root())
        .args([
            "build",
            "--workspace",
            "--message-format=json-render-diagnostics",
        ])
        .args(["--bin", bin, "--features", &features.join(",")])
        .stderr(std::process::Stdio::inherit())
        .output()
        .expect("run cargo");
    assert!(out.status.success(), "cargo build --bin {bin} failed");
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|m| m["reason"] == "compiler-artifact" && m["target"]["name"] == bin)
        .find_map(|m| m["executable"].as_str().map(PathBuf::from))
        .unwrap_or_else(|| panic!("cargo built no executable {bin}"))
}

/// The bundled sample map (`data/sample/map/map.csv`).
pub fn sample_map() -> PathBuf {
    repo_root().join("data/sample/map/map.csv")
}

/// Builds the default engine on the sample map, after loading ONNX Runtime (an error, not a
/// skip, when it is missing: `scripts/setup-onnxruntime.sh` installs it).
pub fn sample_localizer() -> Result<Localizer, EngineError> {
    wildfix_engine::onnx::init_runtime()?;
    engine::build(&EngineConfig::new(sample_map()), |_, _| {})
}

/// A simulated, tracked flight of `count` frames over the sample map rendered into `dir`,
/// with the simulator's truth and the agent's captures of it.
pub fn sample_flight(
    dir: &Path,
    count: usize,
    seed: u64,
) -> Result<(Vec<SimPhoto>, Vec<Capture>), Box<dyn std::error::Error>> {
    simulated_flight(
        dir,
        &SimConfig {
            count,
            seed,
            track: true,
            ..SimConfig::default()
        },
    )
}

/// The flight `config` renders over the sample map into `dir`, with the simulator's truth
/// and the agent's captures of it.
pub fn simulated_flight(
    dir: &Path,
    config: &SimConfig,
) -> Result<(Vec<SimPhoto>, Vec<Capture>), Box<dyn std::error::Error>> {
    let map = Map::from_csv(&sample_map())?;
    let sims = simulate(&map, config, dir, |_| {})?;
    // Held in memory: tests reshape the photos and replay them more than once.
    let captures = source::open_wildnav(&dir.join(METADATA_FILE), None, PathPolicy::Confined)?
        .collect::<Result<_, _>>()?;
    Ok((sims, captures))
}

/// An edge listening on `endpoint` only, without multicast scouting.
pub fn edge_config(endpoint: &str, worker: &str) -> ServiceConfig {
    ServiceConfig {
        zenoh: ZenohOptions {
            listen: vec![endpoint.to_owned()],
            ..ZenohOptions::default()
        },
        worker_id: WorkerId::new(worker).unwrap_or_else(|e| panic!("test worker id {worker}: {e}")),
        // A frame's search ends when it would be stale. Tests run debug builds on a shared
        // 2-core machine, where a search can take seconds: their frames stay fresh for
        // TEST_STALE_AFTER_MS (the product's default is 1.5 s) and they wait as long.
        stale_after_ms: TEST_STALE_AFTER_MS,
        ..ServiceConfig::default()
    }
}

/// How long a test edge's frames stay fresh, milliseconds (see [`edge_config`]).
pub const TEST_STALE_AFTER_MS: u64 = 10_000;

/// A session connecting to `endpoint` only.
pub fn client_options(endpoint: &str) -> ZenohOptions {
    ZenohOptions {
        connect: vec![endpoint.to_owned()],
        ..ZenohOptions::default()
    }
}

/// A drone replaying to `endpoint` with the given pacing and per-frame timeout.
pub fn agent_config(
    drone: &str,
    endpoint: &str,
    pacing: Pacing,
    timeout: Duration,
) -> ReplayConfig {
    let id = DroneId::new(drone).unwrap_or_else(|e| panic!("test drone id {drone}: {e}"));
    ReplayConfig {
        pacing,
        timeout,
        ..ReplayConfig::new(id, client_options(endpoint))
    }
}

/// Waits until at least `want` liveliness tokens answer on `key` (e.g. edge workers on
/// [`wildfix_protocol::keys::ALL_EDGES`]), polling for at most `patience`; whether they did. Every reply is read:
/// dropping the channel early makes Zenoh log an error for each further token.
pub fn wait_tokens(session: &Session, key: &str, want: usize, patience: Duration) -> bool {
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

/// `jpeg` with an EXIF block as a camera writes it: taken at `unix_us` (UTC, to the
/// microsecond: `DateTimeOriginal`, `SubSecTimeOriginal`, `OffsetTimeOriginal`) with a lens
/// of about `hfov_deg` (`FocalLengthIn35mmFilm`).
pub fn with_exif(jpeg: &[u8], unix_us: i64, hfov_deg: f64) -> Vec<u8> {
    use chrono::{Datelike, Timelike};
    use exif::{Field, In, Tag, Value};
    let t = chrono::DateTime::from_timestamp_micros(unix_us)
        .expect("time in range")
        .naive_utc();
    let ascii = |tag, text: String| Field {
        tag,
        ifd_num: In::PRIMARY,
        value: Value::Ascii(vec![text.into_bytes()]),
    };
    let fields = [
        ascii(
            Tag::DateTimeOriginal,
            format!(
                "{:04}:{:02}:{:02} {:02}:{:02}:{:02}",
                t.year(),
                t.month(),
                t.day(),
                t.hour(),
                t.minute(),
                t.second()
            ),
        ),
        ascii(
            Tag::SubSecTimeOriginal,
            format!("{:06}", t.nanosecond() / 1000),
        ),
        ascii(Tag::OffsetTimeOriginal, "+00:00".into()),
        Field {
            tag: Tag::FocalLengthIn35mmFilm,
            ifd_num: In::PRIMARY,
            // A 35 mm frame is 36 mm wide.
            value: Value::Short(vec![
                (18.0 / (hfov_deg / 2.0).to_radians().tan()).round() as u16
            ]),
        },
    ];
    let mut writer = exif::experimental::Writer::new();
    for field in &fields {
        writer.push_field(field);
    }
    let mut tiff = std::io::Cursor::new(Vec::new());
    writer.write(&mut tiff, false).expect("encode EXIF");
    let tiff = tiff.into_inner();
    assert!(jpeg.starts_with(&[0xFF, 0xD8]), "not a JPEG");
    // An APP1 segment right after the start-of-image marker.
    let length = u16::try_from(2 + 6 + tiff.len()).expect("EXIF fits one segment");
    let mut out = vec![0xFF, 0xD8, 0xFF, 0xE1];
    out.extend_from_slice(&length.to_be_bytes());
    out.extend_from_slice(b"Exif\0\0");
    out.extend_from_slice(&tiff);
    out.extend_from_slice(&jpeg[2..]);
    out
}

/// A frame of `drone` looking straight down from 100 m with a north heading, no prior and no
/// field of view, carrying `jpeg` of `width` x `height` (the tests' hand-made frames).
pub fn nadir_frame(drone: &str, seq: u64, (width, height): (u32, u32), jpeg: Vec<u8>) -> Frame {
    Frame {
        drone_id: DroneId::new(drone).expect("id"),
        seq,
        capture_time_us: 0,
        age_at_send_us: 0,
        timeout_ms: 2000,
        width,
        height,
        hfov: None,
        attitude: Attitude {
            roll: Degrees(0.0),
            pitch: Degrees(-90.0),
            yaw: Some(Degrees(0.0)),
            yaw_sigma: Degrees(10.0),
        },
        altitude: Altitude {
            agl: Metres(100.0),
            source: AltitudeSource::Unknown,
        },
        prior: None,
        jpeg,
    }
}
