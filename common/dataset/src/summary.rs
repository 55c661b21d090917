//! The summary of a run against ground truth: the row of the WildNav thesis' results table,
//! plus failure and latency figures.
//!
//! The thesis counts a photo as localized when its fix lies within [`LOCALIZED_THRESHOLD_M`]
//! of the true position, and reports the mean absolute error of those photos only; a fix
//! further away is a "wrong fix". Both are kept apart here because a wrong fix is worse than
//! a no-fix for a navigation filter.

use std::fmt;

use crate::results::ms;
use crate::ResultRow;

/// A fix closer than this to the true position counts as localized (the thesis' criterion).
pub const LOCALIZED_THRESHOLD_M: f64 = 50.0;

/// The numbers of one dataset, as in the thesis' results table plus failure and latency figures.
///
/// Percentages count against the photos with ground truth, since only those can be judged.
/// Statistics that have no data are `None` (shown as "n/a").
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Summary {
    /// Photos in the run.
    pub total: usize,
    /// Photos that yielded a fix.
    pub fixes: usize,
    /// Photos that yielded a no-fix.
    pub no_fix: usize,
    /// Photos with a known true position.
    pub with_truth: usize,
    /// Fixes within [`LOCALIZED_THRESHOLD_M`] of the truth.
    pub localized: usize,
    /// `localized` as a percentage of `with_truth`.
    pub localized_pct: Option<f64>,
    /// Mean absolute error of the localized photos, metres (the thesis' MAE).
    pub mae_m: Option<f64>,
    /// Median error of all fixes with truth, metres.
    pub median_m: Option<f64>,
    /// 95th percentile error of all fixes with truth, metres.
    pub p95_m: Option<f64>,
    /// Fixes [`LOCALIZED_THRESHOLD_M`] or more away from the truth.
    pub wrong_fixes: usize,
    /// Median end-to-end latency per photo, milliseconds.
    pub latency_p50_ms: Option<f64>,
    /// 95th percentile end-to-end latency per photo, milliseconds.
    pub latency_p95_ms: Option<f64>,
}

impl Summary {
    /// Computes the summary of a run.
    pub fn from_rows(rows: &[ResultRow]) -> Self {
        let fixes = rows.iter().filter(|r| r.result.is_ok()).count();
        let with_truth = rows.iter().filter(|r| r.truth.is_some()).count();
        let errors = sorted(rows.iter().filter_map(ResultRow::error_m));
        let localized: Vec<f64> = errors
            .iter()
            .copied()
            .filter(|&e| e < LOCALIZED_THRESHOLD_M)
            .collect();
        let latencies = sorted(rows.iter().map(|r| ms(r.latency)));
        Self {
            total: rows.len(),
            fixes,
            no_fix: rows.len() - fixes,
            with_truth,
            localized: localized.len(),
            localized_pct: (with_truth > 0)
                .then(|| 100.0 * localized.len() as f64 / with_truth as f64),
            mae_m: mean(&localized),
            median_m: percentile(&errors, 50.0),
            p95_m: percentile(&errors, 95.0),
            wrong_fixes: errors.len() - localized.len(),
            latency_p50_ms: percentile(&latencies, 50.0),
            latency_p95_ms: percentile(&latencies, 95.0),
        }
    }
}

impl fmt::Display for Summary {
    /// A Markdown-style table with one header row and one value row.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let judged = |n: usize| {
            if self.with_truth > 0 {
                n.to_string()
            } else {
                "n/a".to_owned()
            }
        };
        let num = |v: Option<f64>, decimals: usize| {
            v.map_or_else(|| "n/a".to_owned(), |x| format!("{x:.decimals$}"))
        };
        let cells = [
            ("photos", self.total.to_string()),
            ("with truth", self.with_truth.to_string()),
            ("localized <50 m", judged(self.localized)),
            ("%", num(self.localized_pct, 1)),
            ("MAE m", num(self.mae_m, 2)),
            ("median m", num(self.median_m, 2)),
            ("p95 m", num(self.p95_m, 2)),
            ("wrong fixes", judged(self.wrong_fixes)),
            ("no-fix", self.no_fix.to_string()),
            ("latency p50 ms", num(self.latency_p50_ms, 1)),
            ("latency p95 ms", num(self.latency_p95_ms, 1)),
        ];
        let widths: Vec<usize> = cells.iter().map(|(h, v)| h.len().max(v.len())).collect();
        let line = |f: &mut fmt::Formatter<'_>, texts: &mut dyn Iterator<Item = String>| {
            for (text, w) in texts.zip(&widths) {
                write!(f, "| {text:>w$} ")?;
            }
            writeln!(f, "|")
        };
        line(f, &mut cells.iter().map(|(h, _)| (*h).to_owned()))?;
        line(
            f,
            &mut widths.iter().map(|w| format!("{}:", "-".repeat(w - 1))),
        )?;
        line(f, &mut cells.iter().map(|(_, v)| v.clone()))
    }
}

