//! The navigation state machine of the thesis' offboard framework: ARMED -> TAKE_OFF ->
//! MISSION -> LAND. It never arms (that is the pilot's, on the radio), takes off by a setpoint
//! above where it was armed (ArduPilot: by `MAV_CMD_NAV_TAKEOFF`), walks a carrot towards each
//! waypoint one short step per tick, and lands at the end. The caller ticks it at the setpoint
//! rate with the time and the vehicle's state; it answers with the actions for this tick, which
//! go through the [`super::safety::SafetyRelay`] before the flight controller.

use std::time::Duration;

use wildfix_protocol::Metres;

use super::modes::{Autopilot, FlightMode};
use wildfix_geo::{Ned, Offset};

/// How to fly the mission.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NavConfig {
    /// The firmware, for its take-off and mode handling.
    pub autopilot: Autopilot,
    /// Take-off height above the arming point.
    pub takeoff_height: Metres,
    /// How far the carrot moves per tick (speed = step x tick rate).
    pub step: Metres,
    /// A waypoint is reached when the vehicle is this close to it.
    pub acceptance: Metres,
    /// The carrot waits while the vehicle is farther than this behind it.
    pub max_lead: Metres,
    /// PX4: stream setpoints this long before asking for offboard (it refuses without them).
    pub prestream: Duration,
    /// Ask again for a mode not yet shown in the heartbeat after this long.
    pub mode_retry: Duration,
}

/// What the autopilot reports, as the navigator needs it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Vehicle {
    /// Motors armed.
    pub armed: bool,
    /// The current mode, when it is one of ours.
    pub mode: Option<FlightMode>,
    /// Local position.
    pub position: Ned,
}

/// One thing to tell the flight controller.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Action {
    /// Fly to this local position.
    Setpoint(Ned),
    /// Switch to this mode.
    SetMode(FlightMode),
    /// ArduPilot: take off to this height above home.
    Takeoff(Metres),
}

/// Why the flight ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum End {
    /// The mission was flown and the vehicle landed and disarmed.
    Landed,
    /// The pilot (or a failsafe) disarmed or switched modes mid-flight; we stop commanding.
    PilotTookOver,
    /// The agent was told to stop (SIGINT/SIGTERM) and commanded hold.
    Stopped,
}

/// The state machine's phase.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Waiting for the pilot to arm.
    Armed,
    /// Climbing to the take-off height.
    TakeOff,
    /// Flying towards waypoint `waypoint` (index into the mission).
    Mission {
        /// The waypoint being flown to.
        waypoint: usize,
    },
    /// Landing.
    Land,
    /// Finished.
    Done(End),
}

/// The navigator.
#[derive(Debug, Clone)]
pub struct Navigator {
    config: NavConfig,
    mission: Vec<Offset>,
    phase: Phase,
    origin: Option<Ned>,
    setpoint: Ned,
    /// The heartbeat has shown our external mode since take-off began.
    external: bool,
    takeoff_sent: bool,
    phase_start: Duration,
    last_mode_request: Option<Duration>,
}

impl Navigator {
    /// A navigator for `mission` (offsets from the take-off point).
    pub fn new(config: NavConfig, mission: Vec<Offset>) -> Self {
        Self {
            config,
            mission,
            phase: Phase::Armed,
            origin: None,
            setpoint: Ned::default(),
            external: false,
            takeoff_sent: false,
            phase_start: Duration::ZERO,
            last_mode_request: None,
        }
    }

    /// The current phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// Where the vehicle was armed, once it was.
    pub fn origin(&self) -> Option<Ned> {
        self.origin
    }

    /// The actions for the tick at `now`.
    pub fn step(&mut self, now: Duration, vehicle: &Vehicle) -> Vec<Action> {
        let mut actions = Vec::new();
        if matches!(self.phase, Phase::TakeOff | Phase::Mission { .. }) {
            self.external |= vehicle.mode == Some(FlightMode::External);
            let left_external = self.external && vehicle.mode != Some(FlightMode::External);
            if !vehicle.armed || left_external {
                self.phase = Phase::Done(End::PilotTookOver);
                return actions;
            }
        }
        match self.phase {
            Phase::Armed if vehicle.armed => {
                self.origin = Some(vehicle.position);
                self.setpoint = vehicle.position;
                self.enter(Phase::TakeOff, now);
                return self.step(now, vehicle);
            }
            Phase::Armed | Phase::Done(_) => {}
            Phase::TakeOff => self.take_off(now, vehicle, &mut actions),
            Phase::Mission { waypoint } => {
                let target = self.waypoint(waypoint);
                self.advance(target, vehicle);
                actions.push(Action::Setpoint(self.setpoint));
                if self.reached(target, vehicle) {
                    let next = waypoint + 1;
                    let phase = if next < self.mission.len() {
                        Phase::Mission { waypoint: next }
                    } else {
                        Phase::Land
                    };
                    self.enter(phase, now);
                }
            }
            Phase::Land => {
                if !vehicle.armed {
                    self.phase = Phase::Done(End::Landed);
                } else if vehicle.mode != Some(FlightMode::Land) {
                    self.request_mode(FlightMode::Land, now, &mut actions);
                }
            }
        }
        actions
    }

