//! The drone agent against real MAVLink peers: a pymavlink fake flight controller
//! (`tests/mavlink/fake_autopilot.py`) and MAVProxy as a relay, over UDP on 127.0.0.1.
//! Needs `scripts/setup-python-tests.sh` (pymavlink + MAVProxy in `.cache/venv-tests`).

use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::{mpsc, Arc, OnceLock};
use std::time::{Duration, Instant};

use serde_json::Value;
use tempfile::TempDir;
use wildfix_agent::camera::folder::FolderCamera;
use wildfix_agent::live::{self, LiveConfig};
use wildfix_agent::replay::{replay, Pacing};
use wildfix_agent::rows::FrameRow;
use wildfix_agent::source::Capture;
use wildfix_agent::stop::Stop;
use wildfix_autopilot::connection::{FcLink, MavAddress};
use wildfix_autopilot::dialect::GpsInputIgnoreFlags;
use wildfix_autopilot::forward::{ForwardConfig, ForwardStats, Forwarder};
use wildfix_autopilot::gate::GateConfig;
use wildfix_autopilot::gps_input::GpsInputConfig;
use wildfix_autopilot::modes::Autopilot;
use wildfix_autopilot::navigator::End;
use wildfix_autopilot::offboard::{self, OffboardConfig, OnFailure};
use wildfix_autopilot::safety::Profile;
use wildfix_autopilot::AutopilotError;
use wildfix_dataset::PhotoMeta;
use wildfix_edge::service::EdgeServer;
use wildfix_engine::localizer::Localizer;
use wildfix_geo::Offset;
use wildfix_net::free_loopback_endpoint;
use wildfix_protocol::Metres;

use tests::peers::{free_udp_port, python, FakeAutopilot, Process};
use tests::{agent_config, edge_config, sample_flight, sample_localizer, serial, with_exif};
use wildfix_geo::UnixMicros;

/// Simulated frames, plus a blank one (edge no-fix) and a corrupt one (not sent).
const SIM_FRAMES: usize = 10;
const MAV_SET_MODE: u64 = 176;
const MAV_NAV_TAKEOFF: u64 = 22;
const MAV_ARM_DISARM: u64 = 400;

/// MAVProxy between the agent (its `--out`, where we send) and the fake (its `--master`).
fn start_mavproxy(dir: &Path, master_port: u16) -> (Process, u16) {
    let out_port = free_udp_port();
    let child = Command::new(python())
        .arg(python().parent().expect("venv bin").join("mavproxy.py"))
        .arg(format!("--master=udpout:127.0.0.1:{master_port}"))
        .arg(format!("--out=udpin:127.0.0.1:{out_port}"))
        .args(["--daemon", "--non-interactive", "--default-modules="])
        .arg(format!("--state-basedir={}", dir.display()))
        .current_dir(dir)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start mavproxy");
    (Process(child), out_port)
}

struct Fixture {
    _dir: TempDir,
    captures: Vec<Capture>,
    localizer: Arc<Localizer>,
}

fn fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        let localizer = sample_localizer()
            .expect("ONNX Runtime and the models must be installed (scripts/setup-onnxruntime.sh)");
        let dir = tempfile::tempdir().expect("temp dir");
        let (_, mut captures) = sample_flight(dir.path(), SIM_FRAMES, 5).expect("render flight");
        let template = captures[0].meta.clone();
        // A blank photo reaches the edge and comes back as a no-fix ...
        let blank = image::GrayImage::from_pixel(640, 480, image::Luma([128]));
        let mut jpeg = std::io::Cursor::new(Vec::new());
        blank
            .write_to(&mut jpeg, image::ImageFormat::Jpeg)
            .expect("encode blank");
        captures.insert(
            4,
            Capture {
                meta: PhotoMeta {
                    filename: "blank.jpg".into(),
                    truth: None,
                    ..template.clone()
                },
                jpeg: jpeg.into_inner(),
            },
        );
        // ... and a corrupt one never leaves the drone.
        captures.insert(
            7,
            Capture {
                meta: PhotoMeta {
                    filename: "corrupt.jpg".into(),
                    truth: None,
                    ..template
                },
                jpeg: b"not a photo".to_vec(),
            },
        );
        Fixture {
            _dir: dir,
            captures,
            localizer: Arc::new(localizer),
        }
    })
}

