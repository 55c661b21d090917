//! The safety relay of the thesis (Algorithm 2, Figure 4.5): every setpoint passes four checks
//! before it may reach the flight controller, and the first failure stops relaying for good.
//! One more check of our own: the vehicle's position must be fresh (a silent telemetry link
//! would otherwise leave us steering by a frozen position).

use std::time::Duration;

use wildfix_protocol::Metres;

use wildfix_geo::Ned;

/// The relay's limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetyLimits {
    /// Longest step between two consecutive setpoints.
    pub max_step: Metres,
    /// Highest setpoint above the take-off point.
    pub max_height: Metres,
    /// Largest change of the vehicle's reported position between two checks (a position
    /// estimate that jumps is not one to steer by).
    pub max_jump: Metres,
    /// Farthest setpoint from the take-off point.
    pub max_distance: Metres,
    /// Oldest vehicle position to steer by.
    pub max_position_age: Duration,
}

/// Named sets of limits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Profile {
    /// The thesis' indoor defaults: 0.4 m steps, 3 m high, 0.5 m jumps, 10 m from take-off.
    #[default]
    Indoor,
    /// Open-field flying: 2 m steps, 120 m high (the EU open category), 3 m jumps, 500 m.
    Outdoor,
}

impl Profile {
    /// The limits of this profile.
    pub fn limits(self) -> SafetyLimits {
        match self {
            Profile::Indoor => SafetyLimits {
                max_step: Metres(0.4),
                max_height: Metres(3.0),
                max_jump: Metres(0.5),
                max_distance: Metres(10.0),
                max_position_age: Duration::from_secs(1),
            },
            Profile::Outdoor => SafetyLimits {
                max_step: Metres(2.0),
                max_height: Metres(120.0),
                max_jump: Metres(3.0),
                max_distance: Metres(500.0),
                max_position_age: Duration::from_secs(1),
            },
        }
    }
}

/// The check that failed, with the values that failed it.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum SafetyViolation {
    /// Two consecutive setpoints too far apart.
    #[error("step check: setpoint step {step:.2} m > {limit:.2} m")]
    Step {
        /// The step.
        step: f64,
        /// The limit.
        limit: f64,
    },
    /// A setpoint (or take-off height) too high above the take-off point.
    #[error("altitude check: setpoint {height:.2} m above take-off > {limit:.2} m")]
    Altitude {
        /// Its height above the take-off point.
        height: f64,
        /// The limit.
        limit: f64,
    },
    /// The vehicle's position jumped between two checks.
    #[error("jump check: vehicle position jumped {jump:.2} m > {limit:.2} m")]
    Jump {
        /// The jump.
        jump: f64,
        /// The limit.
        limit: f64,
    },
    /// A setpoint too far from the take-off point.
    #[error("distance check: setpoint {distance:.2} m from take-off > {limit:.2} m")]
    Distance {
        /// Its distance from the take-off point.
        distance: f64,
        /// The limit.
        limit: f64,
    },
    /// The vehicle's position has not been updated for too long.
    #[error("telemetry check: vehicle position {age:?} old > {limit:?}")]
    StalePosition {
        /// Its age.
        age: Duration,
        /// The limit.
        limit: Duration,
    },
}

/// The relay's state: the take-off point, the last setpoint and vehicle position it saw, and
/// the failure once there has been one.
#[derive(Debug, Clone)]
pub struct SafetyRelay {
    limits: SafetyLimits,
    origin: Ned,
    last_setpoint: Option<Ned>,
    last_vehicle: Option<Ned>,
    tripped: Option<SafetyViolation>,
}

impl SafetyRelay {
    /// A relay for a flight that takes off at `origin`.
    pub fn new(limits: SafetyLimits, origin: Ned) -> Self {
        Self {
            limits,
            origin,
            last_setpoint: None,
            last_vehicle: None,
            tripped: None,
        }
    }

    /// The failure that stopped the relay, if any.
    pub fn tripped(&self) -> Option<SafetyViolation> {
        self.tripped
    }

    /// The freshness and jump checks on the vehicle's latest position, received `age` ago;
    /// call once per control tick.
    ///
    /// # Errors
    /// The failed check (now or earlier): nothing may be relayed any more.
    pub fn observe(&mut self, vehicle: Ned, age: Duration) -> Result<(), SafetyViolation> {
        self.latched()?;
        let max_age = self.limits.max_position_age;
        self.check(age <= max_age, || SafetyViolation::StalePosition {
            age,
            limit: max_age,
        })?;
        let previous = self.last_vehicle.replace(vehicle);
        let jump = previous.map_or(0.0, |p| p.distance(vehicle).0);
        let limit = self.limits.max_jump.0;
        self.check(jump <= limit, || SafetyViolation::Jump { jump, limit })
    }

