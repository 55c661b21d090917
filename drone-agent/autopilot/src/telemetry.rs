//! The flight controller's latest state, from the messages it streams: `HEARTBEAT` (firmware,
//! armed, mode), `ATTITUDE`, `GLOBAL_POSITION_INT`/`ALTITUDE` (height above home),
//! `LOCAL_POSITION_NED` and `GIMBAL_DEVICE_ATTITUDE_STATUS` when a gimbal reports; and a
//! short [`History`] of the streams a photo's pose needs, interpolated at its capture time.

use std::collections::VecDeque;
use std::time::Duration;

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

/// A stream of [`Telemetry`], named by the field a message updates.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stream {
    /// [`Telemetry::heartbeat`].
    Heartbeat,
    /// [`Telemetry::attitude`].
    Attitude,
    /// [`Telemetry::relative_altitude`].
    Altitude,
    /// [`Telemetry::local_position`].
    LocalPosition,
    /// [`Telemetry::gimbal`].
    Gimbal,
}

impl Telemetry {
    /// Takes in one message: the stream it updated, if any (messages it does not use, and
    /// garbage ones that leave the last good value, update none).
    pub fn apply(&mut self, msg: &MavMessage) -> Option<Stream> {
        match msg {
            MavMessage::HEARTBEAT(h) if from_autopilot(h) => {
                self.heartbeat = Some(Heartbeat {
                    autopilot: h.autopilot,
                    armed: h
                        .base_mode
                        .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
                    custom_mode: h.custom_mode,
                });
                Some(Stream::Heartbeat)
            }
            MavMessage::ATTITUDE(a) => {
                // A message with a non-finite yaw is garbage: the last good attitude stays.
                let yaw = Heading::from_degrees(f64::from(a.yaw).to_degrees())?;
                self.attitude = Some(Attitude {
                    roll: Degrees(f64::from(a.roll).to_degrees()),
                    pitch: Degrees(f64::from(a.pitch).to_degrees()),
                    yaw,
                });
                Some(Stream::Attitude)
            }
            MavMessage::GLOBAL_POSITION_INT(g) => {
                self.relative_altitude = Some(Metres(f64::from(g.relative_alt) / 1000.0));
                Some(Stream::Altitude)
            }
            MavMessage::ALTITUDE(a) if a.altitude_relative.is_finite() => {
                self.relative_altitude = Some(Metres(f64::from(a.altitude_relative)));
                Some(Stream::Altitude)
            }
            MavMessage::LOCAL_POSITION_NED(p) => {
                self.local_position = Some(Ned::new(p.x.into(), p.y.into(), p.z.into()));
                Some(Stream::LocalPosition)
            }
            MavMessage::GIMBAL_DEVICE_ATTITUDE_STATUS(g) => {
                self.gimbal = Some(Gimbal {
                    attitude: attitude_from_quaternion(g.q)?,
                    yaw_absolute: g
                        .flags
                        .contains(GimbalDeviceFlags::GIMBAL_DEVICE_FLAGS_YAW_IN_EARTH_FRAME),
                });
                Some(Stream::Gimbal)
            }
            _ => None,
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

/// How far from a photo's capture time a telemetry sample still tells its pose. Both
/// autopilots stream `ATTITUDE` at 10-50 Hz and the altitudes at 4-10 Hz by default, so 200 ms
/// spans a missed message or two; a drone turning at 30 deg/s turns 6 deg in it, well inside
/// the compass error the engine searches (15-45 deg). Beyond it a value would be stale: the
/// field is left out instead.
pub const NEAR: Duration = Duration::from_millis(200);
/// How long samples are kept: longer than any photo waits to be sent (a live photo older than
/// the maximum photo age, 2 s by default, is not sent at all).
const KEPT: Duration = Duration::from_secs(10);

/// The recent samples of the streams a photo's pose is made of (attitude, altitude, gimbal),
/// each stamped with this computer's clock when it arrived (MAVLink's own stamps are boot
/// times; the link's latency, a few ms, is far below [`NEAR`]).
#[derive(Debug, Clone, Default)]
pub struct History {
    attitude: VecDeque<(u64, Attitude)>,
    altitude: VecDeque<(u64, Metres)>,
    gimbal: VecDeque<(u64, Gimbal)>,
}

impl History {
    /// Keeps the value `stream` just took in `telemetry`, received at `at_us` (Unix µs).
    pub fn record(&mut self, at_us: u64, stream: Stream, telemetry: &Telemetry) {
        match stream {
            Stream::Attitude => push(&mut self.attitude, at_us, telemetry.attitude),
            Stream::Altitude => push(&mut self.altitude, at_us, telemetry.relative_altitude),
            Stream::Gimbal => push(&mut self.gimbal, at_us, telemetry.gimbal),
            Stream::Heartbeat | Stream::LocalPosition => {}
        }
    }

    /// The telemetry at `at_us` (Unix µs): each stream interpolated between its samples
    /// around that time, or the one sample within [`NEAR`] of it; `None` where no sample is
    /// that near.
    pub fn at(&self, at_us: u64) -> Telemetry {
        Telemetry {
            attitude: sample_at(&self.attitude, at_us, lerp_attitude),
            relative_altitude: sample_at(&self.altitude, at_us, |a, b, f| {
                Metres(a.0 + (b.0 - a.0) * f)
            }),
            gimbal: sample_at(&self.gimbal, at_us, |a, b, f| Gimbal {
                attitude: lerp_attitude(a.attitude, b.attitude, f),
                yaw_absolute: if f < 0.5 {
                    a.yaw_absolute
                } else {
                    b.yaw_absolute
                },
            }),
            ..Telemetry::default()
        }
    }
}

fn push<T>(samples: &mut VecDeque<(u64, T)>, at_us: u64, value: Option<T>) {
    let Some(value) = value else { return };
    let kept = KEPT.as_micros() as u64;
    while samples
        .front()
        .is_some_and(|&(t, _)| t.saturating_add(kept) < at_us)
    {
        samples.pop_front();
    }
    samples.push_back((at_us, value));
}

/// The value of `samples` (in arrival order) at `at_us`, by `lerp(before, after, fraction)`.
fn sample_at<T: Copy>(
    samples: &VecDeque<(u64, T)>,
    at_us: u64,
    lerp: impl Fn(T, T, f64) -> T,
) -> Option<T> {
    let near = NEAR.as_micros() as u64;
    let split = samples.partition_point(|&(t, _)| t <= at_us);
    let before = split.checked_sub(1).map(|i| samples[i]);
    let after = samples.get(split).copied();
    let close = |s: Option<(u64, T)>| s.filter(|&(t, _)| t.abs_diff(at_us) <= near);
    match (close(before), close(after)) {
        (Some((ta, a)), Some((tb, b))) => Some(lerp(a, b, (at_us - ta) as f64 / (tb - ta) as f64)),
        (Some((_, v)), None) | (None, Some((_, v))) => Some(v),
        (None, None) => None,
    }
}

/// Roll and pitch linearly, the heading the short way round.
fn lerp_attitude(a: Attitude, b: Attitude, f: f64) -> Attitude {
    let turn = b.yaw.difference(a.yaw);
    Attitude {
        roll: Degrees(a.roll.0 + (b.roll.0 - a.roll.0) * f),
        pitch: Degrees(a.pitch.0 + (b.pitch.0 - a.pitch.0) * f),
        yaw: Heading::from_degrees(a.yaw.degrees() + turn * f).unwrap_or(a.yaw),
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

    #[test]
    fn history_interpolates_at_the_capture_time_and_leaves_out_what_is_far() {
        let mut t = Telemetry::default();
        let mut h = History::default();
        let t0 = 1_000_000_000_000u64;
        for (i, yaw) in [350f32, 10.0, 30.0].iter().enumerate() {
            let at = t0 + i as u64 * 100_000;
            let stream = t.apply(&MavMessage::ATTITUDE(ATTITUDE_DATA {
                yaw: yaw.to_radians(),
                pitch: (i as f32).to_radians(),
                ..ATTITUDE_DATA::default()
            }));
            h.record(at, stream.expect("an attitude"), &t);
        }
        let stream = t.apply(&MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
            relative_alt: 100_000,
            ..GLOBAL_POSITION_INT_DATA::default()
        }));
        h.record(t0, stream.expect("an altitude"), &t);
        // Between the first two samples, across north.
        let a = h.at(t0 + 25_000).attitude.expect("attitude near");
        assert!((a.yaw.degrees() - 355.0).abs() < 1e-3, "{a:?}");
        assert!((a.pitch.0 - 0.25).abs() < 1e-3);
        // After the last sample but within NEAR: that sample; beyond it: nothing, never stale.
        let near = h.at(t0 + 200_000 + 150_000);
        assert!(near
            .attitude
            .is_some_and(|a| (a.yaw.degrees() - 30.0).abs() < 1e-3));
        assert!(near.relative_altitude.is_none(), "altitude 350 ms old");
        let far = h.at(t0 + 200_000 + 250_000).camera();
        assert_eq!(far, CameraPose::default());
        assert!(h.at(t0).relative_altitude.is_some_and(|m| m.0 == 100.0));
        // A garbage attitude is no sample.
        let bad = t.apply(&MavMessage::ATTITUDE(ATTITUDE_DATA {
            yaw: f32::NAN,
            ..ATTITUDE_DATA::default()
        }));
        assert_eq!(bad, None);
    }
}
