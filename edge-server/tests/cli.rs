//! The `edge-server` binary as users run it: `serve` as systemd and log collectors see the
//! process (`READY=1` on the notify socket once the map is loaded, JSON log lines without
//! colour codes with `--log-format json`, `STOPPING=1` and a clean exit on SIGTERM), and the
//! tracks `localize` writes for GIS tools.

use std::io::Read;
use std::os::unix::net::UnixDatagram;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The next datagram on `socket` as text, waiting at most `patience`.
fn next_state(socket: &UnixDatagram, patience: Duration) -> String {
    socket.set_read_timeout(Some(patience)).unwrap();
    let mut buf = [0u8; 512];
    let n = socket.recv(&mut buf).expect("a state on the notify socket");
    String::from_utf8_lossy(&buf[..n]).into_owned()
}

#[test]
fn serve_tells_systemd_when_ready_and_logs_json() {
    let dir = tempfile::tempdir().unwrap();
    let notify = dir.path().join("notify.sock");
    let socket = UnixDatagram::bind(&notify).unwrap();
    let map = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/sample/map/map.csv");
    let started = Instant::now();
    let mut child = Command::new(env!("CARGO_BIN_EXE_edge-server"))
        .args(["serve", "--map"])
        .arg(&map)
        .args(["--listen", "tcp/127.0.0.1:0", "--worker-id", "ops-test"])
        .args(["--log-format", "json"])
        .env("NOTIFY_SOCKET", &notify)
        .env("RUST_LOG", "info")
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Read while it runs: a full pipe would block its logging.
    let mut pipe = child.stderr.take().unwrap();
    let stderr = std::thread::spawn(move || {
        let mut text = String::new();
        pipe.read_to_string(&mut text).map(|_| text)
    });

    // Building the sample map's features takes seconds; a debug build on a busy machine more.
    let ready = next_state(&socket, Duration::from_secs(300));
    assert!(ready.contains("READY=1"), "{ready:?}");
    eprintln!("ready after {:.1} s", started.elapsed().as_secs_f64());

    // SAFETY: kill(2) on the child's pid, which we own and have not waited for yet.
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGTERM) }, 0);
    let stopping = next_state(&socket, Duration::from_secs(30));
    assert!(stopping.contains("STOPPING=1"), "{stopping:?}");
    let status = child.wait().unwrap();
    assert!(status.success(), "{status}");

    let stderr = stderr.join().unwrap().unwrap();
    assert!(!stderr.contains('\u{1b}'), "no colour codes off a terminal");
    let lines: Vec<&str> = stderr.lines().filter(|l| !l.trim().is_empty()).collect();
    assert!(!lines.is_empty(), "RUST_LOG=info logs something");
    for line in lines {
        let event: serde_json::Value =
            serde_json::from_str(line).unwrap_or_else(|e| panic!("not JSON ({e}): {line}"));
        assert!(
            event["level"].is_string() && event["fields"].is_object(),
            "{line}"
        );
    }
}

#[test]
fn localize_writes_the_tracks_users_open() {
    let dir = tempfile::tempdir().unwrap();
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = |name: &str| dir.path().join(name);
    let status = Command::new(env!("CARGO_BIN_EXE_edge-server"))
        .arg("localize")
        .arg("--map")
        .arg(repo.join("data/sample/map/map.csv"))
        .arg("--photos")
        .arg(repo.join("data/sample/real/photo_metadata.csv"))
        .arg("--out")
        .arg(out("results.csv"))
        .arg("--geojson")
        .arg(out("track.geojson"))
        .arg("--kml")
        .arg(out("track.kml"))
        .arg("--gpx")
        .arg(out("track.gpx"))
        .stdout(Stdio::null())
        .status()
        .unwrap();
    assert!(status.success());

    // The two real photos are fixed within metres of their truth: the GeoJSON says so.
    let geojson: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out("track.geojson")).unwrap()).unwrap();
    let features = geojson["features"].as_array().unwrap();
    let points: Vec<&serde_json::Value> = features
        .iter()
        .filter(|f| f["geometry"]["type"] == "Point")
        .collect();
    assert_eq!(points.len(), 2, "{geojson:#}");
    for p in &points {
        let lon = p["geometry"]["coordinates"][0].as_f64().unwrap();
        let lat = p["geometry"]["coordinates"][1].as_f64().unwrap();
        assert!(
            (22.4..22.5).contains(&lon) && (60.4..60.41).contains(&lat),
            "lon, lat: {p}"
        );
        assert!(p["properties"]["error_m"].as_f64().unwrap() < 20.0, "{p}");
    }
    assert!(features
        .iter()
        .any(|f| f["geometry"]["type"] == "LineString"));

    // KML and GPX hold the same two positions (checked as text: both are plain XML).
    let kml = std::fs::read_to_string(out("track.kml")).unwrap();
    let gpx = std::fs::read_to_string(out("track.gpx")).unwrap();
    assert!(
        kml.starts_with("<?xml") && kml.contains("<kml xmlns=\"http://www.opengis.net/kml/2.2\">")
    );
    assert!(gpx.contains("<gpx version=\"1.1\""));
    for p in &points {
        let lon = p["geometry"]["coordinates"][0].as_f64().unwrap();
        let lat = p["geometry"]["coordinates"][1].as_f64().unwrap();
        assert!(kml.contains(&format!("<coordinates>{lon:.7},{lat:.7},0</coordinates>")));
        assert!(gpx.contains(&format!("<trkpt lat=\"{lat:.7}\" lon=\"{lon:.7}\">")));
    }
}
