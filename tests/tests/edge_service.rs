//! End-to-end tests of the Zenoh edge service: real sessions on 127.0.0.1, the real engine,
//! the real drone agent; no mocks. They run one at a time (they share two CPU cores).

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, OnceLock};
use std::time::{Duration, Instant};

use tempfile::TempDir;
use wildfix_agent::net::free_loopback_endpoint;
use wildfix_agent::replay::{replay, Pacing};
use wildfix_agent::rows::FrameRow;
use wildfix_agent::source::Capture;
use wildfix_edge::service::EdgeServer;
use wildfix_engine::localizer::Localizer;
use wildfix_engine::report::LOCALIZED_THRESHOLD_M;
use wildfix_engine::simulate::SimPhoto;
use wildfix_protocol::wire::MAGIC;
use wildfix_protocol::{
    decode_fix, decode_status, encode, keys, Altitude, AltitudeSource, Attitude, Degrees, DroneId,
    FixStatus, Frame, MessageKind, Metres,
};
use zenoh::{Session, Wait};

use tests::{
    agent_config, client_options, edge_config, sample_flight, sample_localizer, wait_tokens,
};

const FLIGHT_FRAMES: usize = 50;

struct Fixture {
    _dir: TempDir,
    sims: Vec<SimPhoto>,
    captures: Vec<Capture>,
    localizer: Arc<Localizer>,
}

/// The engine and a 50-frame flight, built once for all tests.
fn fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        let localizer = sample_localizer()
            .expect("ONNX Runtime and the models must be installed (scripts/setup-onnxruntime.sh)");
        let dir = tempfile::tempdir().expect("temp dir");
        let (sims, captures) =
            sample_flight(dir.path(), FLIGHT_FRAMES, 3).expect("render the flight");
        Fixture {
            _dir: dir,
            sims,
            captures,
            localizer: Arc::new(localizer),
        }
    })
}

/// One test at a time: they measure timeouts on a small machine.
fn serial() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

fn start_edge(endpoint: &str, worker: &str) -> EdgeServer {
    // The port of a server stopped a moment ago can take a moment to be free again.
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        match EdgeServer::start(&edge_config(endpoint, worker), fixture().localizer.clone()) {
            Ok(server) => return server,
            Err(e) if Instant::now() < deadline => {
                eprintln!("edge not started yet: {e}");
                std::thread::sleep(Duration::from_millis(200));
            }
            Err(e) => panic!("edge did not start on {endpoint}: {e}"),
        }
    }
}

fn raw_session(endpoint: &str) -> Session {
    let session = client_options(endpoint).open().expect("raw session");
    // Wait until the edge's queryable is reachable.
    assert!(
        wait_tokens(&session, keys::ALL_EDGES, 1, Duration::from_secs(10)),
        "no edge seen on {endpoint}"
    );
    session
}

fn is_link_failure(row: &FrameRow) -> bool {
    matches!(
        row.reason.as_deref(),
        Some("edge unavailable" | "timeout" | "edge shutting down")
    )
}

#[test]
fn flight_over_zenoh_localizes_like_the_engine() {
    let _serial = serial();
    let fx = fixture();
    let endpoint = free_loopback_endpoint().expect("port");
    let server = start_edge(&endpoint, "edge-a");
    let observer = raw_session(&endpoint);
    let drone = DroneId::new("flight-a").expect("id");
    let fixes = observer
        .declare_subscriber(keys::fix(&drone))
        .wait()
        .expect("fix subscriber");
    let statuses = observer
        .declare_subscriber(keys::ALL_EDGE_STATUS)
        .wait()
        .expect("status subscriber");

    let config = agent_config(
        "flight-a",
        &endpoint,
        Pacing::Lockstep,
        Duration::from_secs(30),
    );
    let rows =
        replay(&fx.captures, &config, |row| eprintln!("{}", row.describe())).expect("replay");

    assert_eq!(rows.len(), FLIGHT_FRAMES, "one row per frame");
    let mut localizable = 0;
    let mut good = 0;
    for (row, sim) in rows.iter().zip(&fx.sims) {
        assert!(
            !(row.is_fix() && row.reason.is_some()),
            "reason only on no-fixes"
        );
        assert!(
            row.is_fix() || row.reason.as_deref().is_some_and(|r| !r.is_empty()),
            "#{}: no reason",
            row.seq
        );
        assert!(
            !is_link_failure(row),
            "#{}: every frame answered, got {:?}",
            row.seq,
            row.reason
        );
        let error = row.row.error_m();
        if let Some(e) = error {
            assert!(
                e < LOCALIZED_THRESHOLD_M,
                "#{}: wrong fix, {e:.1} m off",
                row.seq
            );
        }
        if sim.localizable {
            localizable += 1;
            good += usize::from(error.is_some());
        }
    }
    assert!(
        localizable >= 30,
        "the flight should be mostly over the map ({localizable})"
    );
    assert!(
        good * 100 >= localizable * 95,
        "{good}/{localizable} localizable frames within 50 m"
    );
    // Every answer was also published on the drone's fix key.
    let deadline = Instant::now() + Duration::from_secs(2);
    let mut published = 0;
    while published < FLIGHT_FRAMES && Instant::now() < deadline {
        if let Ok(Some(sample)) = fixes.recv_timeout(Duration::from_millis(100)) {
            decode_fix(&sample.payload().to_bytes()).expect("published fix decodes");
            published += 1;
        }
    }
    assert_eq!(
        published,
        FLIGHT_FRAMES,
        "fixes published on {}",
        keys::fix(&drone)
    );
    // Heartbeats from before the flight are still queued; judge a fresh one.
    while let Ok(Some(_)) = statuses.try_recv() {}
    let status = statuses
        .recv_timeout(Duration::from_secs(3))
        .expect("status channel")
        .expect("a status within 3 s");
    let status = decode_status(&status.payload().to_bytes()).expect("status decodes");
    assert_eq!(status.worker_id.as_str(), "edge-a");
    assert_eq!(status.drones.len(), 1);
    assert!(
        status.latency_ms.p50 > 0.0 && status.latency_ms.p99 >= status.latency_ms.p50,
        "{status:?}"
    );
    drop(observer);
    server.shutdown();
}

