//! `error_per_photo.png`: the error of each photo against the 50 m threshold.

use std::path::Path;

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use wildfix_dataset::{ResultRow, LOCALIZED_THRESHOLD_M};

use crate::render::*;
use crate::PlotError;

pub(crate) fn plot_error_per_photo(path: &Path, rows: &[ResultRow]) -> Result<(), PlotError> {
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
        .filter(|(_, r)| r.result.is_err())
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
