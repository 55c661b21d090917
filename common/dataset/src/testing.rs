//! Hand-made result rows for tests (this crate's, and the plots' through the `testing`
//! feature).

use std::path::PathBuf;
use std::time::Duration;

use wildfix_geo::{EastNorth, Fix, Heading, LatLon, Metres};

use crate::ResultRow;

/// `ms` milliseconds and a half, so rounding shows in the CSV.
fn latency(ms: u64) -> Duration {
    Duration::from_micros(ms * 1000 + 500)
}

/// The origin of the hand-made rows.
pub fn origin() -> LatLon {
    LatLon::new(60.403, 22.462).unwrap()
}

/// The point `east`, `north` metres from [`origin`].
pub fn at(east: f64, north: f64) -> LatLon {
    origin()
        .moved_by(EastNorth {
            east: Metres(east),
            north: Metres(north),
        })
        .unwrap()
}

/// A fix at `fix_at` taking `ms` milliseconds.
pub fn fix_row(name: &str, fix_at: LatLon, truth: Option<LatLon>, ms: u64) -> ResultRow {
    ResultRow {
        filename: name.to_owned(),
        result: Ok(Fix {
            position: fix_at,
            error_estimate: Metres(4.25),
            confidence: 0.875,
            heading: Heading::from_degrees(93.25).unwrap(),
            inliers: 57,
        }),
        latency: latency(ms),
        truth,
        captured_at: None,
        side: None,
    }
}

/// A no-fix (too few inliers) taking `ms` milliseconds.
pub fn miss_row(name: &str, truth: Option<LatLon>, ms: u64) -> ResultRow {
    ResultRow {
        filename: name.to_owned(),
        result: Err("too few inliers (3 < 12)".into()),
        latency: latency(ms),
        truth,
        captured_at: None,
        side: None,
    }
}

/// Errors 1, 2, 3 and 60 m plus one no-fix, all with truth.
pub fn hand_made() -> Vec<ResultRow> {
    let t = origin();
    vec![
        fix_row("a.jpg", at(0.0, 1.0), Some(t), 10),
        fix_row("b.jpg", at(2.0, 0.0), Some(t), 20),
        fix_row("c.jpg", at(0.0, -3.0), Some(t), 30),
        fix_row("d.jpg", at(-60.0, 0.0), Some(t), 40),
        miss_row("e.jpg", Some(t), 50),
    ]
}

/// An empty scratch folder named after the test.
pub fn scratch_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("wildfix-report-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}
