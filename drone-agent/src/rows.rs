//! One row per frame, as the drone saw it: the protocol's answer (or why there was none)
//! with its timings. Written in the results CSV columns of `wildfix-dataset`, so agent runs
//! and `edge-server localize` runs compare with the same tools.

use std::path::Path;
use std::time::Duration;

/// Who localized a frame (the results CSV's `Side` column).
pub use wildfix_dataset::Side;
use wildfix_dataset::{ResultRow, ResultsWriter, Summary};
use wildfix_geo::{LatLon, UnixMicros};
use wildfix_protocol::{
    Altitude, Attitude, DropReason, FixStatus, LatencyBreakdown, NoFixCode, Position,
};

use crate::link::{Answer, Exchange};
use crate::AgentError;

/// How a frame ended.
#[derive(Debug, Clone, PartialEq)]
pub enum FrameOutcome {
    /// The edge's position (with its tracked velocity): what goes on to the flight controller.
    Fix(Position),
    /// The edge processed the frame and found no position.
    NoFix {
        /// The edge's machine-readable reason.
        code: NoFixCode,
        /// The edge's words.
        reason: String,
    },
    /// The edge did not process the frame.
    Dropped(DropReason),
    /// No answer came: no edge reachable, the query timed out, or the edge refused it.
    NotAnswered(String),
    /// The frame never left the drone (dropped here, or it could not be prepared).
    NotSent(String),
}

/// The result of one frame as the drone saw it.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameRow {
    /// Sequence number of the frame.
    pub seq: u64,
    /// The frame's name (its photo's file name, or its capture time).
    pub filename: String,
    /// True position (evaluation only; never sent).
    pub truth: Option<LatLon>,
    /// How the frame ended.
    pub outcome: FrameOutcome,
    /// From sending the frame to its answer (zero for frames never sent).
    pub round_trip: Duration,
    /// The edge's own time on the frame, when it answered.
    pub server: Option<LatencyBreakdown>,
    /// When the frame was sent to the edge (or, for frames never sent, given up on),
    /// microseconds since the Unix epoch: its capture time plus preparation and queueing.
    pub sent_at_us: u64,
    /// When the frame was captured, microseconds since the Unix epoch, when known: the time
    /// a position fix is valid for.
    pub captured_at_us: Option<u64>,
    /// The camera attitude the frame was sent with (live: the autopilot's at its capture
    /// time); `None` when not sent or not known here.
    pub attitude: Option<Attitude>,
    /// The altitude the frame was sent with, likewise.
    pub altitude: Option<Altitude>,
    /// Who localized it.
    pub side: Side,
}

impl FrameRow {
    /// A frame that never reached the edge (dropped on the drone, or could not be prepared).
    pub fn not_sent(seq: u64, filename: &str, truth: Option<LatLon>, reason: String) -> Self {
        Self::new(
            seq,
            filename,
            truth,
            FrameOutcome::NotSent(reason),
            Duration::ZERO,
            None,
        )
    }

    /// The row for a frame's exchange with the edge.
    pub fn from_exchange(
        seq: u64,
        filename: &str,
        truth: Option<LatLon>,
        exchange: &Exchange,
    ) -> Self {
        let (outcome, server) = match &exchange.answer {
            Answer::Fix(fix) => (
                match &fix.status {
                    FixStatus::Fix(position) => FrameOutcome::Fix(*position),
                    FixStatus::NoFix { code, reason } => FrameOutcome::NoFix {
                        code: *code,
                        reason: reason.clone(),
                    },
                    FixStatus::Dropped { reason } => FrameOutcome::Dropped(*reason),
                },
                Some(fix.latency),
            ),
            Answer::Rejected(why) => (FrameOutcome::NotAnswered(format!("rejected: {why}")), None),
            Answer::Unavailable => (FrameOutcome::NotAnswered("edge unavailable".into()), None),
            Answer::TimedOut => (FrameOutcome::NotAnswered("timeout".into()), None),
        };
        Self::new(seq, filename, truth, outcome, exchange.round_trip, server)
    }

    fn new(
        seq: u64,
        filename: &str,
        truth: Option<LatLon>,
        outcome: FrameOutcome,
        round_trip: Duration,
        server: Option<LatencyBreakdown>,
    ) -> Self {
        let sent_at_us = UnixMicros::now()
            .0
            .saturating_sub(u64::try_from(round_trip.as_micros()).unwrap_or(u64::MAX));
        Self {
            seq,
            filename: filename.to_owned(),
            truth,
            outcome,
            round_trip,
            server,
            sent_at_us,
            captured_at_us: None,
            attitude: None,
            altitude: None,
            side: Side::Edge,
        }
    }

    /// The edge's position, for fixes.
    pub fn position(&self) -> Option<&Position> {
        match &self.outcome {
            FrameOutcome::Fix(p) => Some(p),
            _ => None,
        }
    }

    /// Whether the frame got a position.
    pub fn is_fix(&self) -> bool {
        self.position().is_some()
    }

    /// Why there is no fix (the edge's reason, a drop, a link failure); `None` for fixes.
    pub fn reason(&self) -> Option<String> {
        match &self.outcome {
            FrameOutcome::Fix(_) => None,
            FrameOutcome::NoFix { reason, .. } => Some(reason.clone()),
            FrameOutcome::Dropped(why) => Some(format!("dropped: {}", drop_text(*why))),
            FrameOutcome::NotAnswered(why) | FrameOutcome::NotSent(why) => Some(why.clone()),
        }
    }

    /// Distance in metres between the fix and the truth; `None` without either.
    pub fn error_m(&self) -> Option<f64> {
        Some(self.position()?.point.haversine(self.truth?).0)
    }

