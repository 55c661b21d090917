//! The real `drone-agent fly` command line: options from a `--config` file with the command
//! line overriding them, and cameras that cannot be flown refused with their reason before
//! anything waits on an autopilot.

use std::process::{Command, Output};
use std::time::{Duration, Instant};

fn fly(args: &[&str]) -> (Output, Duration) {
    let begin = Instant::now();
    let out = Command::new(env!("CARGO_BIN_EXE_drone-agent"))
        .arg("fly")
        .args(args)
        .output()
        .expect("run drone-agent");
    (out, begin.elapsed())
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .expect("free port")
        .port()
}

#[test]
fn an_unreachable_camera_from_the_config_file_is_an_error() {
    let dir = tempfile::tempdir().expect("dir");
    let config = dir.path().join("drone.json5");
    let camera = format!("rtsp://127.0.0.1:{}/cam", free_port());
    std::fs::write(
        &config,
        format!(
            "{{ id: 'uav1', camera: '{camera}', connect: ['tcp/127.0.0.1:{}'],\n\
             mavlink: 'udpout:127.0.0.1:{}', out: 'never.csv' }}",
            free_port(),
            free_port()
        ),
    )
    .expect("config");
    let out_csv = dir.path().join("fixes.csv");
    let (out, took) = fly(&[
        "--config",
        &config.to_string_lossy(),
        "--out",
        &out_csv.to_string_lossy(),
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(
        stderr.contains(&format!("camera {camera}: cannot connect")),
        "{stderr}"
    );
    assert!(took < Duration::from_secs(30), "took {took:?}");
    assert!(!out_csv.exists(), "no rows without a camera");
}

#[test]
fn fly_without_a_camera_or_with_an_unbuilt_one_says_so() {
    let base = [
        "--id",
        "uav1",
        "--connect",
        "tcp/127.0.0.1:7447",
        "--mavlink",
        "udpout:127.0.0.1:9",
        "--out",
        "never.csv",
    ];
    let (out, _) = fly(&base);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("fly needs a camera"), "{stderr}");
    if !cfg!(feature = "v4l2") {
        let (out, _) = fly(&[&base[..], &["--camera", "v4l2:/dev/video0"]].concat());
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains("built without V4L2 cameras"), "{stderr}");
    }
    let (out, _) = fly(&[&base[..], &["--camera", "http://cam/x"]].concat());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("not a camera"), "{stderr}");
}
