//! Evaluation report of a localization run against ground truth: the per-photo results CSV,
//! the summary row of the WildNav thesis' results table, and the thesis' figures as PNG.
//!
//! The thesis counts a photo as localized when its fix lies within [`LOCALIZED_THRESHOLD_M`]
//! of the true position, and reports the mean absolute error of those photos only; a fix
//! further away is a "wrong fix". Both are kept apart here because a wrong fix is worse than
//! a no-fix for a navigation filter.

use std::fmt;
use std::fs::File;
use std::io::BufWriter;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::outcome::{Fix, Outcome};
use crate::EngineError;
use wildfix_geo::LatLon;

/// A fix closer than this to the true position counts as localized (the thesis' criterion).
pub const LOCALIZED_THRESHOLD_M: f64 = 50.0;

/// The result of one photo of an evaluation run, with its true position when known.
#[derive(Debug, Clone, PartialEq)]
pub struct ResultRow {
    /// The photo's file name (as listed in the dataset).
    pub filename: String,
    /// What localizing the photo ended in.
    pub outcome: Outcome,
    /// The true position of the point below the drone, when the dataset has one.
    pub truth: Option<LatLon>,
}

impl ResultRow {
    /// Distance in metres between the fix and the true position; `None` without either.
    pub fn error_m(&self) -> Option<f64> {
        Some(self.fix()?.position.haversine(self.truth?).0)
    }

    fn fix(&self) -> Option<&Fix> {
        self.outcome.result.as_ref().ok()
    }
}

/// The column names of the results CSV, in order. Shared with the network drone agent so that
/// results from both front ends can be compared with the same tools.
pub fn results_csv_header() -> &'static [&'static str] {
    &[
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
    ]
}

/// The CSV fields of one row, matching [`results_csv_header`]. Fields that do not apply (the
/// fix of a no-fix, the reason of a fix, the truth when unknown) are empty strings.
pub fn row_fields(row: &ResultRow) -> Vec<String> {
    let empty = String::new;
    let (matched, calculated) = match &row.outcome.result {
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
                reason.to_string(),
            ],
        ),
    };
    let (lat, lon) = row.truth.map_or_else(
        || (empty(), empty()),
        |t| (format!("{:.7}", t.lat_deg()), format!("{:.7}", t.lon_deg())),
    );
    let mut fields = Vec::with_capacity(results_csv_header().len());
    fields.push(row.filename.clone());
    fields.push(matched.to_owned());
    fields.extend(calculated);
    fields.push(format!("{:.1}", ms(row.outcome.times.total)));
    fields.push(lat);
    fields.push(lon);
    fields.push(row.error_m().map_or_else(empty, |e| format!("{e:.2}")));
    fields
}

/// Writes one CSV row per photo, with the [`results_csv_header`] columns.
///
/// # Errors
/// [`EngineError::Io`] when the file cannot be created or written.
pub fn write_results_csv(path: &Path, rows: &[ResultRow]) -> Result<(), EngineError> {
    let file = File::create(path).map_err(|e| EngineError::io(path, e))?;
    let mut writer = csv::Writer::from_writer(BufWriter::new(file));
    writer
        .write_record(results_csv_header())
        .map_err(|e| csv_error(path, e))?;
    for row in rows {
        writer
            .write_record(row_fields(row))
            .map_err(|e| csv_error(path, e))?;
    }
    // Flush explicitly: errors on the implicit flush at drop would be lost.
    writer.flush().map_err(|e| EngineError::io(path, e))
}

fn csv_error(path: &Path, e: csv::Error) -> EngineError {
    let message = e.to_string();
    match e.into_kind() {
        csv::ErrorKind::Io(io) => EngineError::io(path, io),
        _ => EngineError::Invalid(format!("{}: {message}", path.display())),
    }
}

