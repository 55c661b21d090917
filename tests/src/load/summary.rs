//! The figures of a load run from the drones' rows.

use wildfix_agent::rows::FrameRow;

use super::{LoadReport, WRONG_M};
use wildfix_dataset::summary::percentile;

/// The figures of the drones' rows (`expected` frames per drone).
pub(super) fn summarize(rows: &[Vec<FrameRow>], expected: usize) -> LoadReport {
    let mut r = LoadReport {
        drones: rows.len(),
        frames_captured: rows.len() * expected,
        ..LoadReport::default()
    };
    let mut rtts = Vec::new();
    let (mut queue_ms, mut edge_ms) = (Vec::new(), Vec::new());
    let mut errors = Vec::new();
    let mut localized = 0usize;
    for drone in rows {
        r.unanswered += expected.saturating_sub(drone.len());
        for row in drone {
            let reason = row.reason().unwrap_or_default();
            let sent = row.server.is_some() || !row.round_trip.is_zero();
            if reason.starts_with("throttled:") {
                r.throttled += 1;
                continue;
            }
            if reason == "lost by the agent" {
                r.unanswered += 1;
                continue;
            }
            if !sent {
                r.dropped += 1;
                continue;
            }
            r.frames_sent += 1;
            rtts.push(row.round_trip.as_secs_f64() * 1e3);
            if let Some(server) = row.server {
                queue_ms.push(server.queue_us as f64 / 1e3);
                edge_ms.push(server.total_us as f64 / 1e3);
            }
            if row.is_fix() {
                r.fixes += 1;
                if let Some(e) = row.error_m() {
                    errors.push(e);
                    if e <= WRONG_M {
                        localized += 1;
                    } else {
                        r.wrong += 1;
                    }
                }
            } else if row.server.is_some() && reason.starts_with("dropped:") {
                r.dropped += 1;
                r.edge_dropped += 1;
            } else {
                r.no_fix += 1;
                if row.server.is_none() {
                    r.link_no_fix += 1;
                }
            }
        }
    }
    rtts.sort_by(f64::total_cmp);
    r.p50_ms = percentile(&rtts, 50.0).unwrap_or(0.0);
    r.p95_ms = percentile(&rtts, 95.0).unwrap_or(0.0);
    r.p99_ms = percentile(&rtts, 99.0).unwrap_or(0.0);
    for v in [&mut queue_ms, &mut edge_ms] {
        v.sort_by(f64::total_cmp);
    }
    r.edge_queue_p50_ms = percentile(&queue_ms, 50.0).unwrap_or(0.0);
    r.edge_total_p50_ms = percentile(&edge_ms, 50.0).unwrap_or(0.0);
    r.mae_m = if errors.is_empty() {
        0.0
    } else {
        errors.iter().sum::<f64>() / errors.len() as f64
    };
    r.localized_pct = if r.frames_sent == 0 {
        0.0
    } else {
        100.0 * localized as f64 / r.frames_sent as f64
    };
    r
}
