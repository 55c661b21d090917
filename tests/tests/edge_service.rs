//! End-to-end tests of the Zenoh edge service: real sessions on 127.0.0.1, the real engine,
//! the real drone agent; no mocks. They run one at a time (they share two CPU cores).

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

use tempfile::TempDir;
use wildfix_agent::prepare::{build_frame, DEFAULT_MAX_BYTES};
use wildfix_agent::replay::{replay, Pacing};
use wildfix_agent::rows::FrameRow;
use wildfix_agent::source::Capture;
use wildfix_dataset::LOCALIZED_THRESHOLD_M;
use wildfix_edge::config::ServiceConfig;
use wildfix_edge::service::EdgeServer;
use wildfix_engine::localizer::Localizer;
use wildfix_net::free_loopback_endpoint;
use wildfix_protocol::wire::MAGIC;
use wildfix_protocol::{
    decode_fix, decode_status, encode, keys, Altitude, AltitudeSource, Assignment, DroneId,
    DropReason, Fix, FixStatus, Frame, MessageKind, Metres, Prior, WorkerId, MAX_FRAME_BYTES,
};
use wildfix_sim::SimPhoto;
use zenoh::query::ConsolidationMode;
use zenoh::sample::SampleKind;
use zenoh::{Session, Wait};

use tests::{
    agent_config, client_options, edge_config, sample_flight, sample_localizer, serial,
    wait_tokens, TEST_STALE_AFTER_MS,
};
use wildfix_geo::UnixMicros;

const FLIGHT_FRAMES: usize = 50;

struct Fixture {
    _dir: TempDir,
    sims: Vec<SimPhoto>,
    captures: Vec<Capture>,
    localizer: Arc<Localizer>,
}

impl Fixture {
    /// The index of the flight's first localizable frame.
    fn first_localizable(&self) -> usize {
        self.sims
            .iter()
            .position(|s| s.localizable)
            .expect("a localizable frame")
    }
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

fn start_edge(endpoint: &str, worker: &str) -> EdgeServer {
    start_configured(&edge_config(endpoint, worker))
}

fn start_configured(config: &ServiceConfig) -> EdgeServer {
    // The port of a server stopped a moment ago can take a moment to be free again.
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        match EdgeServer::start(config, fixture().localizer.clone()) {
            Ok(server) => return server,
            Err(e) if Instant::now() < deadline => {
                eprintln!("edge not started yet: {e}");
                std::thread::sleep(Duration::from_millis(200));
            }
            Err(e) => panic!("edge did not start on {:?}: {e}", config.zenoh.listen),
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
        row.reason().as_deref(),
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
            !(row.is_fix() && row.reason().is_some()),
            "reason only on no-fixes"
        );
        assert!(
            row.is_fix() || row.reason().as_deref().is_some_and(|r| !r.is_empty()),
            "#{}: no reason",
            row.seq
        );
        assert!(
            !is_link_failure(row),
            "#{}: every frame answered, got {:?}",
            row.seq,
            row.reason()
        );
        let error = row.error_m();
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
            row.is_fix() || row.reason().is_some(),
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
    tests::nadir_frame("mallory", seq, (64, 48), jpeg_header(64, 48))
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
            // Over the frame limit, under the transport's (a larger payload is dropped before
            // reassembly and never reaches the edge: security.rs).
            (
                "frame limit + 1 KiB",
                key.clone(),
                vec![0x42; MAX_FRAME_BYTES + 1024],
                "exceed",
            ),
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
            row.reason()
        );
        if sim.localizable {
            assert!(
                row.error_m().is_some_and(|e| e < LOCALIZED_THRESHOLD_M),
                "#{}: {}",
                row.seq,
                row.describe()
            );
        }
    }
    // A valid frame from the attacker, finally, is served normally: a no-fix, as its JPEG has
    // no image data (its capture time of 1970 does not make it stale: the edge judges age by
    // its own clock and the age the drone reports).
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
    assert!(matches!(fix.status, FixStatus::NoFix { .. }), "{fix:?}");
    drop(attacker);
    server.shutdown();
}