fn ms(d: std::time::Duration) -> f64 {
    d.as_secs_f64() * 1000.0
}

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
        let fixes = rows.iter().filter(|r| r.outcome.result.is_ok()).count();
        let with_truth = rows.iter().filter(|r| r.truth.is_some()).count();
        let errors = sorted(rows.iter().filter_map(ResultRow::error_m));
        let localized: Vec<f64> = errors
            .iter()
            .copied()
            .filter(|&e| e < LOCALIZED_THRESHOLD_M)
            .collect();
        let latencies = sorted(rows.iter().map(|r| ms(r.outcome.times.total)));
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

fn sorted(values: impl Iterator<Item = f64>) -> Vec<f64> {
    let mut v: Vec<f64> = values.collect();
    v.sort_by(f64::total_cmp);
    v
}

fn mean(values: &[f64]) -> Option<f64> {
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

/// Percentile `p` (0..=100) of sorted values, interpolating linearly between closest ranks
/// (NumPy's default, so numbers can be checked against the thesis' Python tooling).
fn percentile(sorted: &[f64], p: f64) -> Option<f64> {
    let last = sorted.len().checked_sub(1)?;
    let rank = (p / 100.0).clamp(0.0, 1.0) * last as f64;
    let lo = rank.floor() as usize;
    let (a, b) = (*sorted.get(lo)?, *sorted.get(rank.ceil() as usize)?);
    Some(a + (b - a) * (rank - lo as f64))
}

const PLOT_SIZE: (u32, u32) = (900, 700);
const FONT: &str = "sans-serif";
const MARGIN: u32 = 20;
const X_LABEL_AREA: u32 = 50;
const Y_LABEL_AREA: u32 = 80;
const TITLE_PX: u32 = 26;
const TRUE_COLOUR: RGBColor = RGBColor(31, 119, 180);
const FIX_COLOUR: RGBColor = RGBColor(214, 39, 40);
const GOOD_COLOUR: RGBColor = RGBColor(44, 160, 44);
const THRESHOLD_COLOUR: RGBColor = RGBColor(255, 127, 14);
const LINK_COLOUR: RGBColor = RGBColor(170, 170, 170);

const TRACK_TITLE: &str = "Computed vs true positions";
const ERROR_TITLE: &str = "Localization error per photo";
const BOX_TITLE: &str = "Localization error of all fixes";

/// A point in chart coordinates.
type Point = (f64, f64);
type Root<'a> = DrawingArea<BitMapBackend<'a>, Shift>;
type DrawResult = Result<(), Box<dyn std::error::Error>>;

/// Writes the thesis' figures into `dir` (created if missing) and returns their paths:
/// `track.png` (computed vs true positions, local metres east/north of the first true position,
/// or of the first fix when there is no truth), `error_per_photo.png` (error per photo with the
/// 50 m threshold) and `error_box.png` (box plot of the errors of all fixes, with the MAE).
/// A figure without data is still written, saying "no data", so the set of files is stable.
///
/// # Errors
/// [`EngineError::Io`] when `dir` or a file cannot be created or written,
/// [`EngineError::Image`] when plotting or PNG encoding fails.
pub fn write_plots(dir: &Path, rows: &[ResultRow]) -> Result<Vec<PathBuf>, EngineError> {
    std::fs::create_dir_all(dir).map_err(|e| EngineError::io(dir, e))?;
    let track = dir.join("track.png");
    plot_track(&track, rows)?;
    let per_photo = dir.join("error_per_photo.png");
    plot_error_per_photo(&per_photo, rows)?;
    let error_box = dir.join("error_box.png");
    plot_error_box(&error_box, rows)?;
    Ok(vec![track, per_photo, error_box])
}

fn plot_track(path: &Path, rows: &[ResultRow]) -> Result<(), EngineError> {
    let origin = rows
        .iter()
        .find_map(|r| r.truth)
        .or_else(|| rows.iter().find_map(|r| r.fix().map(|f| f.position)));
    let Some(origin) = origin else {
        return plot_no_data(path, TRACK_TITLE);
    };
    let en = |p: LatLon| {
        let o = origin.offset_to(p);
        (o.east.0, o.north.0)
    };
    let truth: Vec<Point> = rows.iter().filter_map(|r| r.truth).map(en).collect();
    let fixes: Vec<Point> = rows
        .iter()
        .filter_map(|r| r.fix())
        .map(|f| en(f.position))
        .collect();
    let misses: Vec<Point> = rows
        .iter()
        .filter(|r| r.outcome.result.is_err())
        .filter_map(|r| r.truth)
        .map(en)
        .collect();
    let links: Vec<Vec<Point>> = rows
        .iter()
        .filter_map(|r| Some(vec![en(r.fix()?.position), en(r.truth?)]))
        .collect();
    let all: Vec<Point> = truth.iter().chain(&fixes).copied().collect();

    render_png(path, |root| {
        let area = root.titled(TRACK_TITLE, (FONT, TITLE_PX))?;
        let (w, h) = area.dim_in_pixel();
        // Equal scale: metres per pixel must be the same on both axes, so the ranges follow
        // the plotting area's aspect ratio (area minus margins and label areas).
        let plot_px = (
            w.saturating_sub(2 * MARGIN + Y_LABEL_AREA),
            h.saturating_sub(2 * MARGIN + X_LABEL_AREA),
        );
        let (xr, yr) = equal_scale_ranges(&all, plot_px);
        let mut chart = ChartBuilder::on(&area)
            .margin(MARGIN)
            .x_label_area_size(X_LABEL_AREA)
            .y_label_area_size(Y_LABEL_AREA)
            .build_cartesian_2d(xr, yr)?;
        chart
            .configure_mesh()
            .x_desc("east of first true position (m)")
            .y_desc("north of first true position (m)")
            .label_style((FONT, 14))
            .axis_desc_style((FONT, 16))
            .draw()?;
        if !links.is_empty() {
            chart
                .draw_series(
                    links
                        .iter()
                        .map(|l| PathElement::new(l.clone(), LINK_COLOUR)),
                )?
                .label("fix error")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], LINK_COLOUR));
        }
        if !truth.is_empty() {
            chart
                .draw_series(LineSeries::new(
                    truth.iter().copied(),
                    TRUE_COLOUR.stroke_width(2),
                ))?
                .label("true track")
                .legend(|(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], TRUE_COLOUR.stroke_width(2))
                });
            chart.draw_series(
                truth
                    .iter()
                    .map(|&p| Circle::new(p, 3, TRUE_COLOUR.filled())),
            )?;
        }
        if !fixes.is_empty() {
            chart
                .draw_series(
                    fixes
                        .iter()
                        .map(|&p| Circle::new(p, 4, FIX_COLOUR.filled())),
                )?
                .label("computed fix")
                .legend(|(x, y)| Circle::new((x + 10, y), 4, FIX_COLOUR.filled()));
        }
        if !misses.is_empty() {
            chart
                .draw_series(
                    misses
                        .iter()
                        .map(|&p| Cross::new(p, 6, BLACK.stroke_width(2))),
                )?
                .label("no fix (at true position)")
                .legend(|(x, y)| Cross::new((x + 10, y), 6, BLACK.stroke_width(2)));
        }
        draw_legend(&mut chart)
    })
}

