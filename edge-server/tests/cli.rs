//! The `edge-server` binary as users run it: `serve` as systemd and log collectors see the
//! process (`READY=1` on the notify socket once the map is loaded, JSON log lines without
//! colour codes with `--log-format json`, `STOPPING=1` and a clean exit on SIGTERM), and the
//! tracks `localize` writes for GIS tools.

use std::io::Read;
use std::os::unix::net::UnixDatagram;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use wildfix_engine::localizability::LocalizabilityParams;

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

    // KML and GPX, read with the georust parsers, hold the same two positions in order.
    let want: Vec<(f64, f64)> = points
        .iter()
        .map(|p| {
            let c = &p["geometry"]["coordinates"];
            (c[0].as_f64().unwrap(), c[1].as_f64().unwrap())
        })
        .collect();
    let kml: kml::Kml = std::fs::read_to_string(out("track.kml"))
        .unwrap()
        .parse()
        .expect("KML parses");
    let mut placemarks = Vec::new();
    kml_points(&kml, &mut placemarks);
    let close = |got: &[(f64, f64)]| {
        got.len() == want.len()
            && got
                .iter()
                .zip(&want)
                .all(|(a, b)| (a.0 - b.0).abs() < 1e-6 && (a.1 - b.1).abs() < 1e-6)
    };
    assert!(close(&placemarks), "KML {placemarks:?} vs {want:?}");
    let gpx = gpx::read(std::fs::File::open(out("track.gpx")).unwrap()).expect("GPX parses");
    assert_eq!(gpx.version, gpx::GpxVersion::Gpx11);
    let trkpts: Vec<(f64, f64)> = gpx
        .tracks
        .iter()
        .flat_map(|t| &t.segments)
        .flat_map(|s| &s.points)
        .map(|w| (w.point().x(), w.point().y()))
        .collect();
    assert!(close(&trkpts), "GPX {trkpts:?} vs {want:?}");
}

/// The (lon, lat) of every Placemark Point in a KML tree, in document order.
fn kml_points(node: &kml::Kml, out: &mut Vec<(f64, f64)>) {
    match node {
        kml::Kml::KmlDocument(d) => d.elements.iter().for_each(|e| kml_points(e, out)),
        kml::Kml::Document { elements, .. } | kml::Kml::Folder { elements, .. } => {
            elements.iter().for_each(|e| kml_points(e, out))
        }
        kml::Kml::Placemark(p) => {
            if let Some(kml::types::Geometry::Point(pt)) = &p.geometry {
                out.push((pt.coord.x, pt.coord.y));
            }
        }
        _ => {}
    }
}

/// The numbers after each of `keys` in `line` (`... west 22.46 south 60.40 ...`).
fn numbers_after(line: &str, keys: &[&str]) -> Vec<f64> {
    let words: Vec<&str> = line.split_whitespace().collect();
    keys.iter()
        .map(|k| {
            let i = words
                .iter()
                .position(|w| w == k)
                .unwrap_or_else(|| panic!("{k} in {line}"));
            words[i + 1].parse().unwrap()
        })
        .collect()
}