/// A raw frame of `drone` from `capture`, captured `age` ago on a clock `offset_us` away
/// from the edge's (what `EdgeLink` stamps, for a drone whose clock is off).
fn skewed_frame(capture: &Capture, drone: &DroneId, offset_us: i64, age: Duration) -> Frame {
    let now = i64::try_from(UnixMicros::now().0).expect("clock");
    let age_us = u32::try_from(age.as_micros()).expect("age");
    let captured = u64::try_from(now + offset_us - i64::from(age_us)).expect("capture time");
    let mut frame = build_frame(capture, drone, 0, captured, DEFAULT_MAX_BYTES).expect("frame");
    frame.age_at_send_us = age_us;
    frame
}

/// The edge's answer to `frame`, waiting at most `patience`.
fn ask(session: &Session, frame: &Frame, patience: Duration) -> Fix {
    let replies = session
        .get(keys::frame(&frame.drone_id))
        .payload(encode(frame).expect("encode"))
        .timeout(patience)
        .wait()
        .expect("get");
    first_fix(&replies)
}

/// The first reply of a frame's query, a fix.
fn first_fix(replies: &zenoh::handlers::FifoChannelHandler<zenoh::query::Reply>) -> Fix {
    let reply = replies.recv().expect("an answer");
    decode_fix(
        &reply
            .result()
            .expect("a fix, not a refusal")
            .payload()
            .to_bytes(),
    )
    .expect("fix")
}

#[test]
fn drone_clocks_far_off_are_served_and_their_offsets_reported() {
    let _serial = serial();
    let fx = fixture();
    let endpoint = free_loopback_endpoint().expect("port");
    let server = start_edge(&endpoint, "edge-t");
    let session = raw_session(&endpoint);
    let at = fx.first_localizable();
    let cases = [("behind-3s", -3_000_000i64), ("ahead-1h", 3_600_000_000)];
    for (name, offset_us) in cases {
        let drone = DroneId::new(name).expect("id");
        let frame = skewed_frame(
            &fx.captures[at],
            &drone,
            offset_us,
            Duration::from_millis(30),
        );
        let fix = ask(&session, &frame, Duration::from_secs(60));
        assert!(
            matches!(fix.status, FixStatus::Fix(_)),
            "{name}: served normally, got {fix:?}"
        );
    }
    let clocks = server.status().clocks;
    for (name, offset_us) in cases {
        let got = clocks
            .iter()
            .find(|c| c.drone_id.as_str() == name)
            .unwrap_or_else(|| panic!("{name} not in {clocks:?}"));
        assert!(
            (got.offset_ms - offset_us / 1000).abs() < 1000,
            "{name}: offset {} ms, truth {} ms",
            got.offset_ms,
            offset_us / 1000
        );
    }
    // A frame already older than stale_after when it left the drone, whatever its clock.
    let stale_after = Duration::from_millis(TEST_STALE_AFTER_MS);
    let frame = skewed_frame(
        &fx.captures[at],
        &DroneId::new("late").expect("id"),
        3_600_000_000,
        stale_after + Duration::from_millis(100),
    );
    let fix = ask(&session, &frame, Duration::from_secs(10));
    assert_eq!(
        fix.status,
        FixStatus::Dropped {
            reason: DropReason::Stale
        }
    );
    drop(session);
    server.shutdown();
}

/// `image` as a JPEG.
fn jpeg_of(image: &image::GrayImage) -> Vec<u8> {
    let mut jpeg = std::io::Cursor::new(Vec::new());
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 80)
        .encode_image(image)
        .expect("jpeg");
    jpeg.into_inner()
}