/// Ranges centred on the points, padded, and widened on one axis so that a metre is as many
/// pixels east as north in a plotting area of `plot_px`.
fn equal_scale_ranges(points: &[Point], plot_px: (u32, u32)) -> (Range<f64>, Range<f64>) {
    // Tracks shorter than this (one photo, hovering) still get a readable scale.
    const MIN_SPAN_M: f64 = 50.0;
    let (x0, x1, y0, y1) = points.iter().fold(
        (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ),
        |(x0, x1, y0, y1), &(x, y)| (x0.min(x), x1.max(x), y0.min(y), y1.max(y)),
    );
    let (cx, cy) = if points.is_empty() {
        (0.0, 0.0)
    } else {
        ((x0 + x1) / 2.0, (y0 + y1) / 2.0)
    };
    let mut span_x = ((x1 - x0) * 1.1).max(MIN_SPAN_M);
    let mut span_y = ((y1 - y0) * 1.1).max(MIN_SPAN_M);
    let aspect = f64::from(plot_px.0.max(1)) / f64::from(plot_px.1.max(1));
    if span_x / span_y < aspect {
        span_x = span_y * aspect;
    } else {
        span_y = span_x / aspect;
    }
    (
        cx - span_x / 2.0..cx + span_x / 2.0,
        cy - span_y / 2.0..cy + span_y / 2.0,
    )
}

