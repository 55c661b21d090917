//! The area an edge worker holds. Positions, lengths and angles are `wildfix-geo`'s types:
//! a [`LatLon`] is range-checked when it is decoded.

use serde::{Deserialize, Serialize};
use wildfix_geo::LatLon;

use crate::error::{check_f64, ProtocolError};

/// A latitude/longitude box: the part of the map an edge worker holds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GeoBox {
    /// North-west corner (largest latitude, smallest longitude).
    pub north_west: LatLon,
    /// South-east corner (smallest latitude, largest longitude).
    pub south_east: LatLon,
}

impl GeoBox {
    /// Whether `p` lies inside the box, edges included.
    pub fn contains(&self, p: LatLon) -> bool {
        (self.south_east.lat_deg()..=self.north_west.lat_deg()).contains(&p.lat_deg())
            && (self.north_west.lon_deg()..=self.south_east.lon_deg()).contains(&p.lon_deg())
    }

    /// Check that north-west is north and west of south-east (the corners are valid
    /// positions by construction).
    pub(crate) fn check(&self, field: &'static str) -> Result<(), ProtocolError> {
        let ordered = self.north_west.lat_deg() >= self.south_east.lat_deg()
            && self.north_west.lon_deg() <= self.south_east.lon_deg();
        check_f64(
            field,
            self.north_west.lat_deg() - self.south_east.lat_deg(),
            |_| ordered,
            "north-west corner north and west of the south-east corner",
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn geobox_contains_and_checks_order() {
        let b = GeoBox {
            north_west: LatLon::new(60.41, 22.44).unwrap(),
            south_east: LatLon::new(60.40, 22.46).unwrap(),
        };
        b.check("coverage").unwrap();
        assert!(b.contains(LatLon::new(60.405, 22.45).unwrap()));
        assert!(!b.contains(LatLon::new(60.42, 22.45).unwrap()));
        assert!(!b.contains(LatLon::new(60.405, 22.47).unwrap()));
        let flipped = GeoBox {
            north_west: b.south_east,
            south_east: b.north_west,
        };
        assert!(flipped.check("coverage").is_err());
    }
}