    /// The step, altitude and distance checks on a setpoint. The first setpoint's step is
    /// measured from the vehicle's last observed position.
    ///
    /// # Errors
    /// The failed check (now or earlier): the setpoint must not be sent.
    pub fn setpoint(&mut self, setpoint: Ned) -> Result<(), SafetyViolation> {
        self.latched()?;
        let limits = self.limits;
        if let Some(from) = self.last_setpoint.or(self.last_vehicle) {
            let step = from.distance(setpoint).0;
            self.check(step <= limits.max_step.0, || SafetyViolation::Step {
                step,
                limit: limits.max_step.0,
            })?;
        }
        self.height(setpoint.height_above(self.origin))?;
        let distance = self.origin.distance(setpoint).0;
        self.check(distance <= limits.max_distance.0, || {
            SafetyViolation::Distance {
                distance,
                limit: limits.max_distance.0,
            }
        })?;
        self.last_setpoint = Some(setpoint);
        Ok(())
    }

    /// The altitude check on a take-off height above the take-off point.
    ///
    /// # Errors
    /// The failed check (now or earlier): the take-off must not be commanded.
    pub fn takeoff(&mut self, height: Metres) -> Result<(), SafetyViolation> {
        self.latched()?;
        self.height(height)
    }

    fn height(&mut self, height: Metres) -> Result<(), SafetyViolation> {
        let limit = self.limits.max_height.0;
        self.check(height.0 <= limit, || SafetyViolation::Altitude {
            height: height.0,
            limit,
        })
    }

    fn latched(&self) -> Result<(), SafetyViolation> {
        self.tripped.map_or(Ok(()), Err)
    }

    fn check(
        &mut self,
        ok: bool,
        violation: impl FnOnce() -> SafetyViolation,
    ) -> Result<(), SafetyViolation> {
        if ok {
            return Ok(());
        }
        let v = violation();
        self.tripped = Some(v);
        Err(v)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn relay() -> SafetyRelay {
        let mut r = SafetyRelay::new(Profile::Indoor.limits(), Ned::new(0.0, 0.0, 0.0));
        r.observe(Ned::new(0.0, 0.0, 0.0), Duration::ZERO).unwrap();
        r
    }

    #[test]
    fn each_check_names_itself_with_its_values() {
        let mut r = relay();
        r.setpoint(Ned::new(0.3, 0.0, -0.2)).unwrap();
        assert_eq!(
            r.setpoint(Ned::new(0.3, 0.5, -0.2)),
            Err(SafetyViolation::Step {
                step: 0.5,
                limit: 0.4
            })
        );
        // Latched: even a harmless setpoint is refused now.
        assert!(r.setpoint(Ned::new(0.3, 0.0, -0.2)).is_err());
        assert!(r.observe(Ned::new(0.0, 0.0, 0.0), Duration::ZERO).is_err());

        let mut r = relay();
        let e = r
            .observe(Ned::new(0.0, 0.6, 0.0), Duration::ZERO)
            .unwrap_err();
        assert!(matches!(e, SafetyViolation::Jump { .. }));
        assert!(e
            .to_string()
            .starts_with("jump check: vehicle position jumped 0.60 m"));

        let mut r = relay();
        assert!(matches!(
            r.observe(Ned::default(), Duration::from_millis(1500)),
            Err(SafetyViolation::StalePosition { .. })
        ));

        let mut r = relay();
        assert!(matches!(
            r.takeoff(Metres(3.5)),
            Err(SafetyViolation::Altitude { .. })
        ));

        // Walk out to the 10 m fence in legal steps; the step past it fails the distance check.
        let mut r = relay();
        let mut last = Ok(());
        for i in 1..=30 {
            last = r.setpoint(Ned::new(0.35 * f64::from(i), 0.0, 0.0));
            if last.is_err() {
                break;
            }
        }
        assert!(matches!(last, Err(SafetyViolation::Distance { .. })));
        assert!(matches!(
            relay().setpoint(Ned::new(0.0, 0.0, -3.2)),
            Err(SafetyViolation::Step { .. })
        ));
    }
}