fn plot_error_per_photo(path: &Path, rows: &[ResultRow]) -> Result<(), EngineError> {
    if rows.iter().all(|r| r.truth.is_none()) {
        return plot_no_data(path, ERROR_TITLE);
    }
    let errors: Vec<Point> = rows
        .iter()
        .enumerate()
        .filter_map(|(i, r)| Some((i as f64, r.error_m()?)))
        .collect();
    let misses: Vec<f64> = rows
        .iter()
        .enumerate()
        .filter(|(_, r)| r.outcome.result.is_err())
        .map(|(i, _)| i as f64)
        .collect();
    let (good, wrong): (Vec<Point>, Vec<Point>) =
        errors.iter().partition(|(_, e)| *e < LOCALIZED_THRESHOLD_M);
    // Wrong fixes can be kilometres off and would flatten every other bar: bars are cut at
    // a few times the threshold and labelled with their value instead.
    let bar_cap = 4.0 * LOCALIZED_THRESHOLD_M;
    let max_error = errors.iter().map(|&(_, e)| e).fold(0.0, f64::max);
    // Headroom above the bars keeps them and the cut labels below the legend.
    let y_max = max_error.clamp(LOCALIZED_THRESHOLD_M, bar_cap) / 0.7;
    let cut: Vec<Point> = wrong
        .iter()
        .copied()
        .filter(|&(_, e)| e > bar_cap)
        .collect();
    let x_range = -0.5..rows.len() as f64 - 0.5;
    let bar = |&(i, e): &Point, colour: RGBColor| {
        Rectangle::new([(i - 0.4, 0.0), (i + 0.4, e.min(bar_cap))], colour.filled())
    };

    render_png(path, |root| {
        let area = root.titled(ERROR_TITLE, (FONT, TITLE_PX))?;
        let mut chart = ChartBuilder::on(&area)
            .margin(MARGIN)
            .x_label_area_size(X_LABEL_AREA)
            .y_label_area_size(Y_LABEL_AREA)
            .build_cartesian_2d(x_range.clone(), 0.0..y_max)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            // Photo indices are integers; plotters may pick fractional tick positions.
            .x_label_formatter(&|x| {
                if (x - x.round()).abs() < 1e-9 {
                    format!("{x:.0}")
                } else {
                    String::new()
                }
            })
            .x_desc("photo index")
            .y_desc("error (m)")
            .label_style((FONT, 14))
            .axis_desc_style((FONT, 16))
            .draw()?;
        if !good.is_empty() {
            chart
                .draw_series(good.iter().map(|p| bar(p, GOOD_COLOUR)))?
                .label("fix < 50 m")
                .legend(|(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 15, y + 5)], GOOD_COLOUR.filled())
                });
        }
        if !wrong.is_empty() {
            chart
                .draw_series(wrong.iter().map(|p| bar(p, FIX_COLOUR)))?
                .label("wrong fix >= 50 m")
                .legend(|(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 15, y + 5)], FIX_COLOUR.filled())
                });
        }
        if !misses.is_empty() {
            chart
                .draw_series(
                    misses
                        .iter()
                        .map(|&i| Cross::new((i, 0.0), 6, BLACK.stroke_width(2))),
                )?
                .label("no fix")
                .legend(|(x, y)| Cross::new((x + 10, y), 6, BLACK.stroke_width(2)));
        }
        chart
            .draw_series(LineSeries::new(
                [
                    (x_range.start, LOCALIZED_THRESHOLD_M),
                    (x_range.end, LOCALIZED_THRESHOLD_M),
                ],
                THRESHOLD_COLOUR.stroke_width(2),
            ))?
            .label("50 m threshold")
            .legend(|(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], THRESHOLD_COLOUR.stroke_width(2))
            });
        draw_legend(&mut chart)?;
        let value_style =
            TextStyle::from((FONT, 14).into_font()).pos(Pos::new(HPos::Center, VPos::Bottom));
        chart
            .draw_series(cut.iter().map(|&(i, e)| {
                Text::new(format!("{e:.0} m"), (i, bar_cap), value_style.clone())
            }))?;
        Ok(())
    })
}

