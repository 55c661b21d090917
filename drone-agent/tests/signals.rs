//! The real `drone-agent` binary against an in-process fake edge (a Zenoh queryable that
//! answers every frame with a no-fix after a delay, so frames are in flight when the signal
//! comes): SIGTERM mid-replay ends the run with exit status 0 and a CSV holding exactly one
//! complete row per frame, written while the run went on; a photo CSV naming a file outside
//! its folder is refused.

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use wildfix_dataset::HEADER;
use wildfix_net::{free_loopback_endpoint, ZenohOptions};
use wildfix_protocol::{
    decode_frame, encode, keys, Fix, FixStatus, LatencyBreakdown, NoFixCode, WorkerId,
};
use zenoh::Wait;

const FRAMES: usize = 40;
const FAKE_REASON: &str = "fake edge: no match";

/// A child process killed on drop (by its own handle) if it is still running.
struct Agent(Child);

impl Drop for Agent {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// A WildNav dataset of `FRAMES` small textured photos in `dir`; its metadata file.
fn dataset(dir: &Path) -> PathBuf {
    let mut csv = String::from("Filename,Latitude,Longitude,Altitude\n");
    for i in 0..FRAMES {
        let img = image::GrayImage::from_fn(160, 120, |x, y| {
            image::Luma([((x * 7 + y * 13 + i as u32 * 31) % 251) as u8])
        });
        let name = format!("f{i:03}.jpg");
        img.save(dir.join(&name)).expect("write photo");
        csv.push_str(&format!("{name},60.4,22.46,120\n"));
    }
    let path = dir.join("photo_metadata.csv");
    std::fs::write(&path, csv).expect("write metadata");
    path
}

/// Listens on `endpoint`, shows a worker token and answers each frame after `delay`; the
/// sequence numbers it was sent.
fn fake_edge(endpoint: &str, delay: Duration) -> (zenoh::Session, Arc<Mutex<Vec<u64>>>) {
    let session = ZenohOptions {
        listen: vec![endpoint.to_owned()],
        ..ZenohOptions::default()
    }
    .open()
    .expect("edge session");
    let worker = WorkerId::new("fake-edge").expect("worker id");
    let token = session
        .liveliness()
        .declare_token(keys::edge(&worker))
        .wait()
        .expect("token");
    let queries = session
        .declare_queryable(keys::ALL_FRAMES)
        .wait()
        .expect("queryable");
    let received = Arc::new(Mutex::new(Vec::new()));
    let seen = received.clone();
    std::thread::spawn(move || {
        let _token = token;
        while let Ok(query) = queries.recv() {
            let Some(frame) = query
                .payload()
                .and_then(|p| decode_frame(&p.to_bytes()).ok())
            else {
                continue;
            };
            seen.lock().unwrap().push(frame.seq);
            std::thread::spawn(move || {
                std::thread::sleep(delay);
                let fix = Fix {
                    drone_id: frame.drone_id,
                    seq: frame.seq,
                    worker_id: WorkerId::new("w1").expect("id"),
                    status: FixStatus::NoFix {
                        code: NoFixCode::TooFewInliers,
                        reason: FAKE_REASON.into(),
                    },
                    latency: LatencyBreakdown::default(),
                };
                let _ = query
                    .reply(query.key_expr().clone(), encode(&fix).expect("encode"))
                    .wait();
            });
        }
    });
    (session, received)
}

fn agent(args: &[&str]) -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_drone-agent"));
    cmd.args(args).stdout(Stdio::null()).stderr(Stdio::piped());
    cmd
}

fn data_lines(csv: &Path) -> usize {
    std::fs::read_to_string(csv)
        .map(|t| t.lines().count().saturating_sub(1))
        .unwrap_or(0)
}

