//! # wildfix evaluation figures
//!
//! The WildNav thesis' figures of a run, drawn from its results rows
//! (`wildfix_dataset::ResultRow`): [`write_plots`] writes `track.png` ([`track`]),
//! `error_per_photo.png` ([`error_per_photo`]) and `error_box.png` ([`error_box`]);
//! [`render`] holds what they share. Kept out of the engine and the drone agent so neither
//! carries a plotting library and its embedded font.
#![deny(missing_docs)]

use std::path::{Path, PathBuf};

use wildfix_dataset::ResultRow;

mod error_box;
mod error_per_photo;
mod render;
mod track;

/// Why a figure could not be written.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// A folder or file could not be created or written.
    #[error("{path}: {source}")]
    Io {
        /// The folder or file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// Drawing or PNG encoding failed.
    #[error("plot {path}: {reason}")]
    Render {
        /// The figure.
        path: PathBuf,
        /// What failed.
        reason: String,
    },
    /// plotters refused the embedded font.
    #[error("the embedded DejaVu Sans font was rejected by plotters")]
    Font,
}

/// Writes the thesis' figures into `dir` (created if missing) and returns their paths:
/// `track.png` (computed vs true positions, local metres east/north of the first true position,
/// or of the first fix when there is no truth), `error_per_photo.png` (error per photo with the
/// 50 m threshold) and `error_box.png` (box plot of the errors of all fixes, with the MAE).
/// A figure without data is still written, saying "no data", so the set of files is stable.
///
/// # Errors
/// [`PlotError::Io`] when `dir` or a file cannot be created or written,
/// [`PlotError::Render`] when plotting or PNG encoding fails.
pub fn write_plots(dir: &Path, rows: &[ResultRow]) -> Result<Vec<PathBuf>, PlotError> {
    std::fs::create_dir_all(dir).map_err(|source| PlotError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let track = dir.join("track.png");
    track::plot_track(&track, rows)?;
    let per_photo = dir.join("error_per_photo.png");
    error_per_photo::plot_error_per_photo(&per_photo, rows)?;
    let error_box = dir.join("error_box.png");
    error_box::plot_error_box(&error_box, rows)?;
    Ok(vec![track, per_photo, error_box])
}

#[cfg(test)]
mod tests {
    use super::*;
    use wildfix_dataset::testing::{at, fix_row, miss_row, origin, scratch_dir};
    use wildfix_geo::{EastNorth, Metres};

    fn assert_pngs(paths: &[PathBuf]) {
        let names: Vec<_> = paths
            .iter()
            .filter_map(|p| p.file_name()?.to_str())
            .collect();
        assert_eq!(names, ["track.png", "error_per_photo.png", "error_box.png"]);
        for p in paths {
            let img = image::open(p).unwrap();
            assert_eq!(
                (img.width(), img.height()),
                render::PLOT_SIZE,
                "{}",
                p.display()
            );
        }
    }

    #[test]
    fn plots_are_valid_pngs() {
        let dir = scratch_dir("plots");
        // A curved flight of 30 photos with small errors, two no-fixes and one wrong fix.
        let rows: Vec<ResultRow> = (0..30u32)
            .map(|i| {
                let t = f64::from(i);
                let truth = at(25.0 * t, 300.0 * (t / 8.0).sin());
                let name = format!("{i:03}.jpg");
                match i {
                    7 | 19 => miss_row(&name, Some(truth), 900),
                    23 => fix_row(&name, at(25.0 * t + 240.0, -150.0), Some(truth), 1100),
                    _ => {
                        let e = truth.moved_by(EastNorth {
                            east: Metres(8.0 * (t * 1.7).cos()),
                            north: Metres(6.0 * (t * 0.9).sin() + 3.0),
                        });
                        fix_row(&name, e.unwrap(), Some(truth), 800 + 10 * u64::from(i))
                    }
                }
            })
            .collect();
        assert_pngs(&write_plots(&dir, &rows).unwrap());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn plots_of_empty_and_truthless_sets_are_valid_pngs() {
        let dir = scratch_dir("plots-empty");
        assert_pngs(&write_plots(&dir.join("empty"), &[]).unwrap());
        let rows = [fix_row("a", origin(), None, 3), miss_row("b", None, 4)];
        assert_pngs(&write_plots(&dir.join("truthless"), &rows).unwrap());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
