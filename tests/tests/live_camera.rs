//! The drone agent flying a live RTSP camera: GStreamer's RTSP server
//! (`tests/camera/rtsp_server.py`, the system Python with `python3-gi`) streams an H.264
//! video (ffmpeg, x264) of a simulated flight over the sample map, the fake autopilot of the
//! MAVLink tests flies that flight's attitude and height in step with the video (and a known
//! lag behind it), and a real edge localizes what the agent sends. Needs
//! `scripts/setup-system-tests.sh` (GStreamer, ffmpeg) and `scripts/setup-python-tests.sh`
//! (pymavlink).

use std::ffi::{OsStr, OsString};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant};

use chrono::NaiveDateTime;
use parking_lot::Mutex;
use serde_json::json;
use tempfile::TempDir;
use wildfix_agent::camera::rtsp::{RtspCamera, CONNECT_TIMEOUT};
use wildfix_agent::camera::{Camera, CameraOptions, CameraSpec};
use wildfix_agent::live::{self, LiveConfig};
use wildfix_agent::replay::Pacing;
use wildfix_agent::rows::{FrameOutcome, FrameRow, Side};
use wildfix_autopilot::connection::FcLink;
use wildfix_autopilot::forward::{ForwardConfig, Forwarder};
use wildfix_autopilot::gate::GateConfig;
use wildfix_autopilot::gps_input::GpsInputConfig;
use wildfix_dataset::{PhotoMeta, HEADER};
use wildfix_edge::service::EdgeServer;
use wildfix_engine::localizer::Localizer;
use wildfix_geo::{LatLon, UnixMicros};
use wildfix_net::free_loopback_endpoint;
use wildfix_sim::SimConfig;

use tests::peers::{free_tcp_port, start_rtsp_camera, FakeAutopilot, Process};
use tests::{
    agent_config, edge_config, sample_localizer, sample_map, serial, simulated_flight,
    workspace_binary, TEST_STALE_AFTER_MS,
};

/// Simulated photos in the video, each shown for [`HOLD_S`].
const FRAMES: usize = 16;
const HOLD_S: f64 = 1.0;
const FPS: u32 = 10;
/// The autopilot reports each photo's attitude this long after the video shows it.
const LAG_S: f64 = 0.4;
/// Captures closer than this to a change of the reported attitude are not checked: the
/// telemetry is interpolated across the change, and a capture time is only that exact.
const STEP_MARGIN_S: f64 = 0.2;

fn url(port: u16) -> url::Url {
    match format!("rtsp://127.0.0.1:{port}/cam").parse() {
        Ok(CameraSpec::Rtsp(url)) => url,
        other => panic!("not an RTSP camera: {other:?}"),
    }
}

