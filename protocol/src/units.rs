//! Unit-carrying newtypes, so a latitude can't be passed as a longitude or
//! metres as degrees. They are plain wrappers (postcard encodes them as the
//! bare `f64`); ranges are checked by the message that holds them.

use serde::{Deserialize, Serialize};

use crate::error::{check_f64, ProtocolError};

/// An angle in degrees.
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd, Default, Serialize, Deserialize)]
pub struct Degrees(pub f64);

/// A length in metres.
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd, Default, Serialize, Deserialize)]
pub struct Metres(pub f64);

/// A WGS-84 position. Named fields because lat/lon order is the classic swap.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct GeoPoint {
    /// Latitude in degrees, north positive, in [-90, 90].
    pub lat_deg: f64,
    /// Longitude in degrees, east positive, in [-180, 180].
    pub lon_deg: f64,
}

impl GeoPoint {
    /// Check that both coordinates are finite and in range.
    pub fn validate(&self) -> Result<(), ProtocolError> {
        self.check("lat_deg", "lon_deg")
    }

    /// [`GeoPoint::validate`] naming the fields as the containing message knows them.
    pub(crate) fn check(
        &self,
        lat_field: &'static str,
        lon_field: &'static str,
    ) -> Result<(), ProtocolError> {
        check_f64(
            lat_field,
            self.lat_deg,
            |v| (-90.0..=90.0).contains(&v),
            "[-90, 90]",
        )?;
        check_f64(
            lon_field,
            self.lon_deg,
            |v| (-180.0..=180.0).contains(&v),
            "[-180, 180]",
        )
    }
}

/// A latitude/longitude box: the part of the map an edge worker holds.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct GeoBox {
    /// North-west corner (largest latitude, smallest longitude).
    pub north_west: GeoPoint,
    /// South-east corner (smallest latitude, largest longitude).
    pub south_east: GeoPoint,
}

impl GeoBox {
    /// Whether `p` lies inside the box, edges included.
    pub fn contains(&self, p: GeoPoint) -> bool {
        (self.south_east.lat_deg..=self.north_west.lat_deg).contains(&p.lat_deg)
            && (self.north_west.lon_deg..=self.south_east.lon_deg).contains(&p.lon_deg)
    }

    /// Check both corners and that north-west is north and west of south-east.
    pub(crate) fn check(&self, field: &'static str) -> Result<(), ProtocolError> {
        self.north_west.check(field, field)?;
        self.south_east.check(field, field)?;
        let ordered = self.north_west.lat_deg >= self.south_east.lat_deg
            && self.north_west.lon_deg <= self.south_east.lon_deg;
        check_f64(
            field,
            self.north_west.lat_deg - self.south_east.lat_deg,
            |_| ordered,
            "north-west corner north and west of the south-east corner",
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn geopoint_ranges() {
        let ok = |lat, lon| {
            GeoPoint {
                lat_deg: lat,
                lon_deg: lon,
            }
            .validate()
        };
        assert!(ok(47.37, 8.54).is_ok());
        assert!(ok(-90.0, 180.0).is_ok());
        assert!(matches!(
            ok(90.1, 0.0),
            Err(ProtocolError::OutOfRange {
                field: "lat_deg",
                ..
            })
        ));
        assert!(matches!(
            ok(0.0, -180.5),
            Err(ProtocolError::OutOfRange {
                field: "lon_deg",
                ..
            })
        ));
        assert!(matches!(
            ok(f64::NAN, 0.0),
            Err(ProtocolError::NotFinite { field: "lat_deg" })
        ));
        assert!(matches!(
            ok(0.0, f64::INFINITY),
            Err(ProtocolError::NotFinite { field: "lon_deg" })
        ));
    }

    #[test]
    fn geobox_contains_and_checks_order() {
        let b = GeoBox {
            north_west: GeoPoint {
                lat_deg: 60.41,
                lon_deg: 22.44,
            },
            south_east: GeoPoint {
                lat_deg: 60.40,
                lon_deg: 22.46,
            },
        };
        b.check("coverage").unwrap();
        assert!(b.contains(GeoPoint {
            lat_deg: 60.405,
            lon_deg: 22.45
        }));
        assert!(!b.contains(GeoPoint {
            lat_deg: 60.42,
            lon_deg: 22.45
        }));
        assert!(!b.contains(GeoPoint {
            lat_deg: 60.405,
            lon_deg: 22.47
        }));
        let flipped = GeoBox {
            north_west: b.south_east,
            south_east: b.north_west,
        };
        assert!(flipped.check("coverage").is_err());
    }
}