    /// This frame's row of the results CSV (the round trip as the latency).
    pub fn result_row(&self) -> ResultRow {
        ResultRow {
            filename: self.filename.clone(),
            result: self
                .position()
                .map(Position::to_fix)
                .ok_or_else(|| self.reason().unwrap_or_default()),
            latency: self.round_trip,
            truth: self.truth,
            captured_at: self.captured_at_us.map(UnixMicros),
            side: Some(self.side),
        }
    }

    /// One line for logs: sequence number, frame, fix (with its error when the truth is
    /// known) or reason, and round trip.
    pub fn describe(&self) -> String {
        let rtt = self.round_trip.as_secs_f64() * 1e3;
        let what = match self.position() {
            Some(p) => {
                let error = self
                    .error_m()
                    .map_or_else(String::new, |e| format!(" error {e:.1} m"));
                format!(
                    "fix {:.7},{:.7}{error}",
                    p.point.lat_deg(),
                    p.point.lon_deg()
                )
            }
            None => format!("no fix: {}", self.reason().unwrap_or_default()),
        };
        let side = match self.side {
            Side::Edge => "",
            Side::Onboard => " (onboard)",
        };
        format!(
            "#{:<4} {:<24} {what}{side} [rtt {rtt:.1} ms]",
            self.seq, self.filename
        )
    }
}

/// Short text of a drop reason for the Reason column.
pub fn drop_text(reason: DropReason) -> &'static str {
    match reason {
        DropReason::Stale => "stale",
        DropReason::QueueFull => "edge queue full",
        DropReason::Malformed => "malformed",
        DropReason::EdgeUnavailable => "edge unavailable",
        DropReason::Timeout => "timeout",
        DropReason::OverRate => "over the rate the coordinator grants",
        DropReason::Cancelled => "cancelled: the drone had moved on",
    }
}

/// A results CSV of frame rows, each flushed as it is written.
pub struct CsvWriter(ResultsWriter);

impl CsvWriter {
    /// Creates (or truncates) `path` and writes the header.
    ///
    /// # Errors
    /// [`AgentError::Dataset`] when the file cannot be written.
    pub fn create(path: &Path) -> Result<Self, AgentError> {
        Ok(Self(ResultsWriter::create(path)?))
    }

    /// Appends one row and flushes it.
    ///
    /// # Errors
    /// [`AgentError::Dataset`] when the file cannot be written.
    pub fn write(&mut self, row: &FrameRow) -> Result<(), AgentError> {
        Ok(self.0.write(&row.result_row())?)
    }
}

/// Writes the rows as a results CSV.
///
/// # Errors
/// [`AgentError::Dataset`] when the file cannot be written.
pub fn write_csv(path: &Path, rows: &[FrameRow]) -> Result<(), AgentError> {
    Ok(wildfix_dataset::write_results_csv(
        path,
        &result_rows(rows),
    )?)
}

/// The summary table of `edge-server localize` for these rows.
pub fn summary(rows: &[FrameRow]) -> Summary {
    Summary::from_rows(&result_rows(rows))
}

/// The results rows, for the summary and the report's plots.
pub fn result_rows(rows: &[FrameRow]) -> Vec<ResultRow> {
    rows.iter().map(FrameRow::result_row).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use wildfix_protocol::{Degrees, Fix, Metres};

    fn answered(status: FixStatus) -> FrameRow {
        let fix = Fix {
            drone_id: wildfix_protocol::DroneId::new("d1").unwrap(),
            seq: 3,
            worker_id: wildfix_protocol::WorkerId::new("w1").unwrap(),
            status,
            latency: LatencyBreakdown::default(),
        };
        let exchange = Exchange {
            answer: Answer::Fix(fix),
            round_trip: Duration::from_millis(40),
        };
        FrameRow::from_exchange(3, "a.jpg", LatLon::new(60.4, 22.46).ok(), &exchange)
    }

    #[test]
    fn rows_keep_the_protocol_outcome_and_write_its_columns() {
        let position = Position {
            point: LatLon::new(60.4, 22.46).unwrap(),
            horizontal_error: Metres(2.5),
            heading: Degrees(91.0),
            velocity: None,
            inliers: 40,
            confidence: 0.9,
        };
        let fix = answered(FixStatus::Fix(position));
        assert_eq!(fix.position(), Some(&position));
        assert_eq!(fix.error_m(), Some(0.0));
        let row = fix.result_row();
        assert_eq!(row.result.as_ref().unwrap().inliers, 40);
        assert_eq!(row.latency, Duration::from_millis(40));
        assert_eq!(row.fields().last().map(String::as_str), Some("edge"));
        let onboard = FrameRow {
            side: Side::Onboard,
            ..fix.clone()
        };
        assert_eq!(
            onboard.result_row().fields().last().map(String::as_str),
            Some("onboard")
        );

        let miss = answered(FixStatus::NoFix {
            code: NoFixCode::TooFewInliers,
            reason: "too few inliers (3 < 12)".into(),
        });
        assert!(matches!(
            miss.outcome,
            FrameOutcome::NoFix {
                code: NoFixCode::TooFewInliers,
                ..
            }
        ));
        assert_eq!(
            miss.result_row().result,
            Err("too few inliers (3 < 12)".into())
        );
        let dropped = answered(FixStatus::Dropped {
            reason: DropReason::QueueFull,
        });
        assert_eq!(
            dropped.reason().as_deref(),
            Some("dropped: edge queue full")
        );
        let never = FrameRow::not_sent(4, "b.jpg", None, "no altitude".into());
        assert_eq!(never.reason().as_deref(), Some("no altitude"));
        assert!(never.round_trip.is_zero() && never.server.is_none());
    }
}
