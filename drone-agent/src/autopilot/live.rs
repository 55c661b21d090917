//! Live flight (`drone-agent fly`): photos from the source, but the attitude and height of
//! each frame taken from the autopilot's telemetry at capture time instead of the dataset's,
//! and every fix forwarded to the autopilot. One frame at a time: the next photo is taken
//! when the previous answer is in or its capture slot has come, whichever is later.

use std::time::{Duration, Instant};

use crate::link::EdgeLink;
use crate::prepare::build_frame;
use crate::replay::{Pacing, ReplayConfig};
use crate::rows::FrameRow;
use crate::source::Capture;
use crate::AgentError;

use super::connection::FcLink;
use super::forward::{now_us, Forwarder};
use super::gps_input::TimedFix;

/// Flies `captures` as live frames; one row per capture, in order.
///
/// # Errors
/// [`AgentError::Invalid`] for a bad rate. Link problems end up in the rows.
pub fn fly(
    captures: &[Capture],
    config: &ReplayConfig,
    fc: &FcLink,
    forwarder: &Forwarder,
    mut on_row: impl FnMut(&FrameRow),
) -> Result<Vec<FrameRow>, AgentError> {
    let period = match config.pacing {
        Pacing::Rate(hz) if hz.is_finite() && hz > 0.0 => Duration::from_secs_f64(1.0 / hz),
        Pacing::Rate(hz) => return Err(AgentError::Invalid(format!("rate must be > 0, got {hz}"))),
        Pacing::Lockstep => Duration::ZERO,
    };
    let mut link = EdgeLink::new(config.link.clone(), config.timeout);
    link.announce(&config.drone_id);
    if !link.wait_for_edge(config.wait_for_edge) {
        tracing::warn!("no edge seen within {:?}", config.wait_for_edge);
    }
    let start = Instant::now();
    let mut rows = Vec::with_capacity(captures.len());
    for (seq, capture) in (0u64..).zip(captures) {
        let due = start + period.mul_f64(seq as f64);
        std::thread::sleep(due.saturating_duration_since(Instant::now()));
        let mut live = capture.clone();
        fc.telemetry().apply_to(&mut live.request);
        let captured_at = now_us();
        let row = match build_frame(&live, &config.drone_id, seq, captured_at, config.max_bytes) {
            Ok(mut frame) => {
                let exchange = link.send(&mut frame);
                let row = FrameRow::from_exchange(seq, &live.filename, live.truth, &exchange);
                if let Some(position) = row.position {
                    forwarder.offer(TimedFix {
                        time_us: captured_at,
                        position,
                    });
                }
                row
            }
            Err(why) => {
                FrameRow::not_sent(seq, &live.filename, live.truth, format!("not sent: {why}"))
            }
        };
        on_row(&row);
        rows.push(row);
    }
    Ok(rows)
}
