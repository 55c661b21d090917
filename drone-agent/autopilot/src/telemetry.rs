//! The flight controller's latest state, from the messages it streams: `HEARTBEAT` (firmware,
//! armed, mode), `ATTITUDE`, `GLOBAL_POSITION_INT`/`ALTITUDE` (height above home),
//! `LOCAL_POSITION_NED` and `GIMBAL_DEVICE_ATTITUDE_STATUS` when a gimbal reports.

use wildfix_protocol::{Degrees, Metres};

use super::dialect::{GimbalDeviceFlags, MavAutopilot, MavMessage, MavModeFlag, HEARTBEAT_DATA};
use wildfix_geo::{Attitude, Heading, Ned};

/// What the latest `HEARTBEAT` of the autopilot said.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Heartbeat {
    /// The firmware.
    pub autopilot: MavAutopilot,
    /// Whether the motors are armed.
    pub armed: bool,
    /// The firmware-specific mode number.
    pub custom_mode: u32,
}

/// A gimbal's attitude as it reports it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gimbal {
    /// Euler angles of the camera's optical axis: pitch -90 = nadir.
    pub attitude: Attitude,
    /// Whether `yaw` is absolute (earth frame) rather than relative to the vehicle's nose.
    pub yaw_absolute: bool,
}

/// The camera's pose for a photo taken now, as far as the streams heard so far tell it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CameraPose {
    /// Height above home.
    pub altitude: Option<Metres>,
    /// Pitch of the optical axis: -90 = nadir.
    pub pitch: Option<Degrees>,
    /// Roll of the image.
    pub roll: Option<Degrees>,
    /// Heading of the image top.
    pub yaw: Option<Heading>,
}

/// The latest value of each stream (`None` until first heard).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Telemetry {
    /// From `HEARTBEAT` of an autopilot component.
    pub heartbeat: Option<Heartbeat>,
    /// Vehicle attitude from `ATTITUDE`.
    pub attitude: Option<Attitude>,
    /// Height above home from `GLOBAL_POSITION_INT.relative_alt` or `ALTITUDE.altitude_relative`
    /// (whichever came last).
    pub relative_altitude: Option<Metres>,
    /// Position in the local frame from `LOCAL_POSITION_NED`.
    pub local_position: Option<Ned>,
    /// Camera attitude from `GIMBAL_DEVICE_ATTITUDE_STATUS`.
    pub gimbal: Option<Gimbal>,
}

impl Telemetry {
    /// Takes in one message; those it does not use are ignored.
    pub fn apply(&mut self, msg: &MavMessage) {
        match msg {
            MavMessage::HEARTBEAT(h) if from_autopilot(h) => {
                self.heartbeat = Some(Heartbeat {
                    autopilot: h.autopilot,
                    armed: h
                        .base_mode
                        .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
                    custom_mode: h.custom_mode,
                });
            }
            MavMessage::ATTITUDE(a) => {
                // A message with a non-finite yaw is garbage: the last good attitude stays.
                if let Some(yaw) = Heading::from_degrees(f64::from(a.yaw).to_degrees()) {
                    self.attitude = Some(Attitude {
                        roll: Degrees(f64::from(a.roll).to_degrees()),
                        pitch: Degrees(f64::from(a.pitch).to_degrees()),
                        yaw,
                    });
                }
            }
            MavMessage::GLOBAL_POSITION_INT(g) => {
                self.relative_altitude = Some(Metres(f64::from(g.relative_alt) / 1000.0));
            }
            MavMessage::ALTITUDE(a) if a.altitude_relative.is_finite() => {
                self.relative_altitude = Some(Metres(f64::from(a.altitude_relative)));
            }
            MavMessage::LOCAL_POSITION_NED(p) => {
                self.local_position = Some(Ned::new(p.x.into(), p.y.into(), p.z.into()));
            }
            MavMessage::GIMBAL_DEVICE_ATTITUDE_STATUS(g) => {
                if let Some(attitude) = attitude_from_quaternion(g.q) {
                    self.gimbal = Some(Gimbal {
                        attitude,
                        yaw_absolute: g
                            .flags
                            .contains(GimbalDeviceFlags::GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME),
                    });
                }
            }
            _ => {}
        }
    }