/// The values in ascending order (NaN last).
pub fn sorted(values: impl Iterator<Item = f64>) -> Vec<f64> {
    let mut v: Vec<f64> = values.collect();
    v.sort_by(f64::total_cmp);
    v
}

fn mean(values: &[f64]) -> Option<f64> {
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

/// Percentile `p` (0..=100) of sorted values, interpolating linearly between closest ranks
/// (NumPy's default, so numbers can be checked against the thesis' Python tooling). The one
/// definition of a percentile in the project: the summary, the edge's status, benchmarks and
/// load tests all use it.
pub fn percentile(sorted: &[f64], p: f64) -> Option<f64> {
    let last = sorted.len().checked_sub(1)?;
    let rank = (p / 100.0).clamp(0.0, 1.0) * last as f64;
    let lo = rank.floor() as usize;
    let (a, b) = (*sorted.get(lo)?, *sorted.get(rank.ceil() as usize)?);
    Some(a + (b - a) * (rank - lo as f64))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{fix_row, hand_made, miss_row, origin};

    #[test]
    fn summary_of_hand_made_set() {
        let s = Summary::from_rows(&hand_made());
        assert_eq!((s.total, s.fixes, s.no_fix, s.with_truth), (5, 4, 1, 5));
        assert_eq!((s.localized, s.wrong_fixes), (3, 1));
        assert!((s.localized_pct.unwrap() - 60.0).abs() < 1e-9);
        assert!((s.mae_m.unwrap() - 2.0).abs() < 0.01);
        assert!((s.median_m.unwrap() - 2.5).abs() < 0.01);
        // Linear interpolation: 3 + 0.85 * (60 - 3).
        assert!((s.p95_m.unwrap() - 51.45).abs() < 0.05);
        assert!((s.latency_p50_ms.unwrap() - 30.5).abs() < 1e-9);
        assert!((s.latency_p95_ms.unwrap() - 48.5).abs() < 1e-9);
        let table = s.to_string();
        assert_eq!(table.lines().count(), 3);
        assert!(
            table.contains("| 60.0 |")
                && table.contains("2.00")
                && table.contains("localized <50 m")
        );
    }

    #[test]
    fn summary_of_empty_and_truthless_sets() {
        let empty = Summary::from_rows(&[]);
        assert_eq!(empty, Summary::default());
        assert!(empty.to_string().contains("n/a"));

        let s = Summary::from_rows(&[fix_row("a", origin(), None, 3), miss_row("b", None, 4)]);
        assert_eq!(
            (s.total, s.fixes, s.no_fix, s.with_truth, s.localized),
            (2, 1, 1, 0, 0)
        );
        assert_eq!((s.localized_pct, s.mae_m, s.p95_m), (None, None, None));
        let table = s.to_string();
        let values: Vec<&str> = table
            .lines()
            .nth(2)
            .unwrap()
            .split('|')
            .map(str::trim)
            .collect();
        assert_eq!(&values[1..5], ["2", "0", "n/a", "n/a"]);
    }

    #[test]
    fn percentile_interpolates() {
        assert_eq!(percentile(&[], 50.0), None);
        assert_eq!(percentile(&[7.0], 95.0), Some(7.0));
        assert_eq!(percentile(&[1.0, 2.0, 3.0, 4.0], 50.0), Some(2.5));
        assert_eq!(percentile(&[1.0, 2.0, 3.0, 4.0], 100.0), Some(4.0));
    }
}