#[test]
fn agent_survives_an_edge_restart() {
    let _serial = serial();
    let fx = fixture();
    let endpoint = free_loopback_endpoint().expect("port");
    let frames = &fx.captures[..24];
    let server = start_edge(&endpoint, "edge-b");
    let fixes_seen = AtomicUsize::new(0);
    let config = agent_config(
        "flight-b",
        &endpoint,
        Pacing::Rate(3.0),
        Duration::from_millis(1500),
    );
    let rows = std::thread::scope(|scope| {
        let replaying = scope.spawn(|| {
            replay(frames, &config, |row| {
                eprintln!("{}", row.describe());
                fixes_seen.fetch_add(usize::from(row.is_fix()), Ordering::SeqCst);
            })
        });
        let deadline = Instant::now() + Duration::from_secs(60);
        while fixes_seen.load(Ordering::SeqCst) < 3 && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(20));
        }
        eprintln!("--- stopping the edge");
        server.shutdown();
        std::thread::sleep(Duration::from_millis(1500));
        eprintln!("--- restarting the edge");
        let restarted = start_edge(&endpoint, "edge-b");
        let rows = replaying.join().expect("replay thread").expect("replay");
        restarted.shutdown();
        rows
    });
    assert_eq!(rows.len(), frames.len(), "no frame disappears");
    for (i, row) in rows.iter().enumerate() {
        assert_eq!(row.seq, i as u64);
        assert!(
            row.is_fix() || row.reason.is_some(),
            "#{i} has neither fix nor reason"
        );
    }
    let first_failure = rows
        .iter()
        .position(is_link_failure)
        .expect("frames in the gap are reported as no-fix");
    assert!(
        rows[..first_failure].iter().any(FrameRow::is_fix),
        "fixes before the gap"
    );
    let gap_end = rows[first_failure..]
        .iter()
        .position(|r| !is_link_failure(r))
        .map(|i| first_failure + i)
        .expect("the gap ends");
    assert!(
        rows[gap_end..].iter().filter(|r| r.is_fix()).count() >= 3,
        "fixes resume after the restart"
    );
}

/// A frame as the drone would send it, but serialised without validation, so it can carry
/// what `encode` refuses.
fn unchecked(frame: &Frame) -> Vec<u8> {
    let mut bytes = MAGIC.to_vec();
    bytes.extend_from_slice(&wildfix_protocol::PROTOCOL_VERSION.to_be_bytes());
    bytes.push(MessageKind::Frame as u8);
    bytes.extend_from_slice(&postcard::to_allocvec(frame).expect("serialise"));
    bytes
}

/// A JPEG header (no image data) claiming `width` x `height`.
fn jpeg_header(width: u16, height: u16) -> Vec<u8> {
    let mut j = vec![0xFF, 0xD8, 0xFF, 0xDB, 0x00, 0x43, 0x00];
    j.extend_from_slice(&[1; 64]);
    j.extend_from_slice(&[0xFF, 0xC0, 0x00, 0x11, 8]);
    j.extend_from_slice(&height.to_be_bytes());
    j.extend_from_slice(&width.to_be_bytes());
    j.extend_from_slice(&[3, 1, 0x22, 0, 2, 0x11, 0, 3, 0x11, 0]);
    j.extend_from_slice(&[
        0xFF, 0xDA, 0x00, 0x0C, 3, 1, 0, 2, 0x11, 3, 0x11, 0, 63, 0, 0xFF, 0xD9,
    ]);
    j
}

fn small_frame(seq: u64) -> Frame {
    Frame {
        drone_id: DroneId::new("mallory").expect("id"),
        seq,
        capture_time_us: 0,
        width: 64,
        height: 48,
        hfov: None,
        attitude: Attitude {
            roll: Degrees(0.0),
            pitch: Degrees(-90.0),
            yaw: Degrees(0.0),
            yaw_sigma: Degrees(10.0),
        },
        altitude: Altitude {
            agl: Metres(100.0),
            source: AltitudeSource::Unknown,
        },
        prior: None,
        jpeg: jpeg_header(64, 48),
    }
}

