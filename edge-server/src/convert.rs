//! Between the wire and the engine: the request and status mapping is the engine's
//! ([`wildfix_engine::wire`], shared with an agent that localizes onboard); here, the server's
//! timings and the answer for a frame it did not process.

use std::time::Duration;

pub use wildfix_engine::wire::{fix_status, photo_request, sanitized};
use wildfix_engine::Outcome;
use wildfix_protocol::{DropReason, Fix, FixStatus, Frame, LatencyBreakdown, WorkerId};

fn us(d: Duration) -> u64 {
    u64::try_from(d.as_micros()).unwrap_or(u64::MAX)
}

/// The server's time on a frame: its wait in the queue, the engine's stages, and `total`
/// from receipt to reply.
pub fn latency(queued: Duration, outcome: Option<&Outcome>, total: Duration) -> LatencyBreakdown {
    let times = outcome.map(|o| o.times).unwrap_or_default();
    LatencyBreakdown {
        queue_us: us(queued),
        decode_us: us(times.decode),
        extract_us: us(times.extract),
        // Choosing the map keypoints is the match's first step on the wire.
        match_us: us(times.retrieve + times.matching),
        ransac_us: us(times.ransac),
        total_us: us(total),
    }
}

/// The answer for a frame that was not processed.
pub fn dropped(
    frame: &Frame,
    worker: &WorkerId,
    reason: DropReason,
    latency: LatencyBreakdown,
) -> Fix {
    Fix {
        drone_id: frame.drone_id.clone(),
        seq: frame.seq,
        worker_id: worker.clone(),
        status: FixStatus::Dropped { reason },
        latency,
    }
}
