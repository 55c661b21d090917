//! Real peers the end-to-end tests start as child processes: the pymavlink fake flight
//! controller (`tests/mavlink/fake_autopilot.py`), the GStreamer RTSP camera
//! (`tests/camera/rtsp_server.py`) and the Python interpreters they run on.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

use serde_json::Value;
use wildfix_autopilot::connection::MavAddress;

use crate::repo_root;

/// The tests' virtual environment's Python, with pymavlink and MAVProxy.
pub fn python() -> PathBuf {
    let python = repo_root().join(".cache/venv-tests/bin/python");
    assert!(
        python.exists(),
        "{} is missing: run scripts/setup-python-tests.sh (pymavlink + MAVProxy)",
        python.display()
    );
    python
}

/// The system's Python, with GStreamer's bindings (`python3-gi`, Debian packages installed by
/// `scripts/setup-system-tests.sh`).
pub const SYSTEM_PYTHON: &str = "/usr/bin/python3";

/// A UDP port free on 127.0.0.1 now.
pub fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .expect("free UDP port")
        .port()
}

/// A child process killed on drop (by its own handle).
pub struct Process(pub Child);

impl Drop for Process {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The fake flight controller, listening on a free UDP port.
pub struct FakeAutopilot {
    _process: Process,
    /// Its UDP port.
    pub port: u16,
    record: PathBuf,
}

impl FakeAutopilot {
    /// Starts it on a free port, recording into `dir`; `extra` are its further options.
    pub fn start(dir: &Path, autopilot: &str, extra: &[&str]) -> Self {
        let port = free_udp_port();
        let record = dir.join(format!("fake-{port}.jsonl"));
        let mut command = Command::new(python());
        command
            .arg(repo_root().join("tests/mavlink/fake_autopilot.py"))
            .args(["--listen", &format!("udpin:127.0.0.1:{port}")])
            .args(["--autopilot", autopilot, "--duration", "60"])
            .arg("--record")
            .arg(&record)
            .args(extra);
        let process = start_until_ready(&mut command, "the fake autopilot");
        Self {
            _process: process,
            port,
            record,
        }
    }

    /// Where the agent reaches it.
    pub fn address(&self) -> MavAddress {
        MavAddress::UdpOut(format!("127.0.0.1:{}", self.port))
    }

    /// Every message it received so far.
    pub fn received(&self) -> Vec<Value> {
        std::fs::read_to_string(&self.record)
            .unwrap_or_default()
            .lines()
            .filter_map(|l| serde_json::from_str(l).ok())
            .collect()
    }

    /// Every message of `kind` it received so far.
    pub fn received_of(&self, kind: &str) -> Vec<Value> {
        self.received()
            .into_iter()
            .filter(|m| m["type"] == kind)
            .collect()
    }
}

/// A TCP port free on 127.0.0.1 now.
pub fn free_tcp_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .expect("free TCP port")
        .port()
}

/// The RTSP camera serving `rtsp://127.0.0.1:PORT/cam` with `args` (`--video FILE` or
/// `--mjpeg`, `--started FILE`), once it listens.
pub fn start_rtsp_camera(port: u16, args: &[&std::ffi::OsStr]) -> Process {
    let mut command = Command::new(SYSTEM_PYTHON);
    command
        .arg(repo_root().join("tests/camera/rtsp_server.py"))
        .args(["--port", &port.to_string()])
        .args(args);
    start_until_ready(
        &mut command,
        "the RTSP camera (python3-gi and gir1.2-gst-rtsp-server-1.0 installed?)",
    )
}

/// Starts `command`, a peer that prints `ready` on its first line once it listens, and
/// waits for that line.
fn start_until_ready(command: &mut Command, what: &str) -> Process {
    let mut child = command
        .stdout(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("start {what}: {e}"));
    let stdout = child.stdout.take().expect("stdout");
    let process = Process(child);
    let mut line = String::new();
    BufReader::new(stdout)
        .read_line(&mut line)
        .unwrap_or_else(|e| panic!("{what}: no output: {e}"));
    assert_eq!(line.trim(), "ready", "{what} did not start");
    process
}