/// A 640x480 frame of `drone` from 100 m without a heading, of texture found nowhere on the
/// map: its search tries every heading and never stops early on a strong match.
fn unfixable_frame(drone: &str, seq: u64) -> Frame {
    let image = image::GrayImage::from_fn(640, 480, |x, y| {
        // A hash per 4x4 cell: texture XFeat finds keypoints in.
        let h = (x / 4).wrapping_mul(73_856_093) ^ (y / 4).wrapping_mul(19_349_663);
        image::Luma([(h.wrapping_mul(2_654_435_761) >> 24) as u8])
    });
    let mut frame = tests::nadir_frame(drone, seq, (640, 480), jpeg_of(&image));
    frame.attitude.yaw = None;
    frame.timeout_ms = 60_000;
    frame.capture_time_us = UnixMicros::now().0;
    frame
}

/// Sends `frame` and returns at once; the answer is read from what it returns.
fn send(
    session: &Session,
    frame: &Frame,
) -> zenoh::handlers::FifoChannelHandler<zenoh::query::Reply> {
    session
        .get(keys::frame(&frame.drone_id))
        .payload(encode(frame).expect("encode"))
        .consolidation(ConsolidationMode::None)
        .timeout(Duration::from_secs(60))
        .wait()
        .expect("get")
}

#[test]
fn frames_their_drone_gave_up_on_are_cancelled_not_finished() {
    let _serial = serial();
    let fx = fixture();
    let endpoint = free_loopback_endpoint().expect("port");
    let server = start_edge(&endpoint, "edge-c");
    let session = raw_session(&endpoint);
    let drone = DroneId::new("mover").expect("id");
    let at = fx.first_localizable();
    let frame = |seq| Frame {
        seq,
        ..skewed_frame(&fx.captures[at], &drone, 0, Duration::ZERO)
    };
    // Its drone waits 1 ms: given up before any engine thread could take it, so not run.
    let hasty = Frame {
        timeout_ms: 1,
        ..frame(0)
    };
    let fix = ask(&session, &hasty, Duration::from_secs(10));
    assert_eq!(
        fix.status,
        FixStatus::Dropped {
            reason: DropReason::Cancelled
        }
    );
    assert_eq!(
        fix.latency.decode_us + fix.latency.extract_us,
        0,
        "not run: {fix:?}"
    );
    // A frame searched at every heading without a strong match: long. The drone's newer
    // frame while it runs means the drone moved on: the older one ends there.
    let slow = unfixable_frame("mover", 1);
    let started = Instant::now();
    let slow_replies = send(&session, &slow);
    std::thread::sleep(Duration::from_millis(100));
    let newer = ask(&session, &frame(2), Duration::from_secs(60));
    let slow_fix = first_fix(&slow_replies);
    let slow_took = started.elapsed();
    assert_eq!(
        (slow_fix.seq, slow_fix.status),
        (
            1,
            FixStatus::Dropped {
                reason: DropReason::Cancelled
            }
        ),
        "after {slow_took:?}"
    );
    assert!(
        matches!(newer.status, FixStatus::Fix(_)),
        "the newer frame is served: {newer:?}"
    );
    // Uncancelled, the same search runs on to its end.
    let alone = ask(
        &session,
        &unfixable_frame("patient", 1),
        Duration::from_secs(60),
    );
    assert!(matches!(alone.status, FixStatus::NoFix { .. }), "{alone:?}");
    // Here the whole search takes ~0.7 s and the cancelled one ends ~0.13 s after it began:
    // it stopped at an attempt's end, having extracted features for fewer attempts.
    assert!(
        slow_fix.latency.extract_us < alone.latency.extract_us
            && slow_fix.latency.total_us < alone.latency.total_us,
        "cancelled {:?}, a whole search {:?}",
        slow_fix.latency,
        alone.latency
    );
    drop(session);
    server.shutdown();
}

