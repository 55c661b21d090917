//! The check of the area an edge worker holds (a `wildfix_geo::Area`). Positions, lengths
//! and angles are `wildfix-geo`'s types: a `LatLon` is range-checked when it is decoded.

use wildfix_geo::Area;

use crate::error::{check_f64, ProtocolError};

/// Checks that an area's north-west corner is north and west of its south-east one (the
/// corners are valid positions by construction): the part of the map an edge worker holds.
pub(crate) fn check_area(area: &Area, field: &'static str) -> Result<(), ProtocolError> {
    let ordered = area.north_west.lat_deg() >= area.south_east.lat_deg()
        && area.north_west.lon_deg() <= area.south_east.lon_deg();
    check_f64(
        field,
        area.north_west.lat_deg() - area.south_east.lat_deg(),
        |_| ordered,
        "north-west corner north and west of the south-east corner",
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn area_contains_and_checks_order() {
        use wildfix_geo::LatLon;
        let b = Area {
            north_west: LatLon::new(60.41, 22.44).unwrap(),
            south_east: LatLon::new(60.40, 22.46).unwrap(),
        };
        check_area(&b, "coverage").unwrap();
        assert!(b.contains(LatLon::new(60.405, 22.45).unwrap()));
        assert!(!b.contains(LatLon::new(60.42, 22.45).unwrap()));
        assert!(!b.contains(LatLon::new(60.405, 22.47).unwrap()));
        let flipped = Area {
            north_west: b.south_east,
            south_east: b.north_west,
        };
        assert!(check_area(&flipped, "coverage").is_err());
    }
}