/// Replays the fixture flight through a real edge with every fix forwarded on `fc`.
fn replay_to(fc: Arc<FcLink>, rate_hz: f64) -> (Vec<FrameRow>, ForwardStats) {
    let fx = fixture();
    let endpoint = free_loopback_endpoint().expect("port");
    let server =
        EdgeServer::start(&edge_config(&endpoint, "edge-mav"), fx.localizer.clone()).expect("edge");
    let forwarder = Forwarder::new(
        fc,
        &ForwardConfig {
            gate: GateConfig::new(rate_hz, Duration::from_secs(2)).expect("gate"),
            gps: GpsInputConfig {
                gps_id: 1,
                ..GpsInputConfig::default()
            },
            nmea: None,
        },
    )
    .expect("forwarder");
    let config = agent_config(
        "mav-a",
        &endpoint,
        Pacing::Lockstep,
        Duration::from_secs(30),
    );
    let rows = replay(&fx.captures, &config, |row| {
        live::forward_fix(&forwarder, row);
        eprintln!("{}", row.describe());
    })
    .expect("replay");
    // Let the last waiting fix find its slot.
    std::thread::sleep(Duration::from_secs_f64(1.5 / rate_hz));
    let stats = forwarder.stats();
    drop(forwarder);
    server.shutdown();
    (rows, stats)
}

fn num(v: &Value, field: &str) -> f64 {
    v[field]
        .as_f64()
        .unwrap_or_else(|| panic!("{field} missing in {v}"))
}

