//! `edge-server serve` as systemd and log collectors see the process: `READY=1` on the
//! notify socket once the map is loaded, JSON log lines without colour codes with
//! `--log-format json`, `STOPPING=1` and a clean exit on SIGTERM.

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
