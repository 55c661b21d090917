//! `track.png`: computed fixes against the true track, in local metres.

use std::ops::Range;
use std::path::Path;

use plotters::prelude::*;
use wildfix_dataset::ResultRow;
use wildfix_geo::LatLon;

use crate::render::*;
use crate::PlotError;

pub(crate) fn plot_track(path: &Path, rows: &[ResultRow]) -> Result<(), PlotError> {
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
        .filter(|r| r.result.is_err())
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