/// Waits until the fake has recorded `count` messages of `kind` or `patience` ran out.
fn wait_for(fake: &FakeAutopilot, kind: &str, count: usize, patience: Duration) -> Vec<Value> {
    let deadline = Instant::now() + patience;
    loop {
        let got = fake.received_of(kind);
        if got.len() >= count || Instant::now() > deadline {
            return got;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn fixes_reach_the_autopilot_as_gps_input() {
    let _serial = serial();
    let dir = tempfile::tempdir().expect("dir");
    let fake = FakeAutopilot::start(dir.path(), "px4", &["--gimbal", "--rel-alt", "120"]);
    let fc = Arc::new(FcLink::open(&fake.address()).expect("link"));
    fc.wait_for_heartbeat(Duration::from_secs(10))
        .expect("heartbeat");
    let (rows, stats) = replay_to(fc.clone(), 50.0);

    let fixes: Vec<&FrameRow> = rows.iter().filter(|r| r.is_fix()).collect();
    assert!(fixes.len() >= SIM_FRAMES - 2, "{} fixes", fixes.len());
    assert!(
        !rows[4].is_fix() && !rows[7].is_fix(),
        "blank and corrupt frames give no fix"
    );
    let msgs = wait_for(&fake, "GPS_INPUT", fixes.len(), Duration::from_secs(3));
    assert_eq!(
        msgs.len(),
        fixes.len(),
        "one GPS_INPUT per fix, none for no-fixes"
    );
    assert_eq!(stats.sent as usize, fixes.len());

    let always = GpsInputIgnoreFlags::GPS_INPUT_IGNORE_FLAG_ALT
        | GpsInputIgnoreFlags::GPS_INPUT_IGNORE_FLAG_VDOP
        | GpsInputIgnoreFlags::GPS_INPUT_IGNORE_FLAG_VEL_VERT
        | GpsInputIgnoreFlags::GPS_INPUT_IGNORE_FLAG_VERTICAL_ACCURACY;
    let no_velocity = GpsInputIgnoreFlags::GPS_INPUT_IGNORE_FLAG_VEL_HORIZ
        | GpsInputIgnoreFlags::GPS_INPUT_IGNORE_FLAG_SPEED_ACCURACY;
    let mut with_velocity = 0;
    let mut latencies_ms = Vec::new();
    for (row, msg) in fixes.iter().zip(&msgs) {
        let p = row.position().copied().expect("a fix has a position");
        let captured = row
            .captured_at_us
            .expect("the replay knows the capture time");
        assert_eq!(num(msg, "time_usec") as u64, captured);
        assert!((num(msg, "lat") - (p.point.lat_deg() * 1e7).round()).abs() <= 1.0);
        assert!((num(msg, "lon") - (p.point.lon_deg() * 1e7).round()).abs() <= 1.0);
        assert_eq!(
            num(msg, "horiz_accuracy") as f32,
            p.horizontal_error.0 as f32
        );
        assert_eq!(num(msg, "gps_id"), 1.0);
        assert_eq!(num(msg, "fix_type"), 3.0);
        assert_eq!(num(msg, "satellites_visible"), 10.0);
        let flags = GpsInputIgnoreFlags::from_bits_truncate(num(msg, "ignore_flags") as u16);
        assert!(flags.contains(always), "{flags:?}");
        if flags.contains(no_velocity) {
            assert_eq!((num(msg, "vn"), num(msg, "ve")), (0.0, 0.0));
        } else {
            let v = p.velocity.expect("velocity sent only when tracked");
            assert_eq!(num(msg, "vn") as f32, v.north_mps as f32);
            assert_eq!(num(msg, "ve") as f32, v.east_mps as f32);
            assert!(num(msg, "speed_accuracy") > 0.0);
            with_velocity += 1;
        }
        // From the fix's arrival at the agent to the fake's receipt of the GPS_INPUT (one
        // machine, one wall clock).
        let answered_us = row.sent_at_us as f64 + row.round_trip.as_micros() as f64;
        latencies_ms.push((num(msg, "wall") * 1e6 - answered_us) / 1e3);
    }
    latencies_ms.sort_by(f64::total_cmp);
    eprintln!(
        "fix -> GPS_INPUT at the autopilot: p50 {:.2} ms, max {:.2} ms over {}",
        latencies_ms[latencies_ms.len() / 2],
        latencies_ms[latencies_ms.len() - 1],
        latencies_ms.len()
    );
    assert!(
        latencies_ms[latencies_ms.len() - 1] < 100.0,
        "forwarded at once"
    );
    assert!(
        with_velocity >= fixes.len() / 2,
        "tracked velocity forwarded"
    );
    let times: Vec<u64> = msgs.iter().map(|m| num(m, "time_usec") as u64).collect();
    assert!(times.windows(2).all(|w| w[0] < w[1]), "time_usec increases");

    // The agent read the fake's telemetry on the same link.
    let t = fc.telemetry();
    assert!(t
        .attitude
        .is_some_and(|a| (a.yaw.degrees() - 30.0).abs() < 0.1));
    assert!(t
        .relative_altitude
        .is_some_and(|a| (a.0 - 120.0).abs() < 0.01));
    assert!(t
        .gimbal
        .is_some_and(|g| (g.attitude.pitch.0 + 89.0).abs() < 0.1));
    assert!(t.heartbeat.is_some_and(|h| !h.armed));
}

#[test]
fn fly_sends_only_fresh_photos_and_forwards_their_fixes() {
    let _serial = serial();
    let fx = fixture();
    let photo = &fx.captures[0];
    let hfov = photo.meta.hfov_deg.expect("simulated field of view");
    let dir = tempfile::tempdir().expect("dir");
    // The autopilot reports the attitude and height the photo was taken with.
    let yaw = photo.meta.gimbal_yaw.expect("simulated yaw").to_string();
    let height = photo.meta.altitude.expect("simulated height").to_string();
    let fake = FakeAutopilot::start(dir.path(), "px4", &["--yaw", &yaw, "--rel-alt", &height]);
    let fc = Arc::new(FcLink::open(&fake.address()).expect("link"));
    fc.wait_for_heartbeat(Duration::from_secs(10))
        .expect("heartbeat");
    let deadline = Instant::now() + Duration::from_secs(10);
    while fc.telemetry().attitude.is_none() || fc.telemetry().relative_altitude.is_none() {
        assert!(Instant::now() < deadline, "no telemetry");
        std::thread::sleep(Duration::from_millis(20));
    }
    let endpoint = free_loopback_endpoint().expect("port");
    let server =
        EdgeServer::start(&edge_config(&endpoint, "edge-fly"), fx.localizer.clone()).expect("edge");
    // A generous fix age: the whole-map search of a debug build must not decide the test;
    // the gate's age limit has its own tests.
    let forwarder = Forwarder::new(
        fc.clone(),
        &ForwardConfig {
            gate: GateConfig::new(50.0, Duration::from_secs(60)).expect("gate"),
            gps: GpsInputConfig::default(),
            nmea: None,
        },
    )
    .expect("forwarder");
    let camera = dir.path().join("camera");
    std::fs::create_dir(&camera).expect("camera folder");
    let an_hour_ago = (UnixMicros::now().0 as i64) - 3_600_000_000;
    std::fs::write(
        camera.join("old.jpg"),
        with_exif(&photo.jpeg, an_hour_ago, hfov),
    )
    .expect("old photo");
    let config = agent_config(
        "fly-a",
        &endpoint,
        Pacing::Rate(5.0),
        Duration::from_secs(30),
    );
    let mut folder = FolderCamera::new(&camera);
    let live = LiveConfig {
        max_photo_age: Duration::from_secs(2),
        duration: Some(Duration::from_secs(120)),
    };
    let (tx, rx) = mpsc::channel();
    let (taken, rows) = std::thread::scope(|scope| {
        let flying = scope.spawn(|| {
            live::fly(&mut folder, None, &live, &config, &fc, &forwarder, |row| {
                eprintln!("{}", row.describe());
                let _ = tx.send(row.clone());
            })
        });
        let next = || rx.recv_timeout(Duration::from_secs(60)).expect("a row");
        let old = next();
        assert_eq!(old.filename, "old.jpg");
        let why = old.reason().unwrap_or_default();
        assert!(!old.is_fix() && why.contains("s ago"), "{why}");

        // A new photo, written whole under a name the watch ignores, then renamed.
        let taken = UnixMicros::now().0 as i64;
        let fresh = with_exif(&photo.jpeg, taken, hfov);
        std::fs::write(camera.join("fresh.part"), &fresh).expect("fresh photo");
        std::fs::rename(camera.join("fresh.part"), camera.join("fresh.jpg")).expect("rename");
        let row = next();
        assert_eq!(row.filename, "fresh.jpg");
        assert!(row.is_fix(), "fresh photo: {:?}", row.reason());
        assert_eq!(row.captured_at_us, Some(taken as u64), "EXIF capture time");

        // The same photo again is never re-sent.
        std::fs::write(camera.join("again.jpg"), &fresh).expect("copy");
        let again = next();
        let why = again.reason().unwrap_or_default();
        assert!(why.contains("already taken"), "{why}");
        config.stop.stop();
        (taken, flying.join().expect("fly thread").expect("fly"))
    });
    assert_eq!(rows.len(), 3, "one row per photo seen");
    let msgs = wait_for(&fake, "GPS_INPUT", 2, Duration::from_secs(2));
    assert_eq!(msgs.len(), 1, "only the fresh photo's fix is forwarded");
    assert_eq!(num(&msgs[0], "time_usec") as i64, taken);
    assert_eq!(forwarder.stats().sent, 1);
    drop(forwarder);
    server.shutdown();
}

#[test]
fn fixes_through_mavproxy_keep_the_rate_limit() {
    let _serial = serial();
    let dir = tempfile::tempdir().expect("dir");
    let fake = FakeAutopilot::start(dir.path(), "ardupilot", &[]);
    let (_mavproxy, out_port) = start_mavproxy(dir.path(), fake.port);
    let fc =
        Arc::new(FcLink::open(&MavAddress::UdpOut(format!("127.0.0.1:{out_port}"))).expect("link"));
    fc.wait_for_heartbeat(Duration::from_secs(20))
        .expect("heartbeat through mavproxy");
    // Below the edge's fix rate, so the limit has fixes to hold back.
    let rate_hz = 1.0;
    let (rows, stats) = replay_to(fc, rate_hz);
    let fixes = rows.iter().filter(|r| r.is_fix()).count();
    let msgs = wait_for(
        &fake,
        "GPS_INPUT",
        stats.sent as usize,
        Duration::from_secs(3),
    );
    eprintln!("{fixes} fixes, {stats:?}");
    assert!(stats.sent > 0);
    assert_eq!(
        msgs.len() as u64,
        stats.sent,
        "all sent arrived through mavproxy"
    );
    assert_eq!(
        stats.sent + stats.superseded + stats.too_old,
        fixes as u64,
        "every fix sent or accounted for"
    );
    // The agent's sends are >= 1 / rate apart; allow the relay's jitter on arrival.
    let arrivals: Vec<f64> = msgs.iter().map(|m| num(m, "t")).collect();
    let gaps: Vec<f64> = arrivals.windows(2).map(|w| w[1] - w[0]).collect();
    for gap in &gaps {
        assert!(*gap >= 0.9 / rate_hz, "GPS_INPUT {gap:.3} s apart");
    }
    eprintln!(
        "through mavproxy at {rate_hz} Hz: shortest gap {:.3} s",
        gaps.iter().copied().fold(f64::INFINITY, f64::min)
    );
}

fn mission() -> Vec<Offset> {
    let wp = |north, east, up| Offset {
        north: Metres(north),
        east: Metres(east),
        up: Metres(up),
    };
    vec![wp(1.0, 0.0, 1.0), wp(1.0, 1.0, 1.5)]
}

/// The offboard loop's wait between ticks for a flight nothing stops.
fn sleep_unstopped(tick: Instant) -> bool {
    std::thread::sleep(tick.saturating_duration_since(Instant::now()));
    false
}

fn offboard_config(autopilot: Autopilot, on_failure: OnFailure) -> OffboardConfig {
    OffboardConfig {
        on_failure,
        max_duration: Duration::from_secs(25),
        ..OffboardConfig::new(autopilot, Profile::Indoor)
    }
}

/// (time, command, param2, param3) of every COMMAND_LONG the fake received.
fn commands(fake: &FakeAutopilot) -> Vec<(f64, u64, f64, f64)> {
    fake.received_of("COMMAND_LONG")
        .iter()
        .map(|c| {
            (
                num(c, "t"),
                num(c, "command") as u64,
                num(c, "param2"),
                num(c, "param3"),
            )
        })
        .collect()
}

fn fly_mission(autopilot: Autopilot, name: &str) {
    let _serial = serial();
    let dir = tempfile::tempdir().expect("dir");
    let fake = FakeAutopilot::start(dir.path(), name, &["--armed"]);
    let fc = FcLink::open(&fake.address()).expect("link");
    let end = offboard::run(
        &fc,
        mission(),
        &offboard_config(autopilot, OnFailure::Hold),
        sleep_unstopped,
    )
    .expect("mission flown");
    assert_eq!(end, End::Landed);
    std::thread::sleep(Duration::from_millis(300));

    let cmds = commands(&fake);
    assert!(
        cmds.iter().all(|c| c.1 != MAV_ARM_DISARM),
        "never arms or disarms"
    );
    let setpoints = fake.received_of("SET_POSITION_TARGET_LOCAL_NED");
    assert!(setpoints.len() > 10, "{} setpoints", setpoints.len());
    let first_mode = cmds.iter().find(|c| c.1 == MAV_SET_MODE).expect("mode set");
    let land = cmds.last().expect("commands");
    match autopilot {
        Autopilot::Px4 => {
            assert_eq!(first_mode.2, 6.0, "OFFBOARD");
            assert!(
                num(&setpoints[0], "t") < first_mode.0,
                "setpoints stream first"
            );
            assert!(cmds.iter().all(|c| c.1 != MAV_NAV_TAKEOFF));
            assert_eq!(
                (land.1, land.2, land.3),
                (MAV_SET_MODE, 4.0, 6.0),
                "AUTO.LAND"
            );
        }
        Autopilot::ArduPilot => {
            assert_eq!(first_mode.2, 4.0, "GUIDED");
            let takeoff = cmds
                .iter()
                .find(|c| c.1 == MAV_NAV_TAKEOFF)
                .expect("takeoff");
            assert!(takeoff.0 > first_mode.0 && takeoff.0 < num(&setpoints[0], "t"));
            assert_eq!((land.1, land.2), (MAV_SET_MODE, 9.0), "LAND");
        }
    }
    // The stream: >= 2 Hz and every step within the relay's 0.4 m, up to the landing.
    let streamed: Vec<&Value> = setpoints.iter().filter(|s| num(s, "t") < land.0).collect();
    let span = num(streamed[streamed.len() - 1], "t") - num(streamed[0], "t");
    eprintln!(
        "{name}: {} setpoints at {:.2} Hz, {} commands",
        streamed.len(),
        (streamed.len() - 1) as f64 / span,
        cmds.len()
    );
    for w in streamed.windows(2) {
        let gap = num(w[1], "t") - num(w[0], "t");
        assert!(gap <= 0.5, "setpoints {gap:.3} s apart");
        let d = |f: &str| num(w[1], f) - num(w[0], f);
        let step = (d("x").powi(2) + d("y").powi(2) + d("z").powi(2)).sqrt();
        assert!(step <= 0.4 + 1e-6, "step {step:.3} m");
    }
    let last = streamed.last().expect("setpoints");
    assert!((num(last, "x") - 1.0).abs() < 1e-4 && (num(last, "y") - 1.0).abs() < 1e-4);
    assert!(
        (num(last, "z") + 1.5).abs() < 1e-4,
        "last waypoint 1.5 m up"
    );
}

#[test]
fn px4_offboard_mission() {
    fly_mission(Autopilot::Px4, "px4");
}

#[test]
fn ardupilot_guided_mission() {
    fly_mission(Autopilot::ArduPilot, "ardupilot");
}

/// Flies with the fake misbehaving as `fake_args` say; the relay must stop the flight with
/// `check` and command the failure mode last, with no setpoint after it. The commands.
fn relay_stops(
    autopilot: Autopilot,
    name: &str,
    fake_args: &[&str],
    on_failure: OnFailure,
    check: &str,
) -> Vec<(f64, u64, f64, f64)> {
    let _serial = serial();
    let dir = tempfile::tempdir().expect("dir");
    let fake = FakeAutopilot::start(dir.path(), name, fake_args);
    let fc = FcLink::open(&fake.address()).expect("link");
    let err = offboard::run(
        &fc,
        mission(),
        &offboard_config(autopilot, on_failure),
        sleep_unstopped,
    )
    .expect_err("the relay must stop the flight");
    assert!(
        matches!(err, AutopilotError::Safety(_)),
        "not a safety stop: {err}"
    );
    assert!(err.to_string().contains(check), "{err}");
    std::thread::sleep(Duration::from_millis(300));
    let cmds = commands(&fake);
    let stop = *cmds.last().expect("hold/land commanded");
    let after = fake
        .received_of("SET_POSITION_TARGET_LOCAL_NED")
        .iter()
        .filter(|s| num(s, "t") > stop.0)
        .count();
    assert_eq!(after, 0, "nothing relayed after the failure");
    cmds
}

const JUMP: &[&str] = &["--armed", "--jump-at", "3.0", "--jump-m", "2.0"];

#[test]
fn safety_relay_holds_px4_on_a_position_jump() {
    let cmds = relay_stops(
        Autopilot::Px4,
        "px4",
        JUMP,
        OnFailure::Hold,
        "jump check: vehicle position jumped 2.",
    );
    let stop = cmds.last().expect("command");
    assert_eq!(
        (stop.1, stop.2, stop.3),
        (MAV_SET_MODE, 4.0, 3.0),
        "AUTO.LOITER"
    );
}

#[test]
fn safety_relay_lands_ardupilot_on_a_position_jump() {
    let cmds = relay_stops(
        Autopilot::ArduPilot,
        "ardupilot",
        JUMP,
        OnFailure::Land,
        "jump check",
    );
    let stop = cmds.last().expect("command");
    assert_eq!((stop.1, stop.2), (MAV_SET_MODE, 9.0), "LAND");
}

#[test]
fn safety_relay_holds_when_the_position_goes_silent() {
    let args = ["--armed", "--mute-position-at", "2.5"];
    let cmds = relay_stops(
        Autopilot::Px4,
        "px4",
        &args,
        OnFailure::Hold,
        "telemetry check",
    );
    let stop = cmds.last().expect("command");
    assert_eq!(
        (stop.1, stop.2, stop.3),
        (MAV_SET_MODE, 4.0, 3.0),
        "AUTO.LOITER"
    );
}

#[test]
fn a_stop_mid_mission_holds_px4() {
    let _serial = serial();
    let dir = tempfile::tempdir().expect("dir");
    let fake = FakeAutopilot::start(dir.path(), "px4", &["--armed"]);
    let fc = FcLink::open(&fake.address()).expect("link");
    let stop = Stop::default();
    let end = std::thread::scope(|scope| {
        let flying = scope.spawn(|| {
            offboard::run(
                &fc,
                mission(),
                &offboard_config(Autopilot::Px4, OnFailure::Land),
                |tick| stop.sleep_until(tick),
            )
        });
        // Stop once the vehicle follows setpoints (SIGINT/SIGTERM set this in the binary).
        wait_for(
            &fake,
            "SET_POSITION_TARGET_LOCAL_NED",
            5,
            Duration::from_secs(20),
        );
        stop.stop();
        flying.join().expect("offboard thread")
    });
    assert_eq!(end.expect("a stop is a clean end"), End::Stopped);
    std::thread::sleep(Duration::from_millis(300));
    let hold = *commands(&fake).last().expect("hold commanded");
    assert_eq!(
        (hold.1, hold.2, hold.3),
        (MAV_SET_MODE, 4.0, 3.0),
        "AUTO.LOITER, not the failure action"
    );
    let after = fake
        .received_of("SET_POSITION_TARGET_LOCAL_NED")
        .iter()
        .filter(|s| num(s, "t") > hold.0)
        .count();
    assert_eq!(after, 0, "no setpoint after the hold");
}