/// The flight as an H.264 video (`video.mp4`: baseline profile, a key frame a second) and the
/// vehicle attitude and height the autopilot reports for it (`schedule.json`).
fn render(dir: &Path) -> (PathBuf, PathBuf, Vec<PhotoMeta>) {
    let config = SimConfig {
        count: FRAMES,
        seed: 14,
        track: true,
        // Every photo over the map (the test counts fixes of every frame sent), and small
        // reporting errors: a capture between two photos may get its neighbour's telemetry.
        out_of_map_fraction: 0.0,
        altitude_error_frac: 0.03,
        altitude_jitter_m: 2.0,
        // A degree of tilt moves the point below the drone 2 m at 120 m: the photos' fixes
        // must be told apart (they are 20 m apart).
        pitch_jitter_deg: 0.5,
        roll_jitter_deg: 0.5,
        ..SimConfig::default()
    };
    let (_, captures) = simulated_flight(dir, &config).expect("render the flight");
    let frames = dir.join("frames");
    std::fs::create_dir(&frames).expect("frames folder");
    for (i, c) in captures.iter().enumerate() {
        std::fs::write(frames.join(format!("{i:03}.jpg")), &c.jpeg).expect("frame");
    }
    let video = dir.join("video.mp4");
    let status = Command::new("ffmpeg")
        .args(["-hide_banner", "-loglevel", "error", "-y"])
        .args(["-framerate", &format!("1/{HOLD_S}")])
        .arg("-i")
        .arg(frames.join("%03d.jpg"))
        .args([
            "-r",
            &FPS.to_string(),
            "-c:v",
            "libx264",
            "-profile:v",
            "baseline",
        ])
        .args(["-g", &FPS.to_string(), "-pix_fmt", "yuv420p"])
        .arg(&video)
        .status()
        .expect("run ffmpeg (scripts/setup-system-tests.sh installs it)");
    assert!(status.success(), "ffmpeg failed");
    // A body-fixed nadir camera: camera pitch = -90 + vehicle pitch, roll = -vehicle roll.
    let schedule: Vec<_> = captures
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let m = &c.meta;
            json!({
                "t": i as f64 * HOLD_S,
                "roll": -m.gimbal_roll.expect("roll"),
                "pitch": m.gimbal_pitch.expect("pitch") + 90.0,
                "yaw": m.gimbal_yaw.expect("yaw"),
                "rel_alt": m.altitude.expect("altitude"),
            })
        })
        .collect();
    let schedule_file = dir.join("schedule.json");
    std::fs::write(&schedule_file, json!(schedule).to_string()).expect("schedule");
    (
        video,
        schedule_file,
        captures.into_iter().map(|c| c.meta).collect(),
    )
}

/// The Unix times of video time 0 of each stream played so far, oldest first.
fn stream_starts(file: &Path) -> Vec<f64> {
    std::fs::read_to_string(file)
        .unwrap_or_default()
        .lines()
        .map(|l| l.trim().parse().expect("a start time"))
        .collect()
}

