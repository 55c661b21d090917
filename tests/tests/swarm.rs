//! The swarm end to end: the CI-sized load run of `loadtest` (router, two worker processes, the
//! coordinator, eight drones through the router at 1 Hz for 30 s) with every fault injected,
//! checked from its JSON summary.

use std::process::Command;

use serde_json::Value;

#[test]
fn ci_sized_load_run_survives_every_fault() {
    let work = tempfile::tempdir().expect("temp dir");
    let out = Command::new(env!("CARGO_BIN_EXE_loadtest"))
        .args([
            "--drones",
            "8",
            "--workers",
            "2",
            "--rate",
            "1",
            "--seconds",
            "30",
            "--faults",
            "flood@4,rogue@6,kill-worker@12,kill-coordinator@16,restart-router@22",
            "--work-dir",
        ])
        .arg(work.path())
        .output()
        .expect("loadtest runs");
    let stdout = String::from_utf8_lossy(&out.stdout);
    println!("{stdout}");
    let last = stdout.lines().last().unwrap_or_default();
    let r: Value = serde_json::from_str(last).unwrap_or_else(|e| {
        panic!(
            "last line is not the JSON summary ({e}); stderr:\n{}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    assert!(out.status.success(), "loadtest failed: {last}");
    let n = |k: &str| {
        r[k].as_f64()
            .unwrap_or_else(|| panic!("{k} missing in {last}"))
    };
    let fault = |f: &str, k: &str| r["faults"][f][k].as_f64();

    // Every frame ends as a row; none is silently lost, none is a confident wrong fix.
    assert_eq!(n("unanswered"), 0.0);
    assert_eq!(n("frames_captured"), 8.0 * 30.0);
    assert_eq!(
        n("frames_sent") + n("throttled") + n("dropped") - edge_drops(&r),
        n("frames_captured"),
        "{last}"
    );
    assert_eq!(n("wrong"), 0.0, "{last}");
    // Invariants only: how many frames get through, how fast, and how quickly faults are
    // healed depend on the CPU the processes get, and are the load test's figures
    // (docs/BENCHMARKS.md), not this test's. The site localizes at all, and well.
    assert!(n("fixes") >= 1.0, "{last}");
    assert!(n("mae_m") < 5.0, "{last}");

    // A dead worker's drones are told another worker.
    assert!(
        fault("kill_worker", "reassigned_max_ms").is_some(),
        "{last}"
    );
    // A new coordinator rebuilds its view.
    assert!(
        fault("kill_coordinator", "view_rebuilt_ms").is_some(),
        "{last}"
    );
    // Everyone is back after the router restarts.
    assert!(fault("restart_router", "site_back_ms").is_some(), "{last}");
    // Every query of the misbehaving clients ends (none hangs); malformed frames are refused
    // with a reason, flooded frames answered (a fix, or a drop with its reason), but for
    // those in flight to a killed worker or router, which end without an answer as the
    // drones' `timeout` rows do.
    for client in ["rogue", "flood"] {
        let sent = fault(client, "sent").expect("client fault measured");
        assert!(sent > 0.0, "{last}");
        assert_eq!(fault(client, "ended"), Some(sent), "{last}");
        assert!(fault(client, "answered").unwrap_or(0.0) > 0.0, "{last}");
    }
    // Every answer to a malformed frame is a refusal that says so.
    assert_eq!(
        fault("rogue", "refused_with_reason"),
        fault("rogue", "answered"),
        "{last}"
    );
}

/// Frames the edge dropped after they were sent (counted in both `frames_sent` and `dropped`).
fn edge_drops(r: &Value) -> f64 {
    r["edge_dropped"].as_f64().unwrap_or(0.0)
}