#[test]
fn build_map_writes_a_localizability_layer_gdal_reads() {
    let dir = tempfile::tempdir().unwrap();
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let python = repo.join(".cache/venv-tests/bin/python");
    assert!(
        python.exists(),
        "{} is missing: run scripts/setup-python-tests.sh (rasterio)",
        python.display()
    );
    let output = Command::new(env!("CARGO_BIN_EXE_edge-server"))
        .arg("build-map")
        .arg("--map")
        .arg(repo.join("data/sample/map/map.csv"))
        .arg("--out")
        .arg(dir.path().join("map.wfx"))
        .output()
        .unwrap();
    let stdout = String::from_utf8(output.stdout).unwrap();
    assert!(
        output.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&output.stderr)
    );
    let tif = dir.path().join("map.localizability.tif");
    let geojson = dir.path().join("map.low-confidence.geojson");
    assert!(tif.exists() && geojson.exists(), "{stdout}");

    // What the engine computed, as build-map printed it.
    let line = |start: &str| {
        stdout
            .lines()
            .find(|l| l.starts_with(start))
            .unwrap_or_else(|| panic!("no `{start}` line in {stdout}"))
    };
    let summary = line("localizability: ");
    let [cols, rows]: [usize; 2] = summary["localizability: ".len()..]
        .split(" cells")
        .next()
        .unwrap()
        .split(" x ")
        .map(|n| n.parse().unwrap())
        .collect::<Vec<_>>()
        .try_into()
        .unwrap();
    // "... cells of 50.0 m: 20 good, 3 fair, 9 poor, 52 no imagery"
    let counts: Vec<usize> = ["good", "fair", "poor", "no imagery"]
        .iter()
        .map(|class| {
            let (before, _) = summary.split_once(&format!(" {class}")).unwrap();
            before.rsplit([' ', ':']).next().unwrap().parse().unwrap()
        })
        .collect();
    assert_eq!(counts.iter().sum::<usize>(), cols * rows, "{summary}");
    let bounds = numbers_after(
        line("localizability grid:"),
        &["west", "south", "east", "north"],
    );

    // GDAL (through rasterio) reads the georeference and the values.
    let script = r#"
import json, sys, rasterio
with rasterio.open(sys.argv[1]) as ds:
    b = ds.bounds
    print(json.dumps({
        "width": ds.width, "height": ds.height, "epsg": ds.crs.to_epsg(),
        "bounds": [b.left, b.bottom, b.right, b.top], "transform": list(ds.transform)[:6],
        "nodata": ds.nodata, "dtype": ds.dtypes[0], "values": ds.read(1).tolist(),
    }))
"#;
    let gdal = Command::new(&python)
        .args(["-c", script])
        .arg(&tif)
        .output()
        .unwrap();
    assert!(
        gdal.status.success(),
        "{}",
        String::from_utf8_lossy(&gdal.stderr)
    );
    let ds: serde_json::Value = serde_json::from_slice(&gdal.stdout).unwrap();
    assert_eq!(
        (ds["width"].as_u64(), ds["height"].as_u64()),
        (Some(cols as u64), Some(rows as u64))
    );
    assert_eq!(ds["epsg"], 4326);
    assert_eq!(
        (ds["dtype"].as_str(), ds["nodata"].as_f64()),
        (Some("float32"), Some(-1.0))
    );
    let got: Vec<f64> = ds["bounds"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    for (g, want) in got.iter().zip(&bounds) {
        assert!(
            (g - want).abs() < 1e-7,
            "rasterio bounds {got:?}, engine {bounds:?}"
        );
    }
    let t: Vec<f64> = ds["transform"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let (west, south, east, north) = (bounds[0], bounds[1], bounds[2], bounds[3]);
    let want = [
        (east - west) / cols as f64,
        0.0,
        west,
        0.0,
        -(north - south) / rows as f64,
        north,
    ];
    for (g, w) in t.iter().zip(want) {
        assert!((g - w).abs() < 1e-9, "transform {t:?}, expected {want:?}");
    }
    let values: Vec<Vec<f64>> = serde_json::from_value(ds["values"].clone()).unwrap();
    let flat: Vec<f64> = values.concat();
    // The classes' score bars (build-map rates with the defaults); -1 where no imagery.
    let bars = LocalizabilityParams::default();
    let (good, fair) = (f64::from(bars.good_score), f64::from(bars.fair_score));
    let of_class = |keep: &dyn Fn(f64) -> bool| flat.iter().filter(|&&v| keep(v)).count();
    assert_eq!(of_class(&|v| v >= good), counts[0], "good");
    assert_eq!(of_class(&|v| (fair..good).contains(&v)), counts[1], "fair");
    assert_eq!(of_class(&|v| (0.0..fair).contains(&v)), counts[2], "poor");
    assert_eq!(of_class(&|v| v == -1.0), counts[3], "no imagery");

    // The GeoJSON: one counter-clockwise lon/lat square per poor cell, on the GeoTIFF's pixel.
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&geojson).unwrap()).unwrap();
    assert_eq!(v["type"], "FeatureCollection");
    let features = v["features"].as_array().unwrap();
    assert_eq!(features.len(), counts[2]);
    assert!(!features.is_empty(), "the sample map has water and fields");
    for f in features {
        let p = &f["properties"];
        assert_eq!(p["class"], "poor");
        let (col, row) = (
            p["col"].as_u64().unwrap() as usize,
            p["row"].as_u64().unwrap() as usize,
        );
        assert!(
            (values[row][col] - p["score"].as_f64().unwrap()).abs() < 1e-4,
            "{f}"
        );
        let ring: Vec<(f64, f64)> = f["geometry"]["coordinates"][0]
            .as_array()
            .unwrap()
            .iter()
            .map(|q| (q[0].as_f64().unwrap(), q[1].as_f64().unwrap()))
            .collect();
        assert_eq!((ring.len(), ring.first()), (5, ring.last()));
        for &(lon, lat) in &ring {
            assert!(
                (west - 1e-9..=east + 1e-9).contains(&lon)
                    && (south - 1e-9..=north + 1e-9).contains(&lat),
                "lon, lat {lon}, {lat} outside {bounds:?}"
            );
        }
        let area: f64 = ring
            .windows(2)
            .map(|w| w[0].0 * w[1].1 - w[1].0 * w[0].1)
            .sum();
        assert!(area > 0.0, "counter-clockwise: {f}");
        // The cell's west edge is its column's in the GeoTIFF.
        assert!((ring[0].0 - (west + col as f64 * want[0])).abs() < 1e-9);
    }
}

