//! The localizability layer as files for GIS tools (QGIS, GDAL): the scores as a GeoTIFF and
//! the poor cells as GeoJSON, both in WGS 84 lat/lon.

use std::io::Cursor;
use std::path::Path;

use serde_json::{json, Value};
use tiff::encoder::{colortype::Gray32Float, TiffEncoder};
use tiff::tags::Tag;

use super::{CellClass, Extent, Localizability};
use crate::EngineError;

/// The GeoTIFF's value where a cell has no imagery (its GDAL_NODATA).
pub const NODATA: f32 = -1.0;

/// GeoKeyDirectory (GeoTIFF 1.0): version 1.1.0 with 3 keys, then per key its id, where the
/// value is (0: in the entry itself), count 1, value. Keys in id order.
const GEO_KEYS: [u16; 16] = [
    1, 1, 0, 3, //
    1024, 0, 1, 2, // GTModelTypeGeoKey: ModelTypeGeographic (lat/lon)
    1025, 0, 1, 1, // GTRasterTypeGeoKey: RasterPixelIsArea (a value covers its cell)
    2048, 0, 1, 4326, // GeographicTypeGeoKey: WGS 84
];

/// The cells' scores as a one-band Float32 GeoTIFF, [`NODATA`] without imagery, one pixel
/// per cell, georeferenced by a tie point at the grid's north-west corner and the cell's
/// size in degrees (the grid is linear in lat/lon and north-up, so this is exact).
pub fn geotiff(layer: &Localizability) -> Result<Vec<u8>, String> {
    let grid = &layer.grid;
    let e = grid.extent().ok_or("the grid reaches past valid lat/lon")?;
    let scale = [
        (e.east - e.west) / f64::from(grid.cols),
        (e.north - e.south) / f64::from(grid.rows),
        0.0,
    ];
    let tiepoint = [0.0, 0.0, 0.0, e.west, e.north, 0.0];
    let data: Vec<f32> = layer
        .cells
        .iter()
        .map(|c| match c.class {
            CellClass::NoImagery => NODATA,
            _ => c.score,
        })
        .collect();
    let mut out = Cursor::new(Vec::new());
    let write = |out: &mut Cursor<Vec<u8>>| -> tiff::TiffResult<()> {
        let mut tiff = TiffEncoder::new(out)?;
        let mut image = tiff.new_image::<Gray32Float>(grid.cols, grid.rows)?;
        let dir = image.encoder();
        dir.write_tag(Tag::ModelPixelScaleTag, &scale[..])?;
        dir.write_tag(Tag::ModelTiepointTag, &tiepoint[..])?;
        dir.write_tag(Tag::GeoKeyDirectoryTag, &GEO_KEYS[..])?;
        dir.write_tag(Tag::GdalNodata, NODATA.to_string().as_str())?;
        image.write_data(&data)
    };
    write(&mut out).map_err(|e| e.to_string())?;
    Ok(out.into_inner())
}

/// The poor cells as an RFC 7946 FeatureCollection: one Polygon per cell (lon, lat; the
/// ring counter-clockwise), with its score, class, texture, distinctiveness, keypoints,
/// share on imagery and column/row in the GeoTIFF.
pub fn low_confidence_geojson(layer: &Localizability) -> Result<String, String> {
    let round = |v: f32| (f64::from(v) * 1e4).round() / 1e4;
    let mut features = Vec::new();
    for (i, cell) in layer.cells.iter().enumerate() {
        if cell.class != CellClass::Poor {
            continue;
        }
        let Extent {
            west,
            south,
            east,
            north,
        } = layer
            .grid
            .cell_extent(i)
            .ok_or("a cell reaches past valid lat/lon")?;
        let ring = json!([
            [west, south],
            [east, south],
            [east, north],
            [west, north],
            [west, south]
        ]);
        features.push(json!({
            "type": "Feature",
            "geometry": { "type": "Polygon", "coordinates": [ring] },
            "properties": {
                "score": round(cell.score),
                "class": cell.class.name(),
                "texture": round(cell.texture),
                "distinctiveness": round(cell.distinctiveness),
                "keypoints": cell.keypoints,
                "covered": round(cell.covered),
                "col": i % layer.grid.cols as usize,
                "row": i / layer.grid.cols as usize,
            },
        }));
    }
    let collection: Value = json!({
        "type": "FeatureCollection",
        "name": "low-confidence cells",
        "features": features,
    });
    Ok(collection.to_string())
}

/// Writes [`geotiff`] to `tif` and [`low_confidence_geojson`] to `geojson`.
pub fn save(layer: &Localizability, tif: &Path, geojson: &Path) -> Result<(), EngineError> {
    let invalid =
        |path: &Path, why: String| EngineError::Invalid(format!("{}: {why}", path.display()));
    let bytes = geotiff(layer).map_err(|why| invalid(tif, why))?;
    std::fs::write(tif, bytes).map_err(|e| EngineError::io(tif, e))?;
    let text = low_confidence_geojson(layer).map_err(|why| invalid(geojson, why))?;
    std::fs::write(geojson, text).map_err(|e| EngineError::io(geojson, e))
}
