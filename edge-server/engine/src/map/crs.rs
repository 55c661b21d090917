//! Coordinate reference systems of map sources, by EPSG code, and their conversion to and
//! from WGS-84 latitude/longitude (proj4rs: a pure-Rust PROJ.4 with the EPSG table, so no
//! system PROJ library is needed).

use proj4rs::Proj;

use crate::EngineError;
use wildfix_geo::LatLon;

/// EPSG code of WGS-84 geographic coordinates.
pub const WGS84: u16 = 4326;
/// EPSG code of Web Mercator (XYZ and MBTiles tiles).
pub const WEB_MERCATOR: u16 = 3857;

/// A CRS known by its EPSG code, ready to convert coordinates.
pub struct Crs {
    epsg: u16,
    proj: Proj,
    wgs84: Proj,
}

impl std::fmt::Debug for Crs {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "EPSG:{}", self.epsg)
    }
}

impl Crs {
    /// The CRS of an EPSG code; an error naming the code when it is unknown or needs datum
    /// grids that are not available.
    pub fn from_epsg(epsg: u16) -> Result<Self, EngineError> {
        let unknown = |why: String| {
            EngineError::Map(format!(
                "EPSG:{epsg} is not supported ({why}); reproject the map to WGS-84 (EPSG:4326), \
                 Web Mercator (EPSG:3857) or its UTM zone, e.g. `gdalwarp -t_srs EPSG:32634`"
            ))
        };
        let proj = Proj::from_epsg_code(epsg).map_err(|e| unknown(e.to_string()))?;
        if !proj.has_inverse() || !proj.has_forward() {
            return Err(unknown("the projection has no inverse".into()));
        }
        let wgs84 = Proj::from_epsg_code(WGS84).expect("EPSG:4326 is in the table");
        let crs = Self { epsg, proj, wgs84 };
        // Datum grids or unsupported parameters only fail on use: try one point now.
        crs.from_latlon(LatLon::new(0.0, 0.0).expect("valid"))
            .map_err(|e| unknown(e.to_string()))?;
        Ok(crs)
    }

    /// The EPSG code.
    pub fn epsg(&self) -> u16 {
        self.epsg
    }

    /// True for a geographic CRS (coordinates in degrees of longitude and latitude).
    pub fn is_geographic(&self) -> bool {
        self.proj.is_latlong()
    }

    /// Source coordinates (x east / longitude, y north / latitude; degrees for a geographic CRS,
    /// the CRS's units otherwise) to WGS-84.
    pub fn to_latlon(&self, x: f64, y: f64) -> Result<LatLon, EngineError> {
        let mut p = if self.is_geographic() {
            (x.to_radians(), y.to_radians(), 0.0)
        } else {
            (x, y, 0.0)
        };
        proj4rs::transform::transform(&self.proj, &self.wgs84, &mut p)
            .map_err(|e| EngineError::Map(format!("EPSG:{}: ({x}, {y}): {e}", self.epsg)))?;
        LatLon::new(p.1.to_degrees(), p.0.to_degrees())
            .map_err(|e| EngineError::Map(format!("EPSG:{}: ({x}, {y}): {e}", self.epsg)))
    }

    /// WGS-84 to source coordinates (the inverse of [`Crs::to_latlon`]).
    pub fn from_latlon(&self, p: LatLon) -> Result<(f64, f64), EngineError> {
        let mut q = (p.lon_deg().to_radians(), p.lat_deg().to_radians(), 0.0);
        proj4rs::transform::transform(&self.wgs84, &self.proj, &mut q)
            .map_err(|e| EngineError::Map(format!("EPSG:{}: {p:?}: {e}", self.epsg)))?;
        if self.is_geographic() {
            Ok((q.0.to_degrees(), q.1.to_degrees()))
        } else {
            Ok((q.0, q.1))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utm_and_web_mercator_round_trip_within_a_millimetre() {
        let p = LatLon::new(60.4032, 22.4623).unwrap();
        for epsg in [WGS84, WEB_MERCATOR, 32634, 32635] {
            let crs = Crs::from_epsg(epsg).unwrap();
            let (x, y) = crs.from_latlon(p).unwrap();
            let back = crs.to_latlon(x, y).unwrap();
            assert!(p.haversine(back).0 < 1e-3, "EPSG:{epsg}: {back:?}");
        }
        // In UTM 34N the point is about 580 km east and 6697 km north (GDAL's values are checked
        // in tests/tests/map_sources.rs).
        let (e, n) = Crs::from_epsg(32634).unwrap().from_latlon(p).unwrap();
        assert!((e - 580_293.0).abs() < 2_000.0 && (n - 6_697_000.0).abs() < 2_000.0);
        // Web Mercator y is the spherical Mercator of the latitude.
        let (x, y) = Crs::from_epsg(WEB_MERCATOR)
            .unwrap()
            .from_latlon(p)
            .unwrap();
        let r = 6_378_137.0;
        assert!((x - r * 22.4623f64.to_radians()).abs() < 1e-3);
        let merc = r
            * (std::f64::consts::FRAC_PI_4 + 60.4032f64.to_radians() / 2.0)
                .tan()
                .ln();
        assert!((y - merc).abs() < 1e-3, "{y} {merc}");
    }

    #[test]
    fn unknown_code_is_an_error_naming_it() {
        let err = Crs::from_epsg(1).unwrap_err().to_string();
        assert!(err.contains("EPSG:1 "), "{err}");
    }
}