    /// The camera's attitude and altitude for a photo taken now. With a gimbal: its pitch and
    /// roll, and its yaw (made absolute with the vehicle's). Without: a body-fixed nadir
    /// camera with the image top to the nose, so camera pitch = -90 + vehicle pitch, camera
    /// roll = -vehicle roll (a right-down roll tilts the view left) and heading = vehicle yaw.
    /// Streams not heard yet are `None`.
    pub fn camera(&self) -> CameraPose {
        let altitude = self.relative_altitude;
        match (self.gimbal, self.attitude) {
            (Some(g), vehicle) => CameraPose {
                altitude,
                pitch: Some(g.attitude.pitch),
                roll: Some(g.attitude.roll),
                yaw: match (g.yaw_absolute, vehicle) {
                    (true, _) => Some(g.attitude.yaw),
                    (false, Some(v)) => {
                        Heading::from_degrees(v.yaw.degrees() + g.attitude.yaw.degrees())
                    }
                    (false, None) => None,
                },
            },
            (None, Some(v)) => CameraPose {
                altitude,
                pitch: Some(Degrees(-90.0 + v.pitch.0)),
                roll: Some(Degrees(-v.roll.0)),
                yaw: Some(v.yaw),
            },
            (None, None) => CameraPose {
                altitude,
                ..CameraPose::default()
            },
        }
    }
}

/// Whether a heartbeat comes from an autopilot: gimbals, cameras, GCSs and mavproxy send
/// heartbeats too.
pub fn from_autopilot(h: &HEARTBEAT_DATA) -> bool {
    !matches!(
        h.autopilot,
        MavAutopilot::MAV_AUTOPILOT_INVALID | MavAutopilot::MAV_AUTOPILOT_GENERIC
    )
}

/// The Z-Y-X Euler angles of a MAVLink quaternion `[w, x, y, z]`; `None` when not finite.
fn attitude_from_quaternion(q: [f32; 4]) -> Option<Attitude> {
    let [w, x, y, z] = q.map(f64::from);
    let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    if !(roll.is_finite() && pitch.is_finite()) {
        return None;
    }
    Some(Attitude {
        roll: Degrees(roll.to_degrees()),
        pitch: Degrees(pitch.to_degrees()),
        yaw: Heading::from_degrees(yaw.to_degrees())?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dialect::{
        MavState, MavType, ATTITUDE_DATA, GIMBAL_DEVICE_ATTITUDE_STATUS_DATA,
        GLOBAL_POSITION_INT_DATA,
    };

    fn close(a: Option<f64>, b: f64) -> bool {
        a.is_some_and(|a| (a - b).abs() < 1e-4)
    }

    #[test]
    fn vehicle_attitude_makes_a_nadir_camera() {
        let mut t = Telemetry::default();
        t.apply(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 4,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode: MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        }));
        t.apply(&MavMessage::ATTITUDE(ATTITUDE_DATA {
            roll: 2f32.to_radians(),
            pitch: 5f32.to_radians(),
            yaw: (-30f32).to_radians(),
            ..ATTITUDE_DATA::default()
        }));
        t.apply(&MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            relative_alt: 120_500,
            ..GLOBAL_POSITION_INT_DATA::default()
        }));
        assert!(t.heartbeat.is_some_and(|h| h.armed && h.custom_mode == 4));
        let c = t.camera();
        assert!(close(c.altitude.map(|a| a.0), 120.5));
        assert!(close(c.pitch.map(|p| p.0), -85.0));
        assert!(close(c.roll.map(|r| r.0), -2.0));
        assert!(close(c.yaw.map(Heading::degrees), 330.0));
    }

    #[test]
    fn gimbal_overrides_the_vehicle() {
        let mut t = Telemetry::default();
        t.apply(&MavMessage::ATTITUDE(ATTITUDE_DATA {
            yaw: 90f32.to_radians(),
            ..ATTITUDE_DATA::default()
        }));
        // Pitched down 89 deg (about y), yaw relative to the vehicle.
        let half = (-44.5f32).to_radians();
        t.apply(&MavMessage::GIMBAL_DEVICE_ATTITUDE_STATUS(
            GIMBAL_DEVICE_ATTITUDE_STATUS_DATA {
                q: [half.cos(), 0.0, half.sin(), 0.0],
                ..GIMBAL_DEVICE_ATTITUDE_STATUS_DATA::default()
            },
        ));
        let c = t.camera();
        assert!(c.pitch.is_some_and(|p| (p.0 + 89.0).abs() < 1e-3));
        assert!(c.yaw.is_some());
        // A GCS heartbeat is not the autopilot's.
        t.apply(&MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()));
        assert!(t.heartbeat.is_none());
    }
}
