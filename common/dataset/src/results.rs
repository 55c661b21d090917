//! The results CSV: one row per photo, the same columns whoever produced it
//! (`edge-server localize`, the drone agent's `replay` and `fly`, the demo), so every run
//! compares with the same tools.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::time::Duration;

use wildfix_geo::{Fix, LatLon, UnixMicros};

use crate::DatasetError;

/// The result of one photo, with its true position when known.
#[derive(Debug, Clone, PartialEq)]
pub struct ResultRow {
    /// The photo's file name (as listed in the dataset), or the frame's name.
    pub filename: String,
    /// The fix, or the reason there is none (the engine's, the edge's, or the link's).
    pub result: Result<Fix, String>,
    /// End-to-end time of the photo: the engine's total, or the drone's round trip.
    pub latency: Duration,
    /// The true position of the point below the drone, when the dataset has one.
    pub truth: Option<LatLon>,
    /// When the photo was taken, when known (the time of a track point; not a CSV column).
    pub captured_at: Option<UnixMicros>,
    /// Which side of the drone's link produced the answer; `None` (an empty `Side`) when no
    /// link was involved: the program writing the file localized the photo itself
    /// (`edge-server localize`, `bench`).
    pub side: Option<Side>,
}

/// Who answered a drone's frame: the `Side` column.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Side {
    /// An edge server (every frame sent, and every frame without a fix).
    #[default]
    Edge,
    /// The drone's own companion computer, while no edge answered (the agent's feature
    /// `onboard`).
    Onboard,
}

impl Side {
    /// The `Side` column's text.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Edge => "edge",
            Self::Onboard => "onboard",
        }
    }
}

impl ResultRow {
    /// Distance in metres between the fix and the true position; `None` without either.
    pub fn error_m(&self) -> Option<f64> {
        Some(self.fix()?.position.haversine(self.truth?).0)
    }

    /// The fix, if there is one.
    pub fn fix(&self) -> Option<&Fix> {
        self.result.as_ref().ok()
    }

    /// The CSV fields of this row, matching [`HEADER`]. Fields that do not apply (the fix of
    /// a no-fix, the reason of a fix, the truth when unknown) are empty strings.
    pub fn fields(&self) -> Vec<String> {
        let empty = String::new;
        let (matched, calculated) = match &self.result {
            Ok(fix) => (
                "true",
                [
                    format!("{:.7}", fix.position.lat_deg()),
                    format!("{:.7}", fix.position.lon_deg()),
                    format!("{:.2}", fix.error_estimate.0),
                    format!("{:.3}", fix.confidence),
                    format!("{:.1}", fix.heading.degrees()),
                    fix.inliers.to_string(),
                    empty(),
                ],
            ),
            Err(reason) => (
                "false",
                [
                    empty(),
                    empty(),
                    empty(),
                    empty(),
                    empty(),
                    empty(),
                    reason.clone(),
                ],
            ),
        };
        let (lat, lon) = self.truth.map_or_else(
            || (empty(), empty()),
            |t| (format!("{:.7}", t.lat_deg()), format!("{:.7}", t.lon_deg())),
        );
        let mut fields = Vec::with_capacity(HEADER.len());
        fields.push(self.filename.clone());
        fields.push(matched.to_owned());
        fields.extend(calculated);
        fields.push(format!("{:.1}", ms(self.latency)));
        fields.push(lat);
        fields.push(lon);
        fields.push(self.error_m().map_or_else(empty, |e| format!("{e:.2}")));
        fields.push(self.side.map_or_else(empty, |s| s.as_str().to_owned()));
        fields
    }
}

/// The column names of the results CSV, in order (new columns go at the end, so that readers
/// by position keep working).
pub const HEADER: [&str; 14] = [
    "Filename",
    "Matched",
    "Calculated_Latitude",
    "Calculated_Longitude",
    "Error_Estimate_m",
    "Confidence",
    "Heading_deg",
    "Inliers",
    "Reason",
    "Latency_ms",
    "Latitude",
    "Longitude",
    "Meters_Error",
    "Side",
];

/// Milliseconds of a duration, as the CSV and the summary show them.
pub(crate) fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1000.0
}

/// A results CSV written row by row, each row flushed to the file as it is written: a run
/// killed outright loses at most the row in progress.
pub struct ResultsWriter {
    path: PathBuf,
    writer: csv::Writer<File>,
}

impl ResultsWriter {
    /// Creates (or truncates) `path` and writes the header.
    ///
    /// # Errors
    /// [`DatasetError::Io`] when the file cannot be written.
    pub fn create(path: &Path) -> Result<Self, DatasetError> {
        let file = File::create(path).map_err(|e| DatasetError::io(path, e))?;
        let mut out = Self {
            path: path.to_path_buf(),
            writer: csv::Writer::from_writer(file),
        };
        out.write_fields(HEADER)?;
        Ok(out)
    }

    /// Appends one row and flushes it.
    ///
    /// # Errors
    /// [`DatasetError::Io`] when the file cannot be written.
    pub fn write(&mut self, row: &ResultRow) -> Result<(), DatasetError> {
        self.write_fields(row.fields())
    }

