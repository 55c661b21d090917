//! The operator's web view end to end: a 3-drone `loadtest` run (router, two worker
//! processes, the coordinator) feeds the view, which follows the site over Zenoh as an
//! operator; Chromium (headless, driven over the DevTools protocol) shows the live page; the
//! GeoJSON and the metrics are parsed with maintained parsers and checked against the load
//! run's JSON summary. The screenshot is written to `target/tmp/operator-web/operator.png`.

use std::collections::BTreeMap;
use std::ffi::OsStr;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use headless_chrome::protocol::cdp::Page::CaptureScreenshotFormatOption;
use headless_chrome::{Browser, LaunchOptions, Tab};
use image::{GrayImage, Luma};
use serde_json::Value;
use tests::{client_options, repo_root, sample_map};
use wildfix_edge::operator::{basemap::Basemap, http, Follower, View};
use wildfix_engine::map::{Map, MapSpec};
use wildfix_geo::UnixMicros;
use wildfix_net::free_loopback_endpoint;
use wildfix_protocol::{decode_fix, encode, keys, FixStatus, Frame};
use zenoh::Wait;

const DRONES: usize = 3;
const PROBE: &str = "probe";

#[test]
fn live_map_follows_a_three_drone_load_run() {
    let out_dir = repo_root().join("target/tmp/operator-web");
    std::fs::create_dir_all(&out_dir).expect("output folder");
    let endpoint = free_loopback_endpoint().expect("free port");

    // The view, served in-process on a free port, as `edge-server web` serves it.
    let map = Map::open(&MapSpec::path(sample_map())).expect("sample map");
    let view = View::new(Basemap::new(&map).expect("basemap"));
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    let listener = runtime
        .block_on(tokio::net::TcpListener::bind("127.0.0.1:0"))
        .expect("listen");
    let addr = listener.local_addr().expect("address");
    let app = http::router(view.clone());
    runtime.spawn(async move { axum::serve(listener, app).await });

    let work = tempfile::tempdir().expect("temp dir");
    let mut load = LoadRun::start(&endpoint, work.path());
    // Joined as soon as the router is up: the workers still load their maps then, so the view
    // sees every answer of the run.
    let session = retry(Duration::from_secs(60), || {
        client_options(&endpoint).open().ok()
    })
    .expect("the load run's router never came up");
    let follower = Follower::start(session, view).expect("follow the site");
    load.start_flying();

    let browser = Browser::new(
        LaunchOptions::default_builder()
            .path(Some(PathBuf::from("/usr/bin/chromium")))
            .headless(true)
            // Chromium refuses its sandbox as root (CI containers).
            .sandbox(false)
            .window_size(Some((1280, 800)))
            .idle_browser_timeout(Duration::from_secs(600))
            .args(vec![OsStr::new("--disable-dev-shm-usage")])
            .build()
            .expect("launch options"),
    )
    .expect("Chromium starts (scripts/setup-system-tests.sh installs it)");
    let tab = browser.new_tab().expect("tab");
    tab.navigate_to(&format!("http://{addr}/"))
        .and_then(|t| t.wait_until_navigated())
        .expect("page loads");

    // Every drone of the run on the map, each with its track.
    let markers = "document.querySelectorAll('path.wf-drone').length";
    retry(Duration::from_secs(240), || {
        (number(&tab, markers) == DRONES as f64).then_some(())
    })
    .unwrap_or_else(|| panic!("{} drone markers, want {DRONES}", number(&tab, markers)));
    // A drawn line has segments (Leaflet draws an empty one as "M0 0").
    let tracks = "[...document.querySelectorAll('path.wf-track')].filter(p => (p.getAttribute('d') || '').includes('L')).length";
    // A frame no map can place: its no-fix appears on the page with the engine's reason
    // (sent while the run is on, so the site is still up).
    let reason = send_probe(&endpoint);
    let first = "document.querySelector('path.wf-drone-d000').getAttribute('d')";
    let before = string(&tab, first);
    // A marker moves when its drone's next fix arrives.
    retry(Duration::from_secs(60), || {
        (string(&tab, first) != before).then_some(())
    })
    .expect("d000's marker never moved");
    retry(Duration::from_secs(30), || {
        (number(&tab, tracks) >= DRONES as f64).then_some(())
    })
    .expect("a track per drone");
    // The panel lists the workers that answer and the drones with their worker.
    let rows = "document.querySelectorAll('#drones tbody tr').length";
    retry(Duration::from_secs(10), || {
        (number(&tab, rows) >= DRONES as f64).then_some(())
    })
    .expect("drone rows in the panel");
    assert!(
        number(
            &tab,
            "document.querySelectorAll('#workers tbody tr').length"
        ) >= 1.0
    );

    let listed = format!(
        "[...document.querySelectorAll('#nofixes li[data-drone=\"{PROBE}\"]')].map(li => li.textContent).join('|')"
    );
    retry(Duration::from_secs(20), || {
        string(&tab, &listed).contains(&reason).then_some(())
    })
    .unwrap_or_else(|| panic!("no-fix '{reason}' not shown: {}", string(&tab, &listed)));
    let png = tab
        .capture_screenshot(CaptureScreenshotFormatOption::Png, None, None, true)
        .expect("screenshot");
    std::fs::write(out_dir.join("operator.png"), &png).expect("write screenshot");

    let summary = load.finish();
    // The last answers may still be on their way.
    let mut checked = Err(String::new());
    for _ in 0..50 {
        checked = check_metrics(&get(addr, "/metrics"), &summary);
        if checked.is_ok() {
            break;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    checked.unwrap_or_else(|e| panic!("{e}"));
    drop(follower);

    check_geojson(&get(addr, "/api/fleet.geojson"));
    std::fs::write(
        out_dir.join("fleet.geojson"),
        get(addr, "/api/fleet.geojson"),
    )
    .expect("write");
}

/// The GeoJSON validates as RFC 7946: a Point per drone at its last fix and a LineString per
/// track, positions lon,lat over the sample map (lat ~60.40, lon ~22.46: never swapped), any
/// polygon's outer ring counter-clockwise.
fn check_geojson(text: &str) {
    let parsed: geojson::GeoJson = text.parse().expect("GeoJSON parses");
    let geojson::GeoJson::FeatureCollection(fc) = parsed else {
        panic!("not a FeatureCollection: {text}");
    };
    let (mut points, mut lines) = (Vec::new(), 0);
    for f in &fc.features {
        let drone = f
            .property("drone")
            .and_then(Value::as_str)
            .expect("drone")
            .to_owned();
        let geometry = f.geometry.as_ref().expect("geometry");
        let positions: Vec<Vec<f64>> = match &geometry.value {
            geojson::Value::Point(p) => {
                points.push(drone.clone());
                assert!(f.property("error_m").and_then(Value::as_f64).is_some());
                assert!(f.property("age_s").and_then(Value::as_f64).is_some());
                assert!(f.property("worker").and_then(Value::as_str).is_some());
                vec![p.clone()]
            }
            geojson::Value::LineString(l) => {
                lines += 1;
                assert!(l.len() >= 2);
                l.clone()
            }
            geojson::Value::Polygon(rings) => {
                assert!(signed_area(&rings[0]) > 0.0, "outer ring clockwise");
                rings.concat()
            }
            other => panic!("unexpected geometry {other:?}"),
        };
        for p in positions {
            assert!(
                (22.4..22.5).contains(&p[0]) && (60.39..60.41).contains(&p[1]),
                "{drone}: {p:?} is not lon,lat over the sample map"
            );
        }
    }
    points.sort();
    assert_eq!(points, ["d000", "d001", "d002"], "the probe never fixed");
    assert_eq!(lines, DRONES);
}

/// Twice the signed area of a ring (positive: counter-clockwise).
fn signed_area(ring: &[Vec<f64>]) -> f64 {
    ring.windows(2)
        .map(|w| w[0][0] * w[1][1] - w[1][0] * w[0][1])
        .sum()
}

/// `/metrics` parses as Prometheus text and its counters of the load run's drones match the
/// run's JSON summary. Frames a drone gave up on (its timeout) may still have been answered
/// and counted by the edge: those are the only slack.
fn check_metrics(text: &str, summary: &Value) -> Result<(), String> {
    let lines = text.lines().map(|l| Ok(l.to_owned()));
    let scrape = prometheus_parse::Scrape::parse(lines).expect("Prometheus text parses");
    let mut totals: BTreeMap<String, f64> = BTreeMap::new();
    for s in &scrape.samples {
        let drone = s.labels.get("drone").unwrap_or_default();
        if !drone.starts_with('d') {
            continue;
        }
        assert!(s.metric.starts_with("wildfix_"), "{}", s.metric);
        if let prometheus_parse::Value::Counter(v) | prometheus_parse::Value::Untyped(v) = s.value {
            *totals.entry(s.metric.clone()).or_default() += v;
        }
    }
    let n = |k: &str| {
        summary[k]
            .as_f64()
            .unwrap_or_else(|| panic!("{k} in {summary}"))
    };
    let got = |k: &str| totals.get(k).copied().unwrap_or(0.0);
    let slack = n("link_no_fix");
    let within = |name: &str, got: f64, low: f64| {
        if (low..=low + slack).contains(&got) {
            Ok(())
        } else {
            Err(format!(
                "{name}: {got} not in [{low}, {}]; summary {summary}; metrics:\n{text}",
                low + slack
            ))
        }
    };
    within(
        "wildfix_frames_total",
        got("wildfix_frames_total"),
        n("frames_sent") - slack,
    )?;
    within(
        "wildfix_fixes_total",
        got("wildfix_fixes_total"),
        n("fixes"),
    )?;
    within(
        "wildfix_drops_total",
        got("wildfix_drops_total"),
        n("edge_dropped"),
    )?;
    within(
        "wildfix_no_fixes_total",
        got("wildfix_no_fixes_total") + slack,
        n("no_fix"),
    )?;
    assert!(n("fixes") >= 1.0, "{summary}");
    assert!(text.contains("wildfix_engine_seconds_bucket{"), "{text}");
    assert!(text.contains("wildfix_queue_depth{worker="), "{text}");
    Ok(())
}

/// The loadtest child and its stdout.
struct LoadRun {
    child: Child,
    lines: std::sync::mpsc::Receiver<String>,
}

impl LoadRun {
    fn start(endpoint: &str, work: &std::path::Path) -> Self {
        let mut child = Command::new(env!("CARGO_BIN_EXE_loadtest"))
            .args([
                "--drones",
                &DRONES.to_string(),
                "--workers",
                "2",
                "--rate",
                "1",
            ])
            .args(["--seconds", "45", "--router", endpoint, "--wait-for-start"])
            .arg("--work-dir")
            .arg(work)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .expect("loadtest starts");
        let stdout = child.stdout.take().expect("stdout");
        let (tx, lines) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                println!("loadtest: {line}");
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Self { child, lines }
    }

    /// Starts the flight once the site is up. The view's subscriptions reach the router
    /// within milliseconds of their declaration; a second's margin lets every worker's first
    /// answer find them.
    fn start_flying(&mut self) {
        let up = self
            .lines
            .iter()
            .any(|line| line.starts_with("waiting for a line on stdin"));
        assert!(up, "the load run ended before its site was up");
        std::thread::sleep(Duration::from_secs(1));
        let mut stdin = self.child.stdin.take().expect("stdin");
        writeln!(stdin, "go").expect("start the flight");
    }

    /// Waits for the run's end; its JSON summary.
    fn finish(&mut self) -> Value {
        let status = self.child.wait().expect("loadtest ends");
        let last = self.lines.iter().last().unwrap_or_default();
        assert!(status.success(), "loadtest failed: {last}");
        serde_json::from_str(&last).unwrap_or_else(|e| panic!("summary ({e}): {last}"))
    }
}

impl Drop for LoadRun {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Sends one featureless frame as drone `probe` through the site; the reason of its no-fix.
fn send_probe(endpoint: &str) -> String {
    let session = client_options(endpoint).open().expect("probe session");
    let mut jpeg = Vec::new();
    GrayImage::from_pixel(640, 480, Luma([128]))
        .write_to(
            &mut std::io::Cursor::new(&mut jpeg),
            image::ImageFormat::Jpeg,
        )
        .expect("encode");
    let frame = Frame {
        capture_time_us: UnixMicros::now().0,
        ..tests::nadir_frame(PROBE, 1, (640, 480), jpeg)
    };
    let replies = session
        .get(keys::frame(&frame.drone_id))
        .payload(encode(&frame).expect("encode frame"))
        .timeout(Duration::from_secs(30))
        .wait()
        .expect("query");
    let reply = replies.recv().expect("an answer");
    let fix = decode_fix(&reply.result().expect("a fix").payload().to_bytes()).expect("decode");
    session.close().wait().expect("close");
    match fix.status {
        FixStatus::NoFix { reason, .. } => reason,
        FixStatus::Dropped { reason } => format!("dropped: {}", reason.as_str()),
        FixStatus::Fix(p) => panic!("a featureless frame was fixed at {:?}", p.point),
    }
}

/// Polls `f` every 200 ms until it gives a value or `patience` runs out.
fn retry<T>(patience: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let start = Instant::now();
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if start.elapsed() > patience {
            return None;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

fn evaluate(tab: &Arc<Tab>, js: &str) -> Value {
    tab.evaluate(js, false)
        .ok()
        .and_then(|r| r.value)
        .unwrap_or(Value::Null)
}

fn number(tab: &Arc<Tab>, js: &str) -> f64 {
    evaluate(tab, js).as_f64().unwrap_or(-1.0)
}

fn string(tab: &Arc<Tab>, js: &str) -> String {
    evaluate(tab, js).as_str().unwrap_or_default().to_owned()
}

/// One HTTP/1.1 GET; the body of a 200.
fn get(addr: SocketAddr, path: &str) -> String {
    let mut stream = TcpStream::connect(addr).expect("connect");
    write!(
        stream,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )
    .expect("send");
    let mut response = String::new();
    stream.read_to_string(&mut response).expect("read");
    let (head, body) = response.split_once("\r\n\r\n").expect("HTTP response");
    assert!(head.starts_with("HTTP/1.1 200"), "{path}: {head}");
    body.to_owned()
}
