//! One result row per frame, in the engine's `results.csv` columns, so agent runs and
//! `edge-server localize` runs compare with the same tools.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use wildfix_engine::report::{self, ResultRow, Summary};
use wildfix_engine::{NoFixReason, Outcome, StageTimes};
use wildfix_geo::{Heading, LatLon, Metres};
use wildfix_protocol::{DropReason, FixStatus, LatencyBreakdown, Position};

use crate::link::{Answer, Exchange};
use crate::AgentError;

/// The result of one frame as the drone saw it.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameRow {
    /// Sequence number of the frame (its index in the replay).
    pub seq: u64,
    /// The engine's row: the fix or no-fix, the round trip as the latency, and the truth.
    pub row: ResultRow,
    /// Why there is no fix (the edge's reason, a drop or a link failure); `None` for fixes.
    pub reason: Option<String>,
    /// The edge's own time on the frame, when it answered.
    pub server: Option<LatencyBreakdown>,
    /// The edge's position as received (with its tracked velocity), for fixes only: what
    /// goes on to the flight controller.
    pub position: Option<Position>,
    /// When the frame was sent to the edge (or, for frames never sent, given up on),
    /// microseconds since the Unix epoch: its capture time plus preparation and queueing.
    pub sent_at_us: u64,
    /// When the frame was captured, microseconds since the Unix epoch, when the replay knows
    /// it: the time a position fix is valid for.
    pub captured_at_us: Option<u64>,
}

impl FrameRow {
    /// A frame that never reached the edge (dropped on the drone, or could not be prepared).
    pub fn not_sent(seq: u64, filename: &str, truth: Option<LatLon>, reason: String) -> Self {
        Self::no_fix(seq, filename, truth, reason, Duration::ZERO, None)
    }

    /// The row for a frame's exchange with the edge.
    pub fn from_exchange(
        seq: u64,
        filename: &str,
        truth: Option<LatLon>,
        exchange: &Exchange,
    ) -> Self {
        let rtt = exchange.round_trip;
        let fix = match &exchange.answer {
            Answer::Fix(fix) => fix,
            Answer::Rejected(why) => {
                return Self::no_fix(seq, filename, truth, format!("rejected: {why}"), rtt, None)
            }
            Answer::Unavailable => {
                return Self::no_fix(seq, filename, truth, "edge unavailable".into(), rtt, None)
            }
            Answer::TimedOut => {
                return Self::no_fix(seq, filename, truth, "timeout".into(), rtt, None)
            }
        };
        let server = Some(fix.latency);
        let reason = match &fix.status {
            FixStatus::Fix(position) => match engine_fix(position) {
                Some(engine) => {
                    let times = StageTimes {
                        total: rtt,
                        ..StageTimes::default()
                    };
                    let row = ResultRow {
                        filename: filename.to_owned(),
                        outcome: Outcome {
                            result: Ok(engine),
                            times,
                        },
                        truth,
                    };
                    return Self {
                        seq,
                        row,
                        reason: None,
                        server,
                        position: Some(*position),
                        sent_at_us: sent_at_us(rtt),
                        captured_at_us: None,
                    };
                }
                None => "rejected: position out of range".to_owned(),
            },
            FixStatus::NoFix { reason, .. } => reason.clone(),
            FixStatus::Dropped { reason } => format!("dropped: {}", drop_text(*reason)),
        };
        Self::no_fix(seq, filename, truth, reason, rtt, server)
    }

    fn no_fix(
        seq: u64,
        filename: &str,
        truth: Option<LatLon>,
        reason: String,
        rtt: Duration,
        server: Option<LatencyBreakdown>,
    ) -> Self {
        let outcome = Outcome {
            result: Err(NoFixReason::Remote(reason.clone())),
            times: StageTimes {
                total: rtt,
                ..StageTimes::default()
            },
        };
        Self {
            seq,
            row: ResultRow {
                filename: filename.to_owned(),
                outcome,
                truth,
            },
            reason: Some(reason),
            server,
            position: None,
            sent_at_us: sent_at_us(rtt),
            captured_at_us: None,
        }
    }

    /// Whether the frame got a position.
    pub fn is_fix(&self) -> bool {
        self.row.outcome.result.is_ok()
    }

    /// The round trip (zero for frames never sent).
    pub fn round_trip(&self) -> Duration {
        self.row.outcome.times.total
    }