    fn write_fields<I: IntoIterator<Item = T>, T: AsRef<[u8]>>(
        &mut self,
        fields: I,
    ) -> Result<(), DatasetError> {
        self.writer
            .write_record(fields)
            .map_err(|e| DatasetError::csv(&self.path, e))?;
        self.writer
            .flush()
            .map_err(|e| DatasetError::io(&self.path, e))
    }
}

/// Writes `rows` as a results CSV.
///
/// # Errors
/// [`DatasetError::Io`] when the file cannot be created or written.
pub fn write_results_csv<'a>(
    path: &Path,
    rows: impl IntoIterator<Item = &'a ResultRow>,
) -> Result<(), DatasetError> {
    let mut writer = ResultsWriter::create(path)?;
    rows.into_iter().try_for_each(|row| writer.write(row))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{at, fix_row, hand_made, miss_row, origin, scratch_dir};

    #[test]
    fn error_needs_fix_and_truth() {
        let rows = hand_made();
        assert!((rows[1].error_m().unwrap() - 2.0).abs() < 0.01);
        assert_eq!(rows[4].error_m(), None);
        assert_eq!(fix_row("x", origin(), None, 1).error_m(), None);
    }

    #[test]
    fn csv_has_header_and_one_row_per_photo() {
        let dir = scratch_dir("csv");
        let path = dir.join("results.csv");
        let rows = vec![
            fix_row("with, comma.jpg", at(0.0, 3.0), Some(origin()), 12),
            miss_row("miss.jpg", Some(origin()), 7),
            fix_row("no_truth.jpg", origin(), None, 5),
        ];
        write_results_csv(&path, &rows).unwrap();

        let mut reader = csv::Reader::from_path(&path).unwrap();
        let header: Vec<String> = reader
            .headers()
            .unwrap()
            .iter()
            .map(str::to_owned)
            .collect();
        assert_eq!(
            header.join(","),
            "Filename,Matched,Calculated_Latitude,Calculated_Longitude,Error_Estimate_m,Confidence,\
             Heading_deg,Inliers,Reason,Latency_ms,Latitude,Longitude,Meters_Error,Side"
        );
        let records: Vec<csv::StringRecord> = reader.records().map(Result::unwrap).collect();
        assert_eq!(records.len(), 3);
        for r in &records {
            assert_eq!(r.len(), HEADER.len());
        }

        let fix = &records[0];
        assert_eq!(&fix[0], "with, comma.jpg");
        assert_eq!(&fix[1], "true");
        assert_eq!(fix[2].split('.').nth(1).map(str::len), Some(7));
        assert_eq!(&fix[4], "4.25");
        assert_eq!(&fix[5], "0.875");
        assert_eq!(&fix[6], "93.2");
        assert_eq!(&fix[7], "57");
        assert_eq!(&fix[8], "");
        assert_eq!(&fix[9], "12.5");
        assert_eq!(&fix[10], "60.4030000");
        assert_eq!(&fix[11], "22.4620000");
        assert_eq!(&fix[12], "3.00");

        let miss = &records[1];
        assert_eq!(&miss[1], "false");
        assert!((2..8).all(|i| miss[i].is_empty()));
        assert_eq!(&miss[8], "too few inliers (3 < 12)");
        assert_eq!(&miss[9], "7.5");
        assert_eq!(&miss[10], "60.4030000");
        assert_eq!(&miss[12], "");

        let no_truth = &records[2];
        assert_eq!(&no_truth[1], "true");
        assert!((10..13).all(|i| no_truth[i].is_empty()));
        assert!(records.iter().all(|r| r[13].is_empty()), "no link, no side");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_side_column_says_who_answered() {
        let dir = scratch_dir("side");
        let path = dir.join("fixes.csv");
        let rows: Vec<ResultRow> = [Some(Side::Edge), Some(Side::Onboard), None]
            .into_iter()
            .map(|side| ResultRow {
                side,
                ..fix_row("a.jpg", origin(), None, 1)
            })
            .collect();
        write_results_csv(&path, &rows).unwrap();
        let mut reader = csv::Reader::from_path(&path).unwrap();
        assert_eq!(reader.headers().unwrap().get(13), Some("Side"));
        let sides: Vec<String> = reader
            .records()
            .map(|r| r.unwrap()[13].to_owned())
            .collect();
        assert_eq!(sides, ["edge", "onboard", ""]);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn csv_write_error_names_the_path() {
        let path = Path::new("/nonexistent-wildfix-dir/results.csv");
        match write_results_csv(path, &[]) {
            Err(DatasetError::Io { path: p, .. }) => assert_eq!(p, path),
            other => panic!("expected an I/O error, got {other:?}"),
        }
    }

    #[test]
    fn each_row_is_on_disk_once_written() {
        let dir = std::env::temp_dir().join(format!("wildfix-rows-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("fixes.csv");
        let mut csv = ResultsWriter::create(&path).unwrap();
        let lines = || std::fs::read_to_string(&path).unwrap().lines().count();
        assert_eq!(lines(), 1, "the header at once");
        for seq in 0..2 {
            csv.write(&miss_row("a.jpg", None, 1)).unwrap();
            assert_eq!(lines(), 2 + seq as usize, "row {seq} flushed");
        }
        drop(csv);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
