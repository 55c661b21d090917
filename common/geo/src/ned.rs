//! Positions in the autopilot's local north-east-down frame and offsets from the take-off
//! point, in metres. Named fields everywhere: north/east swaps are the classic bug.

use crate::Metres;

/// A point in the autopilot's local NED frame (`LOCAL_POSITION_NED`,
/// `SET_POSITION_TARGET_LOCAL_NED`), metres from its local origin; `down` grows downwards.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Ned {
    /// Metres north of the origin.
    pub north: Metres,
    /// Metres east of the origin.
    pub east: Metres,
    /// Metres below the origin.
    pub down: Metres,
}

/// An offset from the take-off point with `up` positive, as mission files are written.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Offset {
    /// Metres north.
    pub north: Metres,
    /// Metres east.
    pub east: Metres,
    /// Metres up.
    pub up: Metres,
}

impl Ned {
    /// A point from its three coordinates in metres.
    pub fn new(north: f64, east: f64, down: f64) -> Self {
        Self {
            north: Metres(north),
            east: Metres(east),
            down: Metres(down),
        }
    }

    /// Straight-line distance to `other`.
    pub fn distance(self, other: Ned) -> Metres {
        let (n, e, d) = self.delta(other);
        Metres((n * n + e * e + d * d).sqrt())
    }

    /// Height of `self` above `reference` (positive when higher).
    pub fn height_above(self, reference: Ned) -> Metres {
        Metres(reference.down.0 - self.down.0)
    }

    /// The point `offset` away from `self`.
    pub fn offset(self, offset: Offset) -> Ned {
        Ned::new(
            self.north.0 + offset.north.0,
            self.east.0 + offset.east.0,
            self.down.0 - offset.up.0,
        )
    }

    /// One step from `self` towards `target`, at most `max_step` long; `target` itself when
    /// it is closer than that.
    pub fn toward(self, target: Ned, max_step: Metres) -> Ned {
        let distance = self.distance(target).0;
        if distance <= max_step.0 {
            return target;
        }
        let k = max_step.0 / distance;
        let (n, e, d) = self.delta(target);
        Ned::new(
            self.north.0 + k * n,
            self.east.0 + k * e,
            self.down.0 + k * d,
        )
    }

    fn delta(self, other: Ned) -> (f64, f64, f64) {
        (
            other.north.0 - self.north.0,
            other.east.0 - self.east.0,
            other.down.0 - self.down.0,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_never_overshoot() {
        let a = Ned::new(0.0, 0.0, 0.0);
        let b = Ned::new(3.0, 4.0, 0.0);
        assert_eq!(a.distance(b), Metres(5.0));
        let s = a.toward(b, Metres(1.0));
        assert!((s.distance(a).0 - 1.0).abs() < 1e-12);
        assert!((s.north.0 - 0.6).abs() < 1e-12 && (s.east.0 - 0.8).abs() < 1e-12);
        assert_eq!(a.toward(b, Metres(6.0)), b);
    }

    #[test]
    fn up_is_minus_down() {
        let ground = Ned::new(1.0, 2.0, -0.5);
        let above = ground.offset(Offset {
            north: Metres(0.0),
            east: Metres(0.0),
            up: Metres(2.0),
        });
        assert_eq!(above, Ned::new(1.0, 2.0, -2.5));
        assert_eq!(above.height_above(ground), Metres(2.0));
    }
}