/// Waits until more than `played` streams have started.
fn wait_for_stream(file: &Path, played: usize, patience: Duration) {
    let deadline = Instant::now() + patience;
    while stream_starts(file).len() <= played {
        assert!(Instant::now() < deadline, "the stream did not start");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The photo the video showed `lag_s` before the capture time `captured_us`, unless that was
/// within [`STEP_MARGIN_S`] of a change of photo or after the video's end.
fn photo_at(captured_us: u64, starts: &[f64], lag_s: f64) -> Option<usize> {
    let captured = captured_us as f64 / 1e6;
    let start = starts
        .iter()
        .copied()
        .filter(|&s| s <= captured)
        .fold(f64::NAN, f64::max);
    let t = captured - start - lag_s;
    let from_step = t - (t / HOLD_S).round() * HOLD_S;
    let k = (t / HOLD_S).floor();
    (t > STEP_MARGIN_S && from_step.abs() >= STEP_MARGIN_S && k < FRAMES as f64)
        .then_some(k as usize)
}

fn sent(row: &FrameRow) -> bool {
    !matches!(row.outcome, FrameOutcome::NotSent(_))
}

/// The fixes of `rows` as [`Rig::placed`] checks them.
fn fixes_of<'a>(rows: &'a [&FrameRow]) -> impl Iterator<Item = (&'a str, u64, LatLon)> {
    rows.iter()
        .filter_map(|r| Some((r.filename.as_str(), r.captured_at_us?, r.position()?.point)))
}

/// A row of the agent's results CSV (`--out`), as the binary wrote it.
struct CsvRow {
    filename: String,
    /// The capture time its name gives.
    captured_us: u64,
    fix: Option<LatLon>,
    side: String,
}

/// The complete rows of the results CSV at `path` so far (none before it exists).
fn csv_rows(path: &Path) -> Vec<CsvRow> {
    let text = std::fs::read_to_string(path).unwrap_or_default();
    // A row being written may be cut short: only whole lines.
    let whole = &text[..text.rfind('\n').map_or(0, |i| i + 1)];
    if whole.is_empty() {
        return Vec::new();
    }
    let mut reader = csv::Reader::from_reader(whole.as_bytes());
    assert_eq!(reader.headers().expect("header"), HEADER.as_slice());
    reader
        .records()
        .map(|r| {
            let r = r.expect("a complete row");
            let filename = r[0].to_owned();
            let time = filename
                .strip_suffix(".jpg")
                .and_then(|t| NaiveDateTime::parse_from_str(t, "%Y-%m-%dT%H-%M-%S%.fZ").ok())
                .unwrap_or_else(|| panic!("{filename}: not named by its capture time"));
            let fix = (&r[1] == "true").then(|| {
                let (lat, lon) = (r[2].parse().expect("lat"), r[3].parse().expect("lon"));
                LatLon::new(lat, lon).expect("a position")
            });
            CsvRow {
                captured_us: u64::try_from(time.and_utc().timestamp_micros()).expect("after 1970"),
                fix,
                side: r[13].to_owned(),
                filename,
            }
        })
        .collect()
}

impl CsvRow {
    /// Its name, capture time and fix, when it has one (what [`Rig::placed`] checks).
    fn fixed_at(&self) -> Option<(&str, u64, LatLon)> {
        Some((self.filename.as_str(), self.captured_us, self.fix?))
    }
}

/// A flight on its way: the camera streaming the video, the fake autopilot flying its
/// schedule, and the edge's localizer.
struct Rig {
    dir: TempDir,
    metas: Vec<PhotoMeta>,
    started: PathBuf,
    camera_args: Vec<OsString>,
    port: u16,
    server: Mutex<Option<Process>>,
    fake: FakeAutopilot,
    localizer: Arc<Localizer>,
}

impl Rig {
    fn new() -> Self {
        let localizer = Arc::new(sample_localizer().expect("ONNX Runtime and the models"));
        let dir = tempfile::tempdir().expect("dir");
        let (video, schedule, metas) = render(dir.path());
        let started = dir.path().join("started");
        let camera_args: Vec<OsString> = vec![
            "--video".into(),
            video.into(),
            "--started".into(),
            started.clone().into(),
        ];
        let port = free_tcp_port();
        let server = Mutex::new(Some(start_camera(port, &camera_args)));
        let lag = LAG_S.to_string();
        let fake = FakeAutopilot::start(
            dir.path(),
            "px4",
            &[
                "--duration",
                "600",
                "--schedule",
                &schedule.to_string_lossy(),
                "--schedule-start",
                &started.to_string_lossy(),
                "--schedule-lag",
                &lag,
            ],
        );
        Self {
            dir,
            metas,
            started,
            camera_args,
            port,
            server,
            fake,
            localizer,
        }
    }

    fn camera(&self) -> RtspCamera {
        let options = CameraOptions {
            hfov_deg: self.metas[0].hfov_deg,
        };
        RtspCamera::open(url(self.port), &options).expect("the camera plays")
    }

    /// Flies `camera` (with `onboard`) to `endpoint`, `script` driving the flight with the
    /// rows as they come; the rows and every stream start.
    fn fly(
        &self,
        camera: &mut RtspCamera,
        onboard: Option<&mut live::Onboard>,
        endpoint: &str,
        script: impl FnOnce(&dyn Fn(usize, u64, fn(&FrameRow) -> bool)),
    ) -> (Vec<FrameRow>, Vec<f64>) {
        // Not a multiple of the photos' rate, so that captures fall at every phase of a photo.
        let config = agent_config(
            "cam-a",
            endpoint,
            Pacing::Rate(0.75),
            Duration::from_secs(30),
        );
        // Generous: a debug build's edge on a busy machine may take seconds per frame.
        let live = LiveConfig {
            max_photo_age: Duration::from_secs(8),
            duration: Some(Duration::from_secs(300)),
        };
        // The link is opened here, not in the rig: a flight of the binary opens its own.
        let fc = Arc::new(FcLink::open(&self.fake.address()).expect("link"));
        fc.wait_for_heartbeat(Duration::from_secs(10))
            .expect("heartbeat");
        let forwarder = Forwarder::new(
            fc.clone(),
            &ForwardConfig {
                gate: GateConfig::new(50.0, Duration::from_secs(60)).expect("gate"),
                // Onboard fixes as the second GPS, so that GPS_INPUT tells them apart.
                gps: GpsInputConfig {
                    onboard_gps_id: Some(1),
                    ..GpsInputConfig::default()
                },
                nmea: None,
            },
        )
        .expect("forwarder");
        let (tx, rx) = mpsc::channel();
        let rows = std::thread::scope(|scope| {
            let flying = scope.spawn(|| {
                live::fly(camera, onboard, &live, &config, &fc, &forwarder, |row| {
                    eprintln!("{}", row.describe());
                    let _ = tx.send(row.clone());
                })
            });
            wait_for_stream(&self.started, 0, Duration::from_secs(30));
            // Waits for `count` rows that `want`, of frames taken after `after_us`.
            let wait = |count: usize, after_us: u64, want: fn(&FrameRow) -> bool| {
                let deadline = Instant::now() + Duration::from_secs(180);
                let mut n = 0;
                while n < count {
                    let left = deadline.saturating_duration_since(Instant::now());
                    let row: FrameRow = rx.recv_timeout(left).expect("rows keep coming");
                    if want(&row) && row.captured_at_us.is_some_and(|t| t > after_us) {
                        n += 1;
                    }
                }
            };
            script(&wait);
            config.stop.stop();
            flying.join().expect("fly thread").expect("fly")
        });
        // A stream that reached its end and was played again counts as a start too.
        (rows, stream_starts(&self.started))
    }

    /// Checks that each fix (frame name, capture time, position) is where the photo the
    /// video showed at its capture time was taken (the photos are 20 m apart); how many were
    /// away from a change of photo.
    fn placed<'a>(
        &self,
        fixes: impl IntoIterator<Item = (&'a str, u64, LatLon)>,
        starts: &[f64],
    ) -> usize {
        let mut placed = 0;
        for (name, captured_us, point) in fixes {
            let Some(k) = photo_at(captured_us, starts, 0.0) else {
                continue;
            };
            let errors: Vec<f64> = self
                .metas
                .iter()
                .map(|m| point.haversine(m.truth.expect("simulated truth")).0)
                .collect();
            assert!(
                errors[k] < 4.0,
                "{name}: {errors:.1?} m from the photos, {:.1} m from photo {k}",
                errors[k]
            );
            placed += 1;
        }
        placed
    }

    /// Flies the real `drone-agent fly` binary on the camera and the autopilot to `endpoint`
    /// for `seconds`, with `extra` options. `watch` sees the rows of its `--out` as they come
    /// (whenever there are more); the rows once it has ended, how many of them were on disk
    /// while it still flew, and every stream start.
    fn fly_binary(
        &self,
        endpoint: &str,
        seconds: u32,
        extra: &[&str],
        mut watch: impl FnMut(&[CsvRow]),
    ) -> (Vec<CsvRow>, usize, Vec<f64>) {
        let agent = workspace_binary("drone-agent", &["drone-agent/onboard"]);
        let out = self.dir.path().join("fixes.csv");
        let hfov = self.metas[0]
            .hfov_deg
            .expect("the simulated lens")
            .to_string();
        let mut agent = Process(
            Command::new(agent)
                .arg("fly")
                .args(["--id", "cam-b", "--camera", url(self.port).as_str()])
                .args(["--connect", endpoint, "--mavlink"])
                .arg(format!("udpout:127.0.0.1:{}", self.fake.port))
                // As `fly` above: every phase of a photo, generous times for a debug build
                // (and every fix forwarded, however late).
                .args(["--rate", "0.75", "--hfov-deg", &hfov])
                .args(["--max-photo-age-s", "8", "--max-fix-age-ms", "60000"])
                .arg("--timeout-ms")
                .arg(TEST_STALE_AFTER_MS.to_string())
                .args(["--duration-s", &seconds.to_string()])
                .arg("--out")
                .arg(&out)
                .args(extra)
                .stdout(Stdio::null())
                .spawn()
                .expect("start drone-agent"),
        );
        let deadline = Instant::now() + Duration::from_secs(u64::from(seconds) + 60);
        let (mut seen, mut while_flying) = (0, 0);
        let status = loop {
            let rows = csv_rows(&out);
            if rows.len() > seen {
                seen = rows.len();
                watch(&rows);
            }
            // Read before asking whether it ended: these rows were there while it flew.
            if let Some(status) = agent.0.try_wait().expect("wait for drone-agent") {
                break status;
            }
            while_flying = rows.len();
            assert!(Instant::now() < deadline, "drone-agent did not stop");
            std::thread::sleep(Duration::from_millis(100));
        };
        assert!(status.success(), "drone-agent fly: {status}");
        (csv_rows(&out), while_flying, stream_starts(&self.started))
    }
}

fn start_camera(port: u16, args: &[OsString]) -> Process {
    let args: Vec<&OsStr> = args.iter().map(OsString::as_os_str).collect();
    start_rtsp_camera(port, &args)
}

#[test]
fn a_live_rtsp_camera_is_fixed_with_the_telemetry_of_each_capture_time() {
    let _serial = serial();
    let rig = Rig::new();
    let endpoint = free_loopback_endpoint().expect("port");
    let edge = EdgeServer::start(&edge_config(&endpoint, "edge-cam"), rig.localizer.clone())
        .expect("edge");
    let mut camera = rig.camera();
    let mut restarted_at = 0;
    let (rows, starts) = rig.fly(&mut camera, None, &endpoint, |wait| {
        // Some frames answered, then the camera dies mid-stream and comes back.
        wait(6, 0, sent);
        rig.server.lock().take();
        std::thread::sleep(Duration::from_secs(2));
        restarted_at = UnixMicros::now().0;
        *rig.server.lock() = Some(start_camera(rig.port, &rig.camera_args));
        wait(6, restarted_at, sent);
    });
    edge.shutdown();
    let metas = &rig.metas;
    let sent_rows: Vec<&FrameRow> = rows.iter().filter(|r| sent(r)).collect();
    let fixes = sent_rows.iter().filter(|r| r.is_fix()).count();
    eprintln!(
        "{} rows, {} sent, {fixes} fixes",
        rows.len(),
        sent_rows.len()
    );
    assert!(
        fixes * 10 >= sent_rows.len() * 9,
        "{fixes} fixes of {} frames sent",
        sent_rows.len()
    );
    let after_restart = sent_rows
        .iter()
        .filter(|r| r.is_fix() && r.captured_at_us.is_some_and(|t| t > restarted_at))
        .count();
    assert!(
        after_restart >= 2,
        "{after_restart} fixes after the restart"
    );
    for w in sent_rows.windows(2) {
        assert!(
            w[0].captured_at_us < w[1].captured_at_us,
            "capture times increase"
        );
    }

    // Each frame's capture time is when the video showed it ...
    let placed = rig.placed(fixes_of(&sent_rows), &starts);
    eprintln!("{placed} fixes placed at the photo their capture time showed");
    assert!(
        placed >= 3,
        "only {placed} frames away from a change of photo"
    );
    // ... and it went with the autopilot's attitude and height at that time: the schedule's
    // sample LAG_S before it in the video.
    let mut checked = 0;
    for row in &sent_rows {
        let captured = row.captured_at_us.expect("a live frame's capture time");
        assert!(captured <= row.sent_at_us, "captured before it was sent");
        let Some(k) = photo_at(captured, &starts, LAG_S) else {
            continue;
        };
        let (attitude, altitude) = (
            row.attitude.expect("sent with an attitude"),
            row.altitude.expect("sent with an altitude"),
        );
        let yaw = attitude.yaw.expect("sent with a heading").0;
        let want = metas[k].gimbal_yaw.expect("yaw").rem_euclid(360.0);
        let off = (yaw - want + 540.0).rem_euclid(360.0) - 180.0;
        assert!(
            off.abs() < 0.1,
            "{}: yaw {yaw} for photo {k}'s {want}",
            row.filename
        );
        let want_alt = metas[k].altitude.expect("altitude");
        assert!(
            (altitude.agl.0 - want_alt).abs() < 0.01,
            "{}: altitude {} for photo {k}'s {want_alt}",
            row.filename,
            altitude.agl.0
        );
        assert!((attitude.pitch.0 - metas[k].gimbal_pitch.expect("pitch")).abs() < 0.01);
        checked += 1;
    }
    eprintln!("{checked} frames' attitude checked against their capture time");
    assert!(
        checked >= 3,
        "only {checked} frames away from a change of attitude"
    );
}

#[test]
fn the_binary_flies_the_camera_and_writes_each_row_as_it_ends() {
    let _serial = serial();
    let rig = Rig::new();
    let endpoint = free_loopback_endpoint().expect("port");
    let edge = EdgeServer::start(&edge_config(&endpoint, "edge-cam"), rig.localizer.clone())
        .expect("edge");
    let (rows, while_flying, starts) = rig.fly_binary(&endpoint, 16, &[], |_| {});
    edge.shutdown();
    let fixes = rows.iter().filter(|r| r.fix.is_some()).count();
    eprintln!(
        "{} rows ({while_flying} on disk while it flew), {fixes} fixes",
        rows.len()
    );
    assert!(
        while_flying >= 3,
        "rows written as they end: {while_flying}"
    );
    assert!(
        fixes >= 8 && fixes * 10 >= rows.len() * 9,
        "{fixes} fixes of {} rows",
        rows.len()
    );
    assert!(
        rows.iter().all(|r| r.side == Side::Edge.as_str()),
        "every row the edge's"
    );
    for w in rows.windows(2) {
        assert!(
            w[0].captured_us < w[1].captured_us,
            "capture times increase"
        );
    }
    // Each name is the capture time: the fix is where the video's photo of that time was.
    let placed = rig.placed(rows.iter().filter_map(CsvRow::fixed_at), &starts);
    eprintln!("{placed} fixes placed at the photo their name's time showed");
    assert!(
        placed >= 3,
        "only {placed} frames away from a change of photo"
    );
}

#[test]
fn the_binary_with_an_onboard_map_fixes_onboard_when_the_edge_goes() {
    let _serial = serial();
    let rig = Rig::new();
    let endpoint = free_loopback_endpoint().expect("port");
    let edge = Mutex::new(Some(
        EdgeServer::start(&edge_config(&endpoint, "edge-cam"), rig.localizer.clone())
            .expect("edge"),
    ));
    let map = sample_map();
    let mut down_at = None;
    let (rows, _, starts) = rig.fly_binary(
        &endpoint,
        20,
        &[
            "--onboard-map",
            &map.to_string_lossy(),
            // Generous, as in the library's flight above.
            "--onboard-budget-ms",
            "10000",
            "--onboard-gps-id",
            "1",
        ],
        |rows| {
            let by_edge = rows.iter().filter(|r| r.fix.is_some()).count();
            if by_edge >= 3 {
                if let Some(edge) = edge.lock().take() {
                    down_at = Some(UnixMicros::now().0);
                    edge.shutdown();
                }
            }
        },
    );
    let down_at = down_at.expect("the edge fixed frames before it went");
    let onboard: Vec<&CsvRow> = rows
        .iter()
        .filter(|r| r.side == Side::Onboard.as_str())
        .collect();
    let onboard_fixes = onboard.iter().filter(|r| r.fix.is_some()).count();
    eprintln!(
        "{} rows, {} onboard, {onboard_fixes} fixed onboard",
        rows.len(),
        onboard.len()
    );
    assert!(onboard_fixes >= 3, "{onboard_fixes} onboard fixes");
    assert!(
        onboard.iter().all(|r| r.captured_us + 2_000_000 > down_at),
        "onboard only once the edge went down"
    );
    let placed = rig.placed(onboard.iter().filter_map(|r| r.fixed_at()), &starts);
    assert!(placed >= 1, "no onboard fix away from a change of photo");
    // The onboard fixes went to the autopilot as GPS 2 (`--onboard-gps-id 1`).
    let received = rig.fake.received_of("GPS_INPUT");
    for row in onboard.iter().filter(|r| r.fix.is_some()) {
        let msg = received
            .iter()
            .find(|m| m["time_usec"].as_f64() == Some(row.captured_us as f64))
            .unwrap_or_else(|| panic!("{}: no GPS_INPUT", row.filename));
        assert_eq!(msg["gps_id"].as_f64(), Some(1.0), "{}", row.filename);
    }
}

fn fix_by(side: Side) -> impl Fn(&FrameRow) -> bool {
    move |row| row.is_fix() && row.side == side
}

#[test]
fn the_agent_localizes_onboard_while_the_edge_is_down() {
    let _serial = serial();
    let rig = Rig::new();
    let endpoint = free_loopback_endpoint().expect("port");
    let start_edge = || {
        EdgeServer::start(&edge_config(&endpoint, "edge-cam"), rig.localizer.clone()).expect("edge")
    };
    let edge = Mutex::new(Some(start_edge()));
    // A generous budget: a debug build on a busy machine must not turn fixes into deadlines.
    let mut onboard =
        live::Onboard::open(&sample_map(), Duration::from_secs(10)).expect("the onboard map");
    let mut camera = rig.camera();
    let (mut down_at, mut up_at) = (0, 0);
    let (rows, starts) = rig.fly(&mut camera, Some(&mut onboard), &endpoint, |wait| {
        wait(3, 0, |r| fix_by(Side::Edge)(r));
        down_at = UnixMicros::now().0;
        if let Some(edge) = edge.lock().take() {
            edge.shutdown();
        }
        wait(3, down_at, |r| fix_by(Side::Onboard)(r));
        up_at = UnixMicros::now().0;
        *edge.lock() = Some(start_edge());
        wait(3, up_at, |r| fix_by(Side::Edge)(r));
    });
    if let Some(edge) = edge.lock().take() {
        edge.shutdown();
    }
    let sent_rows: Vec<&FrameRow> = rows.iter().filter(|r| sent(r)).collect();
    let first_onboard = sent_rows
        .iter()
        .position(|r| fix_by(Side::Onboard)(r))
        .expect("onboard fixes");
    let last_edge = sent_rows[..first_onboard]
        .iter()
        .rposition(|r| fix_by(Side::Edge)(r))
        .expect("edge fixes before");
    let lost = first_onboard - last_edge - 1;
    assert!(lost <= 1, "{lost} frames lost when the edge went down");
    let onboard_rows: Vec<&FrameRow> = sent_rows
        .iter()
        .copied()
        .filter(|r| r.side == Side::Onboard)
        .collect();
    assert!(
        onboard_rows
            .iter()
            .all(|r| r.captured_at_us.is_some_and(|t| t > down_at - 2_000_000)),
        "onboard only once the edge went down"
    );
    let placed = rig.placed(fixes_of(&onboard_rows), &starts);
    eprintln!(
        "{} frames localized onboard, {placed} placed at their photo; {lost} lost",
        onboard_rows.len()
    );
    let back = sent_rows
        .iter()
        .rev()
        .take_while(|r| r.captured_at_us.is_some_and(|t| t > up_at) && r.side == Side::Edge)
        .count();
    assert!(back >= 3, "back to the edge: the last {back} frames");
    // The autopilot got every fix, the onboard ones as GPS 2.
    std::thread::sleep(Duration::from_millis(500));
    let received = rig.fake.received_of("GPS_INPUT");
    for row in sent_rows.iter().filter(|r| r.is_fix()) {
        let time = row.captured_at_us.expect("capture time") as f64;
        let msg = received
            .iter()
            .find(|m| m["time_usec"].as_f64() == Some(time))
            .unwrap_or_else(|| panic!("{}: no GPS_INPUT", row.filename));
        let want = if row.side == Side::Onboard { 1.0 } else { 0.0 };
        assert_eq!(msg["gps_id"].as_f64(), Some(want), "{}", row.filename);
    }
}

#[test]
fn an_unreachable_camera_is_an_error_in_bounded_time() {
    let _serial = serial();
    let begin = Instant::now();
    let err = RtspCamera::open(url(free_tcp_port()), &CameraOptions::default())
        .err()
        .expect("nothing listens there");
    let took = begin.elapsed();
    assert!(err.to_string().contains("cannot connect"), "{err}");
    assert!(
        took <= CONNECT_TIMEOUT + Duration::from_secs(5),
        "took {took:?}"
    );
}

#[test]
fn a_camera_that_disappears_leaves_no_frames_and_no_hang() {
    let _serial = serial();
    let dir = tempfile::tempdir().expect("dir");
    let port = free_tcp_port();
    let started = dir.path().join("started");
    let video = dir.path().join("test.mp4");
    let status = Command::new("ffmpeg")
        .args(["-hide_banner", "-loglevel", "error", "-y", "-f", "lavfi"])
        .args(["-i", "testsrc=size=320x240:rate=10", "-t", "30"])
        .args(["-c:v", "libx264", "-profile:v", "baseline", "-g", "10"])
        .args(["-pix_fmt", "yuv420p"])
        .arg(&video)
        .status()
        .expect("run ffmpeg");
    assert!(status.success(), "ffmpeg failed");
    let server = start_camera(
        port,
        &[
            "--video".into(),
            video.into(),
            "--started".into(),
            started.into(),
        ],
    );
    let mut camera = RtspCamera::open(url(port), &CameraOptions::default()).expect("plays");
    let deadline = Instant::now() + Duration::from_secs(30);
    while camera.grab().expect("grab").newest.is_none() {
        assert!(Instant::now() < deadline, "no frame");
        std::thread::sleep(Duration::from_millis(100));
    }
    drop(server);
    // While it reconnects, grabs return at once with nothing new (a frame or two may have
    // been in flight).
    let mut late = 0;
    let until = Instant::now() + Duration::from_secs(4);
    while Instant::now() < until {
        let begin = Instant::now();
        late += usize::from(camera.grab().expect("grab").newest.is_some());
        assert!(begin.elapsed() < Duration::from_secs(1), "a grab waited");
        std::thread::sleep(Duration::from_millis(200));
    }
    assert!(late <= 1, "{late} frames after the camera went");
    let begin = Instant::now();
    drop(camera);
    assert!(
        begin.elapsed() < Duration::from_secs(5),
        "closing took {:?}",
        begin.elapsed()
    );
}

#[test]
fn a_camera_that_does_not_send_h264_is_refused() {
    let _serial = serial();
    let port = free_tcp_port();
    let _server = start_rtsp_camera(port, &["--mjpeg".as_ref()]);
    let err = RtspCamera::open(url(port), &CameraOptions::default())
        .err()
        .expect("an MJPEG stream is refused");
    let why = err.to_string();
    assert!(
        why.contains("no H.264 video stream") && why.contains("video/jpeg"),
        "{why}"
    );
}