    fn take_off(&mut self, now: Duration, vehicle: &Vehicle, actions: &mut Vec<Action>) {
        let top = self.waypoint_offset(Offset {
            up: self.config.takeoff_height,
            ..Offset::default()
        });
        match self.config.autopilot {
            Autopilot::Px4 => {
                if self.external {
                    self.advance(top, vehicle);
                } else if now.saturating_sub(self.phase_start) >= self.config.prestream {
                    self.request_mode(FlightMode::External, now, actions);
                }
                actions.push(Action::Setpoint(self.setpoint));
                if self.reached(top, vehicle) {
                    self.enter(Phase::Mission { waypoint: 0 }, now);
                }
            }
            Autopilot::ArduPilot => {
                if !self.external {
                    self.request_mode(FlightMode::External, now, actions);
                } else if !self.takeoff_sent {
                    self.takeoff_sent = true;
                    actions.push(Action::Takeoff(self.config.takeoff_height));
                } else if vehicle.position.distance(top) <= self.config.acceptance {
                    // Hand over from the take-off command to setpoints at the top.
                    self.setpoint = top;
                    actions.push(Action::Setpoint(top));
                    self.enter(Phase::Mission { waypoint: 0 }, now);
                }
            }
        }
    }

    /// Moves the carrot one step towards `target`, unless the vehicle lags behind it.
    fn advance(&mut self, target: Ned, vehicle: &Vehicle) {
        if vehicle.position.distance(self.setpoint) <= self.config.max_lead {
            self.setpoint = self.setpoint.toward(target, self.config.step);
        }
    }

    fn reached(&self, target: Ned, vehicle: &Vehicle) -> bool {
        self.setpoint == target && vehicle.position.distance(target) <= self.config.acceptance
    }

    fn waypoint(&self, index: usize) -> Ned {
        self.waypoint_offset(self.mission[index])
    }

    fn waypoint_offset(&self, offset: Offset) -> Ned {
        self.origin.unwrap_or_default().offset(offset)
    }

    fn enter(&mut self, phase: Phase, now: Duration) {
        self.phase = phase;
        self.phase_start = now;
        self.last_mode_request = None;
    }

