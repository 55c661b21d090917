//! Latitude/longitude, offsets on the local tangent plane, and position priors.
//!
//! Distances over the few kilometres a map covers use a local tangent plane; the error of
//! that approximation is millimetres at this scale.

use serde::{Deserialize, Serialize};

use crate::Metres;

/// Mean Earth radius (IUGG), metres.
pub const EARTH_RADIUS_M: f64 = 6_371_008.8;

/// An offset on the local tangent plane.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct EastNorth {
    /// Metres towards east.
    pub east: Metres,
    /// Metres towards north.
    pub north: Metres,
}

impl EastNorth {
    /// Length of the offset.
    pub fn norm(self) -> Metres {
        Metres(self.east.0.hypot(self.north.0))
    }
}

/// A WGS-84 position in degrees. Construction validates range and finiteness, deserialising
/// included: a decoded `LatLon` is always in range.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "RawLatLon", into = "RawLatLon")]
pub struct LatLon {
    lat: f64,
    lon: f64,
}

/// Why a latitude/longitude pair was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("invalid position lat={lat} lon={lon}: latitude must be in [-90, 90] and longitude in [-180, 180]")]
pub struct InvalidLatLon {
    /// The latitude given.
    pub lat: f64,
    /// The longitude given.
    pub lon: f64,
}

/// The serialised form (two `f64`, latitude first), checked on the way in.
#[derive(Serialize, Deserialize)]
struct RawLatLon {
    lat: f64,
    lon: f64,
}

impl TryFrom<RawLatLon> for LatLon {
    type Error = InvalidLatLon;
    fn try_from(raw: RawLatLon) -> Result<Self, InvalidLatLon> {
        LatLon::new(raw.lat, raw.lon)
    }
}

impl From<LatLon> for RawLatLon {
    fn from(p: LatLon) -> Self {
        Self {
            lat: p.lat,
            lon: p.lon,
        }
    }
}

impl LatLon {
    /// A position from latitude and longitude in degrees.
    pub fn new(lat_deg: f64, lon_deg: f64) -> Result<Self, InvalidLatLon> {
        if lat_deg.is_finite()
            && lon_deg.is_finite()
            && (-90.0..=90.0).contains(&lat_deg)
            && (-180.0..=180.0).contains(&lon_deg)
        {
            Ok(Self {
                lat: lat_deg,
                lon: lon_deg,
            })
        } else {
            Err(InvalidLatLon {
                lat: lat_deg,
                lon: lon_deg,
            })
        }
    }

    /// Latitude in degrees, north positive.
    pub fn lat_deg(self) -> f64 {
        self.lat
    }

    /// Longitude in degrees, east positive.
    pub fn lon_deg(self) -> f64 {
        self.lon
    }

    /// Great-circle distance to `other` (haversine).
    pub fn haversine(self, other: LatLon) -> Metres {
        let (p1, p2) = (self.lat.to_radians(), other.lat.to_radians());
        let dp = p2 - p1;
        let dl = (other.lon - self.lon).to_radians();
        let a = (dp / 2.0).sin().powi(2) + p1.cos() * p2.cos() * (dl / 2.0).sin().powi(2);
        Metres(2.0 * EARTH_RADIUS_M * a.sqrt().min(1.0).asin())
    }

    /// Metres per degree of latitude and of longitude around this position.
    pub fn metres_per_degree(self) -> (f64, f64) {
        let per_deg = EARTH_RADIUS_M * std::f64::consts::PI / 180.0;
        (per_deg, per_deg * self.lat.to_radians().cos())
    }

    /// The offset from `self` to `other` on the local tangent plane at `self`.
    pub fn offset_to(self, other: LatLon) -> EastNorth {
        let (m_lat, m_lon) = self.metres_per_degree();
        EastNorth {
            east: Metres((other.lon - self.lon) * m_lon),
            north: Metres((other.lat - self.lat) * m_lat),
        }
    }

    /// The position `offset` away from `self` on the local tangent plane.
    pub fn moved_by(self, offset: EastNorth) -> Result<LatLon, InvalidLatLon> {
        let (m_lat, m_lon) = self.metres_per_degree();
        LatLon::new(
            self.lat + offset.north.0 / m_lat,
            self.lon + offset.east.0 / m_lon,
        )
    }
}

/// A north-up box of lat/lon: a map tile, a searched window.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Area {
    /// North-west corner.
    pub north_west: LatLon,
    /// South-east corner.
    pub south_east: LatLon,
}

impl Area {
    /// Whether `p` lies inside (edges included).
    pub fn contains(&self, p: LatLon) -> bool {
        (self.south_east.lat_deg()..=self.north_west.lat_deg()).contains(&p.lat_deg())
            && (self.north_west.lon_deg()..=self.south_east.lon_deg()).contains(&p.lon_deg())
    }
}

/// A position prior: the drone is believed to be within `radius` of `centre`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Prior {
    /// Believed position.
    pub centre: LatLon,
    /// Radius that contains the true position.
    pub radius: Metres,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decoding_checks_the_range() {
        let bytes = |lat: f64, lon: f64| postcard::to_allocvec(&(lat, lon)).unwrap();
        let ok: LatLon = postcard::from_bytes(&bytes(60.4, 22.46)).unwrap();
        assert_eq!(ok, LatLon::new(60.4, 22.46).unwrap());
        assert_eq!(postcard::to_allocvec(&ok).unwrap(), bytes(60.4, 22.46));
        assert!(postcard::from_bytes::<LatLon>(&bytes(91.0, 0.0)).is_err());
        assert!(postcard::from_bytes::<LatLon>(&bytes(0.0, f64::NAN)).is_err());
    }

    #[test]
    fn rejects_out_of_range_and_nan() {
        assert!(LatLon::new(91.0, 0.0).is_err());
        assert!(LatLon::new(0.0, -180.5).is_err());
        assert!(LatLon::new(f64::NAN, 0.0).is_err());
        assert!(LatLon::new(0.0, f64::INFINITY).is_err());
        assert!(LatLon::new(60.4, 22.46).is_ok());
    }

    #[test]
    fn haversine_known_distances() {
        // One degree of latitude along a meridian is ~111.195 km on the mean sphere.
        let a = LatLon::new(60.0, 22.0).unwrap();
        let b = LatLon::new(61.0, 22.0).unwrap();
        assert!((a.haversine(b).0 - 111_195.0).abs() < 5.0);
        // Helsinki-Turku, about 150 km.
        let hel = LatLon::new(60.1699, 24.9384).unwrap();
        let tku = LatLon::new(60.4518, 22.2666).unwrap();
        assert!((a.haversine(a).0).abs() < 1e-9);
        let d = hel.haversine(tku).0;
        assert!((149_000.0..152_000.0).contains(&d), "{d}");
    }

    #[test]
    fn tangent_plane_round_trip_matches_haversine() {
        let a = LatLon::new(60.403, 22.462).unwrap();
        let off = EastNorth {
            east: Metres(120.0),
            north: Metres(-75.0),
        };
        let b = a.moved_by(off).unwrap();
        let back = a.offset_to(b);
        assert!((back.east.0 - 120.0).abs() < 1e-6 && (back.north.0 + 75.0).abs() < 1e-6);
        assert!((a.haversine(b).0 - off.norm().0).abs() < 0.05);
    }
}