#[test]
fn a_tracked_drone_does_not_wait_behind_other_drones_relocalizing() {
    let _serial = serial();
    let fx = fixture();
    let endpoint = free_loopback_endpoint().expect("port");
    // Two engine threads: one relocalization at a time, the other thread kept for tracks.
    let server = start_configured(&ServiceConfig {
        workers: 2,
        ..edge_config(&endpoint, "edge-t")
    });
    let session = raw_session(&endpoint);
    // Two new drones whose frames search the shortlist at every heading (~0.7 s each).
    let first = send(&session, &unfixable_frame("lost-1", 1));
    std::thread::sleep(Duration::from_millis(50));
    let second = send(&session, &unfixable_frame("lost-2", 1));
    std::thread::sleep(Duration::from_millis(100));
    // A drone with a prior arrives while both wait for the engine.
    let at = fx.first_localizable();
    let tracked = Frame {
        prior: Some(Prior {
            centre: fx.sims[at].position,
            radius: Metres(50.0),
        }),
        ..skewed_frame(
            &fx.captures[at],
            &DroneId::new("tracked").expect("id"),
            0,
            Duration::ZERO,
        )
    };
    let tracked = ask(&session, &tracked, Duration::from_secs(60));
    let (first, second) = (first_fix(&first), first_fix(&second));
    assert!(matches!(tracked.status, FixStatus::Fix(_)), "{tracked:?}");
    assert!(
        matches!(first.status, FixStatus::NoFix { .. })
            && matches!(second.status, FixStatus::NoFix { .. }),
        "both searches end: {first:?} {second:?}"
    );
    // The second search waited for the first; the tracked frame waited for neither.
    let ran = |f: &Fix| f.latency.total_us - f.latency.queue_us;
    assert!(
        second.latency.queue_us > ran(&first) / 2,
        "the second relocalization waited {} us for the first's {} us",
        second.latency.queue_us,
        ran(&first)
    );
    assert!(
        tracked.latency.queue_us < second.latency.queue_us,
        "tracked waited {} us, the second relocalization {} us",
        tracked.latency.queue_us,
        second.latency.queue_us
    );
    drop(session);
    server.shutdown();
}

#[test]
fn an_engine_job_over_the_watchdog_withdraws_the_token_until_it_ends() {
    let _serial = serial();
    let fx = fixture();
    let endpoint = free_loopback_endpoint().expect("port");
    // A new drone's first frame searches the map: tens of milliseconds even in an optimised
    // build, so a watchdog of 1 ms (checked every 10 ms) sees it over. At 50 ms a first
    // attempt strong enough to end the search could finish between two checks.
    let server = start_configured(&ServiceConfig {
        watchdog_ms: 1,
        ..edge_config(&endpoint, "edge-w")
    });
    let session = raw_session(&endpoint);
    let worker = WorkerId::new("edge-w").expect("id");
    let tokens = session
        .liveliness()
        .declare_subscriber(keys::edge(&worker))
        .wait()
        .expect("liveliness subscriber");
    let frame = skewed_frame(
        &fx.captures[0],
        &DroneId::new("slow").expect("id"),
        0,
        Duration::ZERO,
    );
    let fix = ask(&session, &frame, Duration::from_secs(60));
    assert_eq!(fix.seq, frame.seq);
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut kinds = Vec::new();
    while kinds.len() < 2 && Instant::now() < deadline {
        if let Ok(Some(sample)) = tokens.recv_timeout(Duration::from_millis(100)) {
            kinds.push(sample.kind());
        }
    }
    assert_eq!(
        kinds,
        [SampleKind::Delete, SampleKind::Put],
        "{} withdrawn during the job, declared again after it",
        keys::edge(&worker)
    );
    assert!(wait_tokens(
        &session,
        &keys::edge(&worker),
        1,
        Duration::from_secs(5)
    ));
    drop(session);
    server.shutdown();
}