fn plot_error_box(path: &Path, rows: &[ResultRow]) -> Result<(), EngineError> {
    let errors = sorted(rows.iter().filter_map(ResultRow::error_m));
    let (Some(q1), Some(median), Some(q3)) = (
        percentile(&errors, 25.0),
        percentile(&errors, 50.0),
        percentile(&errors, 75.0),
    ) else {
        return plot_no_data(path, BOX_TITLE);
    };
    let iqr = q3 - q1;
    let fences = q1 - 1.5 * iqr..=q3 + 1.5 * iqr;
    // Whiskers end at the most extreme errors inside the fences; the rest are outliers.
    let inside = || errors.iter().copied().filter(|e| fences.contains(e));
    let whisker_lo = inside().fold(q1, f64::min);
    let whisker_hi = inside().fold(q3, f64::max);
    let outliers: Vec<f64> = errors
        .iter()
        .copied()
        .filter(|e| !fences.contains(e))
        .collect();
    let summary = Summary::from_rows(rows);
    // As in the per-photo plot, far-off wrong fixes would flatten the box: outliers beyond
    // a few times the upper whisker are summarised at the top edge instead of plotted.
    let cap = (3.0 * whisker_hi).max(1.0);
    let (shown, beyond): (Vec<f64>, Vec<f64>) = outliers.iter().partition(|&&e| e <= cap);
    let y_max = shown.iter().fold(whisker_hi, |m, &e| m.max(e)).max(1.0) * 1.15;
    let stats = [
        format!("fixes with truth: {}", errors.len()),
        match summary.mae_m {
            Some(mae) => format!("MAE (localized < 50 m): {mae:.2} m"),
            None => "MAE (localized < 50 m): n/a".to_owned(),
        },
        format!("median: {median:.2} m, IQR: {q1:.2} - {q3:.2} m"),
        format!("outliers (> 1.5 IQR): {}", outliers.len()),
    ];

    render_png(path, |root| {
        let area = root.titled(BOX_TITLE, (FONT, TITLE_PX))?;
        let mut chart = ChartBuilder::on(&area)
            .margin(MARGIN)
            .x_label_area_size(X_LABEL_AREA)
            .y_label_area_size(Y_LABEL_AREA)
            .build_cartesian_2d(-1.0..1.0, 0.0..y_max)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_label_formatter(&|_| String::new())
            .x_desc("all fixes with ground truth")
            .y_desc("error (m)")
            .label_style((FONT, 14))
            .axis_desc_style((FONT, 16))
            .draw()?;
        let line = |points: Vec<Point>| PathElement::new(points, BLACK.stroke_width(2));
        chart.draw_series([Rectangle::new(
            [(-0.2, q1), (0.2, q3)],
            TRUE_COLOUR.mix(0.35).filled(),
        )])?;
        chart.draw_series([Rectangle::new(
            [(-0.2, q1), (0.2, q3)],
            BLACK.stroke_width(2),
        )])?;
        chart.draw_series([PathElement::new(
            vec![(-0.2, median), (0.2, median)],
            FIX_COLOUR.stroke_width(3),
        )])?;
        chart.draw_series([
            line(vec![(0.0, q3), (0.0, whisker_hi)]),
            line(vec![(0.0, q1), (0.0, whisker_lo)]),
            line(vec![(-0.1, whisker_hi), (0.1, whisker_hi)]),
            line(vec![(-0.1, whisker_lo), (0.1, whisker_lo)]),
        ])?;
        chart.draw_series(
            shown
                .iter()
                .map(|&e| Circle::new((0.0, e), 4, BLACK.stroke_width(1))),
        )?;
        if let Some(&farthest) = beyond.last() {
            let top = y_max * 0.97;
            chart.draw_series([TriangleMarker::new((0.0, top), 7, BLACK.filled())])?;
            chart.draw_series([Text::new(
                format!("{} more outlier(s), up to {farthest:.0} m", beyond.len()),
                (-0.05, top),
                TextStyle::from((FONT, 15).into_font()).pos(Pos::new(HPos::Right, VPos::Center)),
            )])?;
        }
        if LOCALIZED_THRESHOLD_M < y_max {
            chart.draw_series(LineSeries::new(
                [(-1.0, LOCALIZED_THRESHOLD_M), (1.0, LOCALIZED_THRESHOLD_M)],
                THRESHOLD_COLOUR.stroke_width(2),
            ))?;
            chart.draw_series([Text::new(
                "50 m threshold",
                (-0.95, LOCALIZED_THRESHOLD_M),
                TextStyle::from((FONT, 15).into_font()).pos(Pos::new(HPos::Left, VPos::Bottom)),
            )])?;
        }
        let (_, top) = chart.backend_coord(&(0.3, y_max));
        let (left, _) = chart.backend_coord(&(0.3, 0.0));
        for (i, text) in stats.iter().enumerate() {
            area.draw(&Text::new(
                text.as_str(),
                (left, top + 10 + 22 * i as i32),
                (FONT, 17),
            ))?;
        }
        Ok(())
    })
}

