//! Unit-carrying newtypes, so metres are not passed as degrees. They serialise as the bare
//! `f64`; ranges are checked by whoever holds them.

use serde::{Deserialize, Serialize};

/// A distance or length in metres.
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd, Default, Serialize, Deserialize)]
pub struct Metres(pub f64);

/// A heading in degrees clockwise from true north, normalised to `[0, 360)`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Heading(f64);

impl Heading {
    /// A heading from any angle in degrees (wrapped into `[0, 360)`); `None` when not finite.
    pub fn from_degrees(deg: f64) -> Option<Self> {
        deg.is_finite().then(|| Self(deg.rem_euclid(360.0)))
    }

    /// Degrees clockwise from north in `[0, 360)`.
    pub fn degrees(self) -> f64 {
        self.0
    }

    /// Signed smallest difference `self - other` in degrees, in `(-180, 180]`.
    pub fn difference(self, other: Heading) -> f64 {
        let d = (self.0 - other.0).rem_euclid(360.0);
        if d > 180.0 {
            d - 360.0
        } else {
            d
        }
    }
}

/// An angle in degrees (an attitude angle, a field of view, an uncertainty).
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd, Default, Serialize, Deserialize)]
pub struct Degrees(pub f64);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heading_wraps_and_differences() {
        let h = Heading::from_degrees(-92.6).unwrap();
        assert!((h.degrees() - 267.4).abs() < 1e-9);
        let n = Heading::from_degrees(350.0).unwrap();
        let e = Heading::from_degrees(10.0).unwrap();
        assert!((e.difference(n) - 20.0).abs() < 1e-9);
        assert!((n.difference(e) + 20.0).abs() < 1e-9);
        assert!(Heading::from_degrees(f64::NAN).is_none());
    }
}