/// A tiny, valid frame of `drone`: cheap for the engine (a few metres of ground), but it
/// still decodes it and finds nothing.
fn cheap_frame(drone: &DroneId, seq: u64) -> Frame {
    let image = image::GrayImage::from_fn(64, 48, |x, y| {
        image::Luma([((x * 31 + y * 17) % 251) as u8])
    });
    Frame {
        drone_id: drone.clone(),
        seq,
        capture_time_us: UnixMicros::now().0,
        jpeg: jpeg_of(&image),
        altitude: Altitude {
            agl: Metres(5.0),
            source: AltitudeSource::Rangefinder,
        },
        ..small_frame(seq)
    }
}

/// Publishes `grants` as the coordinator would, every second until `done`.
fn grant_rates(session: &Session, grants: &[(DroneId, f32)], worker: &WorkerId, done: &AtomicBool) {
    while !done.load(Ordering::SeqCst) {
        for (drone, hz) in grants {
            let a = Assignment {
                drone_id: drone.clone(),
                worker_id: Some(worker.clone()),
                max_frame_rate_hz: *hz,
            };
            session
                .put(keys::assignment(drone), encode(&a).expect("encode"))
                .wait()
                .expect("put");
        }
        std::thread::sleep(Duration::from_millis(500));
    }
}

/// What came of a flooder's queries.
#[derive(Debug, Default)]
struct FloodCount {
    sent: usize,
    fixes: usize,
    over_rate: usize,
    refused: usize,
    unanswered: usize,
}

/// A client sending frames of `drone` back to back, one in flight, until `done`.
fn flood(session: &Session, drone: &DroneId, done: &AtomicBool) -> FloodCount {
    let mut count = FloodCount::default();
    while !done.load(Ordering::SeqCst) {
        let frame = cheap_frame(drone, count.sent as u64);
        count.sent += 1;
        let replies = session
            .get(keys::frame(drone))
            .payload(encode(&frame).expect("encode"))
            .consolidation(ConsolidationMode::None)
            .timeout(Duration::from_secs(20))
            .wait()
            .expect("get");
        let Ok(reply) = replies.recv() else {
            count.unanswered += 1;
            continue;
        };
        match reply.result() {
            Ok(sample) => match decode_fix(&sample.payload().to_bytes())
                .expect("fix")
                .status
            {
                FixStatus::Dropped {
                    reason: DropReason::OverRate,
                } => count.over_rate += 1,
                _ => count.fixes += 1,
            },
            Err(_) => count.refused += 1,
        }
    }
    count
}

