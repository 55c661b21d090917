//! What every figure shares: size, fonts, colours, the legend, the "no data" figure, and
//! drawing into memory before saving as PNG.

use std::fmt;
use std::path::Path;
use std::sync::OnceLock;

use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::PlotError;

pub(crate) const PLOT_SIZE: (u32, u32) = (900, 700);
pub(crate) const FONT: &str = "sans-serif";
pub(crate) const MARGIN: u32 = 20;
pub(crate) const X_LABEL_AREA: u32 = 50;
pub(crate) const Y_LABEL_AREA: u32 = 80;
pub(crate) const TITLE_PX: u32 = 26;
pub(crate) const TRUE_COLOUR: RGBColor = RGBColor(31, 119, 180);
pub(crate) const FIX_COLOUR: RGBColor = RGBColor(214, 39, 40);
pub(crate) const GOOD_COLOUR: RGBColor = RGBColor(44, 160, 44);
pub(crate) const THRESHOLD_COLOUR: RGBColor = RGBColor(255, 127, 14);
pub(crate) const LINK_COLOUR: RGBColor = RGBColor(170, 170, 170);

pub(crate) const TRACK_TITLE: &str = "Computed vs true positions";
pub(crate) const ERROR_TITLE: &str = "Localization error per photo";
pub(crate) const BOX_TITLE: &str = "Localization error of all fixes";

/// A point in chart coordinates.
pub(crate) type Point = (f64, f64);
pub(crate) type Root<'a> = DrawingArea<BitMapBackend<'a>, Shift>;
pub(crate) type DrawResult = Result<(), Box<dyn std::error::Error>>;

pub(crate) fn draw_legend<'a, 'b: 'a>(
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

pub(crate) fn plot_no_data(path: &Path, title: &str) -> Result<(), PlotError> {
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
pub(crate) fn render_png(
    path: &Path,
    draw: impl FnOnce(&Root<'_>) -> DrawResult,
) -> Result<(), PlotError> {
    register_dejavu()?;
    let (w, h) = PLOT_SIZE;
    let drawing_error = |e: &dyn fmt::Display| PlotError::Render {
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
    let image = image::RgbImage::from_raw(w, h, buffer).ok_or_else(|| PlotError::Render {
        path: path.to_path_buf(),
        reason: "plot buffer does not match the image size".to_owned(),
    })?;
    image
        .save_with_format(path, image::ImageFormat::Png)
        .map_err(|e| match e {
            image::ImageError::IoError(source) => PlotError::Io {
                path: path.to_path_buf(),
                source,
            },
            other => PlotError::Render {
                path: path.to_path_buf(),
                reason: other.to_string(),
            },
        })
}

/// plotters' ab_glyph text rendering knows no system fonts: the font is embedded and
/// registered once per process.
fn register_dejavu() -> Result<(), PlotError> {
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
        Err(PlotError::Font)
    }
}