    /// One line for logs: sequence number, file, fix (with its error when the truth is known)
    /// or reason, and round trip.
    pub fn describe(&self) -> String {
        let rtt = self.round_trip().as_secs_f64() * 1e3;
        let what = match (&self.row.outcome.result, self.row.error_m()) {
            (Ok(fix), error) => {
                let error = error.map_or_else(String::new, |e| format!(" error {e:.1} m"));
                format!(
                    "fix {:.7},{:.7}{error}",
                    fix.position.lat_deg(),
                    fix.position.lon_deg()
                )
            }
            (Err(_), _) => format!("no fix: {}", self.reason.as_deref().unwrap_or("")),
        };
        format!(
            "#{:<4} {:<24} {what} [rtt {rtt:.1} ms]",
            self.seq, self.row.filename
        )
    }

    /// The CSV fields of this row, in [`report::results_csv_header`] order.
    pub fn csv_fields(&self) -> Vec<String> {
        report::row_fields(&self.row)
    }
}

/// Now minus the round trip, in microseconds since the Unix epoch.
fn sent_at_us(round_trip: Duration) -> u64 {
    let now = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_micros() as u64);
    now.saturating_sub(round_trip.as_micros() as u64)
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
    }
}

fn engine_fix(p: &Position) -> Option<wildfix_engine::Fix> {
    Some(wildfix_engine::Fix {
        position: p.point,
        error_estimate: Metres(p.horizontal_error.0),
        confidence: f64::from(p.confidence),
        heading: Heading::from_degrees(p.heading.0)?,
        inliers: p.inliers as usize,
    })
}

/// A results CSV written row by row, each row flushed to the file as it is written: a run
/// killed outright loses at most the row in progress.
pub struct CsvWriter {
    path: PathBuf,
    writer: csv::Writer<File>,
}

impl CsvWriter {
    /// Creates (or truncates) `path` and writes the header.
    ///
    /// # Errors
    /// [`AgentError::Io`] when the file cannot be written.
    pub fn create(path: &Path) -> Result<Self, AgentError> {
        let file = File::create(path).map_err(|source| AgentError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut out = Self {
            path: path.to_path_buf(),
            writer: csv::Writer::from_writer(file),
        };
        out.write_fields(report::results_csv_header())?;
        Ok(out)
    }

    /// Appends one row and flushes it.
    ///
    /// # Errors
    /// [`AgentError::Io`] when the file cannot be written.
    pub fn write(&mut self, row: &FrameRow) -> Result<(), AgentError> {
        self.write_fields(row.csv_fields())
    }

    fn write_fields<I: IntoIterator<Item = T>, T: AsRef<[u8]>>(
        &mut self,
        fields: I,
    ) -> Result<(), AgentError> {
        let io = |source| AgentError::Io {
            path: self.path.clone(),
            source,
        };
        self.writer.write_record(fields).map_err(|e| io(e.into()))?;
        self.writer.flush().map_err(io)
    }
}

/// Writes the rows as a results CSV.
///
/// # Errors
/// [`AgentError::Io`] when the file cannot be written.
pub fn write_csv(path: &Path, rows: &[FrameRow]) -> Result<(), AgentError> {
    let mut writer = CsvWriter::create(path)?;
    rows.iter().try_for_each(|row| writer.write(row))
}

/// The summary table of `edge-server localize` for these rows.
pub fn summary(rows: &[FrameRow]) -> Summary {
    Summary::from_rows(&result_rows(rows))
}

/// The engine rows, for the report's plots.
pub fn result_rows(rows: &[FrameRow]) -> Vec<ResultRow> {
    rows.iter().map(|r| r.row.clone()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_row_is_on_disk_once_written() {
        let dir = std::env::temp_dir().join(format!("wildfix-rows-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("fixes.csv");
        let mut csv = CsvWriter::create(&path).unwrap();
        let lines = || std::fs::read_to_string(&path).unwrap().lines().count();
        assert_eq!(lines(), 1, "the header at once");
        for seq in 0..2 {
            csv.write(&FrameRow::not_sent(seq, "a.jpg", None, "test".into()))
                .unwrap();
            assert_eq!(lines(), 2 + seq as usize, "row {seq} flushed");
        }
        drop(csv);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