#[test]
fn sigterm_mid_replay_leaves_one_row_per_frame() {
    let dir = tempfile::tempdir().expect("dir");
    let metadata = dataset(dir.path());
    let endpoint = free_loopback_endpoint().expect("port");
    let (_edge, received) = fake_edge(&endpoint, Duration::from_millis(400));
    let out = dir.path().join("fixes.csv");
    let track = dir.path().join("track.geojson");
    let child = agent(&[
        "replay",
        "--id",
        "sig1",
        "--connect",
        &endpoint,
        "--rate",
        "5",
    ])
    .arg("--photos")
    .arg(&metadata)
    .arg("--out")
    .arg(&out)
    .arg("--track-out")
    .arg(&track)
    .spawn()
    .expect("start drone-agent");
    let mut agent = Agent(child);

    // Rows reach the file while the run goes on, not only at its end.
    let deadline = Instant::now() + Duration::from_secs(60);
    while data_lines(&out) < 3 {
        assert!(Instant::now() < deadline, "no rows written during the run");
        assert!(
            agent.0.try_wait().expect("wait").is_none(),
            "the agent ended before the signal"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let status = Command::new("kill")
        .args(["-TERM", &agent.0.id().to_string()])
        .status()
        .expect("kill");
    assert!(status.success());
    let deadline = Instant::now() + Duration::from_secs(20);
    let exit = loop {
        if let Some(exit) = agent.0.try_wait().expect("wait") {
            break exit;
        }
        assert!(
            Instant::now() < deadline,
            "the agent did not end after SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    let stderr = std::io::read_to_string(agent.0.stderr.take().expect("stderr")).unwrap();
    assert!(exit.success(), "exit {exit:?}: {stderr}");

    let text = std::fs::read_to_string(&out).expect("csv");
    assert!(text.ends_with('\n'), "no truncated last line");
    let mut reader = csv::Reader::from_reader(text.as_bytes());
    assert_eq!(
        reader.headers().expect("header").iter().collect::<Vec<_>>(),
        HEADER
    );
    // Strict reader: a short or long line is an error.
    let rows: Vec<csv::StringRecord> = reader
        .records()
        .collect::<Result<_, _>>()
        .expect("complete rows");
    let names: Vec<&str> = rows.iter().map(|r| &r[0]).collect();
    let unique: HashSet<&str> = names.iter().copied().collect();
    assert_eq!(unique.len(), names.len(), "each frame once: {names:?}");
    assert!(
        rows.len() < FRAMES,
        "stopped early, not after all {FRAMES} frames"
    );
    // The frames captured before the signal, in order of capture, and no others.
    let expected: HashSet<String> = (0..rows.len()).map(|i| format!("f{i:03}.jpg")).collect();
    assert_eq!(
        unique,
        expected.iter().map(String::as_str).collect::<HashSet<_>>()
    );
    // Every frame the edge got was answered before the exit, and is a row with its answer.
    let sent = received.lock().unwrap().clone();
    let answered = rows.iter().filter(|r| text_has(r, FAKE_REASON)).count();
    assert_eq!(answered, sent.len(), "frames sent {sent:?}: {text}");
    let others: Vec<&csv::StringRecord> =
        rows.iter().filter(|r| !text_has(r, FAKE_REASON)).collect();
    assert!(
        others
            .iter()
            .all(|r| text_has(r, "dropped: queue full") || text_has(r, "interrupted")),
        "{others:?}"
    );
    // The track has every row too: no fix, so no geometry, each with its reason.
    let track: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&track).expect("track")).expect("GeoJSON");
    let features = track["features"].as_array().expect("features");
    assert_eq!(features.len(), rows.len());
    assert!(features
        .iter()
        .all(|f| f["geometry"].is_null() && f["properties"]["reason"].is_string()));
}

fn text_has(record: &csv::StringRecord, what: &str) -> bool {
    record.iter().any(|f| f.contains(what))
}

#[test]
fn a_photo_csv_pointing_outside_its_folder_is_refused() {
    let dir = tempfile::tempdir().expect("dir");
    let images = dir.path().join("images");
    std::fs::create_dir(&images).expect("images");
    std::fs::write(dir.path().join("x.jpg"), b"outside").expect("outside file");
    let metadata = images.join("photo_metadata.csv");
    std::fs::write(&metadata, "Filename,Altitude\n../x.jpg,120\n").expect("metadata");
    let out = dir.path().join("fixes.csv");
    let run = |extra: &[&str]| {
        agent(&["replay", "--id", "p1", "--connect", "tcp/127.0.0.1:9"])
            .arg("--photos")
            .arg(&metadata)
            .arg("--out")
            .arg(&out)
            .args(extra)
            .output()
            .expect("run drone-agent")
    };
    let refused = run(&[]);
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(!refused.status.success(), "{stderr}");
    assert!(
        stderr.contains("row 1") && stderr.contains("../x.jpg") && stderr.contains("refused"),
        "{stderr}"
    );
    assert!(!out.exists(), "refused before any frame");
}
