//! `error_box.png`: a box plot of the errors of all fixes, with the MAE.

use std::path::Path;

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use wildfix_dataset::summary::{percentile, sorted};
use wildfix_dataset::{ResultRow, Summary, LOCALIZED_THRESHOLD_M};

use crate::render::*;
use crate::PlotError;

pub(crate) fn plot_error_box(path: &Path, rows: &[ResultRow]) -> Result<(), PlotError> {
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