/// Sends `payload` on `key`; the rejection's text (or a description of what came instead).
fn rejection(session: &Session, key: &str, payload: Vec<u8>) -> Result<String, String> {
    let replies = session
        .get(key)
        .payload(payload)
        .timeout(Duration::from_secs(10))
        .wait()
        .map_err(|e| e.to_string())?;
    let reply = replies.recv().map_err(|_| "no reply at all".to_owned())?;
    match reply.result() {
        Err(err) => Ok(err
            .payload()
            .try_to_string()
            .map(|s| s.into_owned())
            .unwrap_or_default()),
        Ok(sample) => Err(format!(
            "accepted: {:?}",
            decode_fix(&sample.payload().to_bytes())
        )),
    }
}

#[test]
fn bad_input_is_refused_and_others_are_served() {
    let _serial = serial();
    let fx = fixture();
    let endpoint = free_loopback_endpoint().expect("port");
    let server = start_edge(&endpoint, "edge-c");
    let attacker = raw_session(&endpoint);
    let key = keys::frame(&DroneId::new("mallory").expect("id"));

    let good_frames = &fx.captures[..8];
    let config = agent_config(
        "honest",
        &endpoint,
        Pacing::Lockstep,
        Duration::from_secs(30),
    );
    let (rows, refusals) = std::thread::scope(|scope| {
        let honest = scope.spawn(|| replay(good_frames, &config, |_| {}));
        let valid = encode(&small_frame(1)).expect("valid frame encodes");
        let mut wrong_version = valid.clone();
        wrong_version[2..4].copy_from_slice(&99u16.to_be_bytes());
        let mut bomb = small_frame(2);
        bomb.jpeg = jpeg_header(65_535, 65_535);
        (bomb.width, bomb.height) = (65_535, 65_535);
        let mut huge_claim = small_frame(3);
        (huge_claim.width, huge_claim.height) = (100_000, 100_000);
        let cases: Vec<(&str, String, Vec<u8>, &str)> = vec![
            (
                "garbage",
                key.clone(),
                b"definitely not a frame".to_vec(),
                "malformed",
            ),
            (
                "truncated",
                key.clone(),
                valid[..valid.len() / 2].to_vec(),
                "malformed",
            ),
            ("wrong version", key.clone(), wrong_version, "version"),
            ("50 MB", key.clone(), vec![0x42; 50 * 1024 * 1024], "exceed"),
            (
                "65535x65535 JPEG",
                key.clone(),
                unchecked(&bomb),
                "exceeds the limit of 8192",
            ),
            (
                "100000x100000 frame",
                key.clone(),
                unchecked(&huge_claim),
                "exceeds the limit of 8192",
            ),
            ("empty", key.clone(), Vec::new(), "malformed"),
            (
                "bad drone id",
                "wildfix/uav/a-drone-id-that-is-far-too-long-to-be-valid/frame".into(),
                valid.clone(),
                "longer",
            ),
        ];
        let refusals: Vec<(String, Result<String, String>, &str)> = cases
            .into_iter()
            .map(|(name, key, payload, expect)| {
                (name.to_owned(), rejection(&attacker, &key, payload), expect)
            })
            .collect();
        (
            honest.join().expect("honest thread").expect("replay"),
            refusals,
        )
    });
    for (name, result, expect) in &refusals {
        let text = result
            .as_ref()
            .unwrap_or_else(|e| panic!("{name}: expected a rejection, got {e}"));
        eprintln!("{name}: {text}");
        assert!(
            text.to_lowercase().contains(expect),
            "{name}: rejection {text:?} should mention {expect:?}"
        );
    }
    assert_eq!(rows.len(), good_frames.len());
    for (row, sim) in rows.iter().zip(&fx.sims) {
        assert!(
            !is_link_failure(row),
            "#{}: the honest drone was affected: {:?}",
            row.seq,
            row.reason
        );
        if sim.localizable {
            assert!(
                row.row.error_m().is_some_and(|e| e < LOCALIZED_THRESHOLD_M),
                "#{}: {}",
                row.seq,
                row.describe()
            );
        }
    }
    // A valid frame from the attacker, finally, is served normally (here: dropped as stale,
    // since it claims to be from 1970).
    let replies = attacker
        .get(&key)
        .payload(encode(&small_frame(9)).expect("encode"))
        .timeout(Duration::from_secs(10))
        .wait()
        .expect("get");
    let fix = decode_fix(
        &replies
            .recv()
            .expect("reply")
            .result()
            .expect("ok reply")
            .payload()
            .to_bytes(),
    )
    .expect("fix");
    assert!(matches!(fix.status, FixStatus::Dropped { .. }), "{fix:?}");
    drop(attacker);
    server.shutdown();
}