    fn request_mode(&mut self, mode: FlightMode, now: Duration, actions: &mut Vec<Action>) {
        let due = self
            .last_mode_request
            .is_none_or(|t| now.saturating_sub(t) >= self.config.mode_retry);
        if due {
            self.last_mode_request = Some(now);
            actions.push(Action::SetMode(mode));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::safety::{Profile, SafetyRelay};

    const TICK: Duration = Duration::from_millis(200);

    fn config(autopilot: Autopilot) -> NavConfig {
        NavConfig {
            autopilot,
            takeoff_height: Metres(1.0),
            step: Metres(0.2),
            acceptance: Metres(0.15),
            max_lead: Metres(0.5),
            prestream: Duration::from_millis(500),
            mode_retry: Duration::from_secs(1),
        }
    }

    fn mission() -> Vec<Offset> {
        vec![
            Offset {
                north: Metres(2.0),
                east: Metres(0.0),
                up: Metres(1.0),
            },
            Offset {
                north: Metres(2.0),
                east: Metres(1.5),
                up: Metres(1.5),
            },
        ]
    }

    /// A vehicle that follows setpoints at 1.5 m/s once in the external mode, climbs on
    /// ArduPilot's take-off command, and descends and disarms in LAND.
    struct Sim {
        autopilot: Autopilot,
        vehicle: Vehicle,
        target: Option<Ned>,
    }

    impl Sim {
        fn apply(&mut self, action: Action) {
            match action {
                Action::SetMode(m) => self.vehicle.mode = Some(m),
                Action::Setpoint(p) if self.vehicle.mode == Some(FlightMode::External) => {
                    self.target = Some(p)
                }
                Action::Setpoint(_) => {}
                Action::Takeoff(h) => {
                    assert_eq!(self.autopilot, Autopilot::ArduPilot);
                    self.target = Some(Ned::new(0.0, 0.0, -h.0));
                }
            }
        }

        fn fly(&mut self, dt: Duration) {
            let max = Metres(1.5 * dt.as_secs_f64());
            if self.vehicle.mode == Some(FlightMode::Land) {
                self.target = Some(Ned {
                    down: Metres(0.0),
                    ..self.vehicle.position
                });
                if self.vehicle.position.down.0 >= -0.01 {
                    self.vehicle.armed = false;
                }
            }
            if let Some(t) = self.target {
                self.vehicle.position = self.vehicle.position.toward(t, max);
            }
        }
    }

    /// Flies the mission with every action through the indoor relay; returns the actions.
    fn fly(autopilot: Autopilot) -> (Vec<Action>, Phase) {
        let mut nav = Navigator::new(config(autopilot), mission());
        let mut sim = Sim {
            autopilot,
            vehicle: Vehicle {
                armed: false,
                mode: None,
                position: Ned::default(),
            },
            target: None,
        };
        let mut relay: Option<SafetyRelay> = None;
        let mut all = Vec::new();
        let mut now = Duration::ZERO;
        for tick in 0..400 {
            // The pilot arms after two seconds.
            sim.vehicle.armed |= tick == 10;
            let actions = nav.step(now, &sim.vehicle);
            if let Some(origin) = nav.origin() {
                let relay =
                    relay.get_or_insert_with(|| SafetyRelay::new(Profile::Indoor.limits(), origin));
                relay.observe(sim.vehicle.position, Duration::ZERO).unwrap();
                for a in &actions {
                    match *a {
                        Action::Setpoint(p) => relay.setpoint(p).unwrap(),
                        Action::Takeoff(h) => relay.takeoff(h).unwrap(),
                        Action::SetMode(_) => {}
                    }
                }
            }
            for a in &actions {
                sim.apply(*a);
            }
            all.extend(actions);
            sim.fly(TICK);
            now += TICK;
            if matches!(nav.phase(), Phase::Done(_)) {
                break;
            }
        }
        (all, nav.phase())
    }

    #[test]
    fn px4_flies_takeoff_mission_land() {
        let (actions, phase) = fly(Autopilot::Px4);
        assert_eq!(phase, Phase::Done(End::Landed));
        // Setpoints stream before offboard is asked for, and no take-off command on PX4.
        let first_mode = actions
            .iter()
            .position(|a| matches!(a, Action::SetMode(_)))
            .unwrap();
        assert!(first_mode >= 2, "pre-streamed setpoints first");
        assert_eq!(actions[first_mode], Action::SetMode(FlightMode::External));
        assert!(!actions.iter().any(|a| matches!(a, Action::Takeoff(_))));
        let last_setpoint = actions
            .iter()
            .rev()
            .find_map(|a| match a {
                Action::Setpoint(p) => Some(*p),
                _ => None,
            })
            .unwrap();
        assert_eq!(last_setpoint, Ned::new(2.0, 1.5, -1.5));
        assert_eq!(
            actions.last(),
            Some(&Action::SetMode(FlightMode::Land)),
            "lands at the end"
        );
    }

    #[test]
    fn ardupilot_uses_guided_and_the_takeoff_command() {
        let (actions, phase) = fly(Autopilot::ArduPilot);
        assert_eq!(phase, Phase::Done(End::Landed));
        assert_eq!(actions[0], Action::SetMode(FlightMode::External));
        assert_eq!(actions[1], Action::Takeoff(Metres(1.0)));
        assert_eq!(actions.last(), Some(&Action::SetMode(FlightMode::Land)));
    }

    #[test]
    fn never_arms_and_stops_when_the_pilot_takes_over() {
        let mut nav = Navigator::new(config(Autopilot::Px4), mission());
        let mut v = Vehicle {
            armed: false,
            mode: None,
            position: Ned::default(),
        };
        for i in 0..50 {
            assert!(nav.step(TICK * i, &v).is_empty(), "nothing before arming");
        }
        v.armed = true;
        v.mode = Some(FlightMode::External);
        assert!(!nav.step(TICK * 50, &v).is_empty());
        // The pilot flips to another mode: the navigator lets go at once.
        v.mode = None;
        assert!(nav.step(TICK * 51, &v).is_empty());
        assert_eq!(nav.phase(), Phase::Done(End::PilotTookOver));
    }
}