#[test]
fn a_one_hz_drone_keeps_its_fixes_under_a_flood_of_twenty() {
    let _serial = serial();
    let fx = fixture();
    const FRAMES: usize = 15;
    // A drone already tracked (its first, whole-map frame before the flood), then 15 frames
    // over the map at 1 Hz with the agent's 2 s timeout.
    let start = (0..fx.sims.len() - FRAMES)
        .find(|&i| fx.sims[i..=i + FRAMES].iter().all(|s| s.localizable))
        .expect("16 localizable frames in a row");
    let endpoint = free_loopback_endpoint().expect("port");
    let server = start_edge(&endpoint, "edge-f");
    let worker = WorkerId::new("edge-f").expect("id");
    let warm_up = agent_config(
        "steady",
        &endpoint,
        Pacing::Lockstep,
        Duration::from_secs(60),
    );
    let first = replay(&fx.captures[start..=start], &warm_up, |_| {}).expect("replay");
    assert!(first[0].is_fix(), "{}", first[0].describe());

    let session = raw_session(&endpoint);
    let flooders: Vec<DroneId> = (0..20)
        .map(|i| DroneId::new(format!("flooder-{i}")).expect("id"))
        .collect();
    // The coordinator grants the flooders 0.5 Hz, the steady drone 1 Hz; the flooders ignore
    // theirs.
    let mut grants: Vec<(DroneId, f32)> = flooders.iter().map(|d| (d.clone(), 0.5)).collect();
    grants.push((DroneId::new("steady").expect("id"), 1.0));
    let done = AtomicBool::new(false);
    let config = agent_config(
        "steady",
        &endpoint,
        Pacing::Rate(1.0),
        Duration::from_secs(2),
    );
    let frames = &fx.captures[start + 1..=start + FRAMES];
    let (rows, counts) = std::thread::scope(|scope| {
        scope.spawn(|| grant_rates(&session, &grants, &worker, &done));
        let floods: Vec<_> = flooders
            .iter()
            .map(|d| scope.spawn(|| flood(&session, d, &done)))
            .collect();
        std::thread::sleep(Duration::from_secs(1));
        let rows = replay(frames, &config, |row| eprintln!("{}", row.describe()));
        done.store(true, Ordering::SeqCst);
        let counts: Vec<FloodCount> = floods
            .into_iter()
            .map(|f| f.join().expect("flooder"))
            .collect();
        (rows.expect("replay"), counts)
    });
    let total = |f: fn(&FloodCount) -> usize| counts.iter().map(f).sum::<usize>();
    eprintln!(
        "flooders: {} sent, {} served by the engine, {} over their grant, {} refused, {} unanswered",
        total(|c| c.sent),
        total(|c| c.fixes),
        total(|c| c.over_rate),
        total(|c| c.refused),
        total(|c| c.unanswered)
    );
    assert_eq!(
        total(|c| c.unanswered),
        0,
        "every flooder query ends with an answer"
    );
    assert!(
        total(|c| c.over_rate) > 0,
        "the flooders' grants are enforced"
    );
    assert_eq!(rows.len(), FRAMES, "one row per frame");
    let fixed = rows
        .iter()
        .filter(|r| r.error_m().is_some_and(|e| e < LOCALIZED_THRESHOLD_M))
        .count();
    assert_eq!(
        fixed,
        rows.iter().filter(|r| r.is_fix()).count(),
        "no wrong fix"
    );
    assert!(
        fixed * 10 >= FRAMES * 9,
        "{fixed}/{FRAMES} frames of the 1 Hz drone fixed under the flood"
    );
    drop(session);
    server.shutdown();
}

#[test]
fn a_drone_that_jumps_mid_flight_keeps_being_answered() {
    let _serial = serial();
    let fx = fixture();
    // The flight, then another one elsewhere over the map, flown as one at 1 Hz: at the
    // jump the edge's prior from the track is wrong, and the frames after it must still be
    // answered in time (the engine test of the tracker's fallback checks the search itself).
    let dir = tempfile::tempdir().expect("temp dir");
    let (other_sims, other) = sample_flight(dir.path(), 8, 17).expect("render the second flight");
    let jump = 8;
    let captures: Vec<Capture> = fx.captures[..jump].iter().chain(&other).cloned().collect();
    let sims: Vec<&SimPhoto> = fx.sims[..jump].iter().chain(&other_sims).collect();
    let endpoint = free_loopback_endpoint().expect("port");
    let server = start_edge(&endpoint, "edge-jump");
    let config = agent_config(
        "jumper",
        &endpoint,
        Pacing::Rate(1.0),
        Duration::from_secs(2),
    );
    let rows = replay(&captures, &config, |row| eprintln!("{}", row.describe())).expect("replay");
    assert_eq!(rows.len(), captures.len(), "one row per frame");
    for (row, sim) in rows.iter().zip(&sims) {
        if let Some(e) = row.error_m() {
            assert!(
                e < LOCALIZED_THRESHOLD_M,
                "#{}: wrong fix, {e:.1} m off",
                row.seq
            );
        }
        assert!(
            !is_link_failure(row),
            "#{}: every frame answered in time, got {:?} (localizable: {})",
            row.seq,
            row.reason(),
            sim.localizable
        );
    }
    let after: Vec<_> = rows[jump..]
        .iter()
        .zip(&sims[jump..])
        .filter(|(_, s)| s.localizable)
        .collect();
    let fixed = after.iter().filter(|(r, _)| r.error_m().is_some()).count();
    assert!(
        fixed + 1 >= after.len(),
        "after the jump {fixed} of {} localizable frames fixed",
        after.len()
    );
    server.shutdown();
}