fn draw_legend<'a, 'b: 'a>(
    chart: &mut ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
) -> DrawResult {
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((FONT, 16))
        .draw()?;
    Ok(())
}

fn plot_no_data(path: &Path, title: &str) -> Result<(), EngineError> {
    render_png(path, |root| {
        let area = root.titled(title, (FONT, TITLE_PX))?;
        let (w, h) = area.dim_in_pixel();
        let style =
            TextStyle::from((FONT, 36).into_font()).pos(Pos::new(HPos::Center, VPos::Center));
        area.draw(&Text::new("no data", (w as i32 / 2, h as i32 / 2), style))?;
        Ok(())
    })
}

/// Draws into an in-memory RGB buffer and saves it with the `image` crate, so that write
/// errors keep their `io::Error` and nothing is written on a failed drawing.
fn render_png(path: &Path, draw: impl FnOnce(&Root<'_>) -> DrawResult) -> Result<(), EngineError> {
    register_dejavu()?;
    let (w, h) = PLOT_SIZE;
    let drawing_error = |e: &dyn fmt::Display| EngineError::Image {
        path: path.to_path_buf(),
        reason: format!("drawing plot: {e}"),
    };
    let mut buffer = vec![0u8; w as usize * h as usize * 3];
    {
        let backend: BitMapBackend<'_> =
            BitMapBackend::with_buffer_and_format(&mut buffer, PLOT_SIZE)
                .map_err(|e| drawing_error(&e))?;
        let root = backend.into_drawing_area();
        root.fill(&WHITE).map_err(|e| drawing_error(&e))?;
        draw(&root).map_err(|e| drawing_error(&e))?;
        root.present().map_err(|e| drawing_error(&e))?;
    }
    let image = image::RgbImage::from_raw(w, h, buffer).ok_or_else(|| EngineError::Image {
        path: path.to_path_buf(),
        reason: "plot buffer does not match the image size".to_owned(),
    })?;
    image
        .save_with_format(path, image::ImageFormat::Png)
        .map_err(|e| match e {
            image::ImageError::IoError(io) => EngineError::io(path, io),
            other => EngineError::Image {
                path: path.to_path_buf(),
                reason: other.to_string(),
            },
        })
}

/// plotters' ab_glyph text rendering knows no system fonts: the font is embedded and
/// registered once per process.
fn register_dejavu() -> Result<(), EngineError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font(
            FONT,
            FontStyle::Normal,
            include_bytes!("../assets/DejaVuSans.ttf"),
        )
        .is_ok()
    });
    if ok {
        Ok(())
    } else {
        Err(EngineError::Invalid(
            "the embedded DejaVu Sans font was rejected by plotters".to_owned(),
        ))
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use super::*;
    use crate::outcome::{NoFixReason, StageTimes};
    use wildfix_geo::{EastNorth, Heading, Metres};

    fn origin() -> LatLon {
        LatLon::new(60.403, 22.462).unwrap()
    }

    fn at(east: f64, north: f64) -> LatLon {
        origin()
            .moved_by(EastNorth {
                east: Metres(east),
                north: Metres(north),
            })
            .unwrap()
    }

    fn times(ms: u64) -> StageTimes {
        StageTimes {
            total: Duration::from_micros(ms * 1000 + 500),
            ..StageTimes::default()
        }
    }

    fn fix_row(name: &str, fix_at: LatLon, truth: Option<LatLon>, ms: u64) -> ResultRow {
        ResultRow {
            filename: name.to_owned(),
            outcome: Outcome {
                result: Ok(Fix {
                    position: fix_at,
                    error_estimate: Metres(4.25),
                    confidence: 0.875,
                    heading: Heading::from_degrees(93.25).unwrap(),
                    inliers: 57,
                }),
                times: times(ms),
            },
            truth,
        }
    }

    fn miss_row(name: &str, truth: Option<LatLon>, ms: u64) -> ResultRow {
        ResultRow {
            filename: name.to_owned(),
            outcome: Outcome {
                result: Err(NoFixReason::TooFewInliers {
                    found: 3,
                    needed: 12,
                }),
                times: times(ms),
            },
            truth,
        }
    }

    /// Errors 1, 2, 3 and 60 m plus one no-fix, all with truth.
    fn hand_made() -> Vec<ResultRow> {
        let t = origin();
        vec![
            fix_row("a.jpg", at(0.0, 1.0), Some(t), 10),
            fix_row("b.jpg", at(2.0, 0.0), Some(t), 20),
            fix_row("c.jpg", at(0.0, -3.0), Some(t), 30),
            fix_row("d.jpg", at(-60.0, 0.0), Some(t), 40),
            miss_row("e.jpg", Some(t), 50),
        ]
    }

    fn scratch_dir(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("wildfix-report-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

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
             Heading_deg,Inliers,Reason,Latency_ms,Latitude,Longitude,Meters_Error"
        );
        let records: Vec<csv::StringRecord> = reader.records().map(Result::unwrap).collect();
        assert_eq!(records.len(), 3);
        for r in &records {
            assert_eq!(r.len(), results_csv_header().len());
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
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn csv_write_error_names_the_path() {
        let path = Path::new("/nonexistent-wildfix-dir/results.csv");
        match write_results_csv(path, &[]) {
            Err(EngineError::Io { path: p, .. }) => assert_eq!(p, path),
            other => panic!("expected an I/O error, got {other:?}"),
        }
    }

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

    fn assert_pngs(paths: &[PathBuf]) {
        let names: Vec<_> = paths
            .iter()
            .filter_map(|p| p.file_name()?.to_str())
            .collect();
        assert_eq!(names, ["track.png", "error_per_photo.png", "error_box.png"]);
        for p in paths {
            let img = image::open(p).unwrap();
            assert_eq!((img.width(), img.height()), PLOT_SIZE, "{}", p.display());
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