/// Map and terrain options users get wrong fail before any work, with a message naming the
/// option.
#[test]
fn wrong_map_and_terrain_options_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let map = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/sample/map/map.csv");
    let photos =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/sample/real/photo_metadata.csv");
    let out = dir.path().join("x");
    let run = |args: &[&std::ffi::OsStr]| {
        let o = Command::new(env!("CARGO_BIN_EXE_edge-server"))
            .args(args)
            .output()
            .unwrap();
        assert!(!o.status.success(), "{args:?} succeeded");
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let os = |s: &'static str| std::ffi::OsStr::new(s);
    let err = run(&[
        os("build-map"),
        os("--map"),
        map.as_os_str(),
        os("--bbox"),
        os("22.5,60.4,22.4"),
        os("--out"),
        out.as_os_str(),
    ]);
    assert!(err.contains("--bbox is WEST,SOUTH,EAST,NORTH"), "{err}");
    let err = run(&[
        os("build-map"),
        os("--map"),
        dir.path().join("ortho.jp2").as_os_str(),
        os("--out"),
        out.as_os_str(),
    ]);
    assert!(err.contains("not a map source"), "{err}");
    let localize = |extra: &[&std::ffi::OsStr]| {
        let mut args = vec![
            os("localize"),
            os("--map"),
            map.as_os_str(),
            os("--photos"),
            photos.as_os_str(),
            os("--out"),
            out.as_os_str(),
        ];
        args.extend_from_slice(extra);
        run(&args)
    };
    let err = localize(&[os("--altitude-ref"), os("takeoff")]);
    assert!(err.contains("needs a terrain model (--dem)"), "{err}");
    let hgt = dir.path().join("N60E022.hgt");
    std::fs::write(&hgt, vec![0u8; 1201 * 1201 * 2]).unwrap();
    let err = localize(&[
        os("--dem"),
        hgt.as_os_str(),
        os("--altitude-ref"),
        os("takeoff"),
    ]);
    assert!(err.contains("need the take-off height"), "{err}");
    let err = localize(&[
        os("--dem"),
        hgt.as_os_str(),
        os("--altitude-ref"),
        os("takeoff"),
        os("--takeoff"),
        os("10.0,10.0"),
    ]);
    assert!(err.contains("off the terrain model"), "{err}");
}

/// One HTTP/1.1 GET on `port`: the status line and the body.
fn http_get(port: u16, path: &str) -> std::io::Result<(String, Vec<u8>)> {
    use std::io::Write;
    let mut stream = std::net::TcpStream::connect(("127.0.0.1", port))?;
    write!(
        stream,
        "GET {path} HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n"
    )?;
    let mut response = Vec::new();
    stream.read_to_end(&mut response)?;
    let split = response
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .ok_or_else(|| std::io::Error::other("no HTTP head"))?;
    let head = String::from_utf8_lossy(&response[..split]).into_owned();
    Ok((head, response[split + 4..].to_vec()))
}

#[test]
fn web_serves_the_page_before_the_site_is_up_and_stops_on_sigterm() {
    let dir = tempfile::tempdir().unwrap();
    let notify = dir.path().join("notify.sock");
    let socket = UnixDatagram::bind(&notify).unwrap();
    let map = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/sample/map/map.csv");
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    // A router that is not there: the page is served all the same, the site joined later.
    let mut child = Command::new(env!("CARGO_BIN_EXE_edge-server"))
        .args(["web", "--mode", "client", "--connect", "tcp/127.0.0.1:9"])
        .args(["--listen", &format!("127.0.0.1:{port}"), "--map"])
        .arg(&map)
        .env("NOTIFY_SOCKET", &notify)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let ready = next_state(&socket, Duration::from_secs(120));
    assert!(ready.contains("READY=1"), "{ready:?}");

    let (head, page) = http_get(port, "/").unwrap();
    assert!(head.starts_with("HTTP/1.1 200"), "{head}");
    let page = String::from_utf8(page).unwrap();
    assert!(page.contains("/vendor/leaflet/leaflet.js") && page.contains("/app.js"));
    for asset in [
        "/vendor/leaflet/leaflet.js",
        "/vendor/leaflet/LICENSE",
        "/app.js",
    ] {
        let (head, body) = http_get(port, asset).unwrap();
        assert!(
            head.starts_with("HTTP/1.1 200") && !body.is_empty(),
            "{asset}: {head}"
        );
    }
    let (_, info) = http_get(port, "/api/map").unwrap();
    let info: serde_json::Value = serde_json::from_slice(&info).unwrap();
    let [[south, west], [north, east]] =
        [0, 1].map(|i| [0, 1].map(|j| info["bounds"][i][j].as_f64().expect("bounds")));
    assert!(
        south < north && west < east && (60.3..60.5).contains(&south),
        "{info}"
    );
    // The zoom-17 tile holding the map's centre is imagery; one far away is not there.
    let (lat, lon) = ((south + north) / 2.0, (west + east) / 2.0);
    let n = 2f64.powi(17);
    let x = ((lon + 180.0) / 360.0 * n) as u32;
    let r = lat.to_radians();
    let y = ((1.0 - (r.tan() + 1.0 / r.cos()).ln() / std::f64::consts::PI) / 2.0 * n) as u32;
    let (head, png) = http_get(port, &format!("/tiles/17/{x}/{y}.png")).unwrap();
    assert!(head.contains("image/png"), "{head}");
    assert_eq!(
        image::load_from_memory(&png)
            .unwrap()
            .to_rgba8()
            .dimensions(),
        (256, 256)
    );
    let (head, _) = http_get(port, "/tiles/17/0/0.png").unwrap();
    assert!(head.starts_with("HTTP/1.1 404"), "{head}");
    let (head, _) = http_get(port, "/tiles/99/0/0.png").unwrap();
    assert!(head.starts_with("HTTP/1.1 4"), "{head}");
    // Nothing seen yet: an empty collection, no samples.
    let (_, fleet) = http_get(port, "/api/fleet.geojson").unwrap();
    let fleet: serde_json::Value = serde_json::from_slice(&fleet).unwrap();
    assert_eq!(fleet["features"], serde_json::json!([]));
    let (head, metrics) = http_get(port, "/metrics").unwrap();
    assert!(head.contains("openmetrics-text"), "{head}");
    assert!(String::from_utf8(metrics).unwrap().ends_with("# EOF\n"));

    // SAFETY: kill(2) on the child's pid, which we own and have not waited for yet.
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGTERM) }, 0);
    let stopping = next_state(&socket, Duration::from_secs(30));
    assert!(stopping.contains("STOPPING=1"), "{stopping:?}");
    assert!(child.wait().unwrap().success());
}
