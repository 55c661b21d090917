//! A vision fix as MAVLink `GPS_INPUT`, the message PX4 and ArduPilot both fuse as a GPS.
//! The conventions (fix type, satellites, DOPs, ignore flags, times) are documented in
//! `docs/MAVLINK.md`; this module is their single implementation.

use wildfix_protocol::{Metres, Position};

use super::dialect::{GpsFixType, GpsInputIgnoreFlags, GPS_INPUT_DATA};

/// Seconds from the Unix epoch to the GPS epoch (1980-01-06T00:00:00Z).
const GPS_EPOCH_UNIX_S: u64 = 315_964_800;
/// GPS time runs ahead of UTC by the leap seconds since 1980: 18 since 2017-01-01 (none has
/// been announced since).
const GPS_LEAP_SECONDS: u64 = 18;
const SECONDS_PER_WEEK: u64 = 604_800;
/// Smallest speed accuracy we claim: below it the EKF would trust a finite difference too much.
const MIN_SPEED_ACCURACY_MPS: f64 = 0.1;

/// A vision fix with the time its photo was taken.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimedFix {
    /// Capture time of the photo, microseconds since the Unix epoch.
    pub time_us: u64,
    /// The edge's position, error and tracked velocity.
    pub position: Position,
    /// Whether the drone localized it itself (the agent's onboard fallback), not an edge.
    pub onboard: bool,
}

/// GPS week and time of week.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GpsTime {
    /// Weeks since the GPS epoch.
    pub week: u16,
    /// Milliseconds into the week.
    pub week_ms: u32,
}

/// GPS time of a Unix time in microseconds (UTC plus the leap seconds).
pub fn gps_time(unix_us: u64) -> GpsTime {
    let gps_ms = (unix_us / 1000).saturating_sub(GPS_EPOCH_UNIX_S * 1000) + GPS_LEAP_SECONDS * 1000;
    let week_ms = SECONDS_PER_WEEK * 1000;
    GpsTime {
        week: (gps_ms / week_ms) as u16,
        week_ms: (gps_ms % week_ms) as u32,
    }
}

/// What the mapping needs besides the fix.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GpsInputConfig {
    /// `gps_id`: which GPS instance the autopilot files us under (0 = GPS1).
    pub gps_id: u8,
    /// `gps_id` of the fixes localized onboard, so that the autopilot (and its log) tells
    /// them apart; `None`: the same instance as the edge's.
    pub onboard_gps_id: Option<u8>,
    /// `satellites_visible` sent with every fix: not satellites but a constant above the
    /// autopilots' minimum-satellite checks (PX4 `EKF2_REQ_NSATS` = 6, ArduPilot 6), so that
    /// the checks that gate fusion are the accuracies.
    pub satellites: u8,
    /// User-equivalent range error that turns `horiz_accuracy` into `hdop`
    /// (`hdop = horiz_accuracy / uere`), so hdop means what it would for a GPS as accurate.
    pub uere: Metres,
}

impl Default for GpsInputConfig {
    fn default() -> Self {
        Self {
            gps_id: 0,
            onboard_gps_id: None,
            satellites: 10,
            uere: Metres(5.0),
        }
    }
}

/// `GPS_INPUT` for `fix`. `previous_us` is the capture time of the fix sent before it: the
/// tracked velocity is a difference of fixes, so its accuracy is
/// `sqrt(2) * horiz_accuracy / dt`; without it the velocity is flagged unknown.
///
/// Always flagged unknown: altitude, vertical velocity, VDOP and vertical accuracy (a photo
/// fix is horizontal only; the autopilot keeps its barometer for height).
pub fn gps_input(
    fix: &TimedFix,
    previous_us: Option<u64>,
    config: &GpsInputConfig,
) -> GPS_INPUT_DATA {
    let p = &fix.position;
    let sigma = p.horizontal_error.0;
    let mut ignore = GpsInputIgnoreFlags::GPS_INPUT_IGNORE_FLAG_ALT
        | GpsInputIgnoreFlags::GPS_INPUT_IGNORE_FLAG_VDOP
        | GpsInputIgnoreFlags::GPS_INPUT_IGNORE_FLAG_VEL_VERT
        | GpsInputIgnoreFlags::GPS_INPUT_IGNORE_FLAG_VERTICAL_ACCURACY;
    let dt_s = previous_us
        .filter(|&prev| prev < fix.time_us)
        .map(|prev| (fix.time_us - prev) as f64 / 1e6);
    let (vn, ve, speed_accuracy) = match (p.velocity, dt_s) {
        (Some(v), Some(dt)) => (
            v.north_mps,
            v.east_mps,
            (std::f64::consts::SQRT_2 * sigma / dt).max(MIN_SPEED_ACCURACY_MPS),
        ),
        _ => {
            ignore |= GpsInputIgnoreFlags::GPS_INPUT_IGNORE_FLAG_VEL_HORIZ
                | GpsInputIgnoreFlags::GPS_INPUT_IGNORE_FLAG_SPEED_ACCURACY;
            (0.0, 0.0, 0.0)
        }
    };
    let time = gps_time(fix.time_us);
    GPS_INPUT_DATA {
        time_usec: fix.time_us,
        time_week_ms: time.week_ms,
        time_week: time.week,
        lat: degrees_e7(p.point.lat_deg()),
        lon: degrees_e7(p.point.lon_deg()),
        alt: 0.0,
        hdop: (sigma / config.uere.0) as f32,
        vdop: 0.0,
        vn: vn as f32,
        ve: ve as f32,
        vd: 0.0,
        speed_accuracy: speed_accuracy as f32,
        horiz_accuracy: sigma as f32,
        vert_accuracy: 0.0,
        ignore_flags: ignore,
        gps_id: match (fix.onboard, config.onboard_gps_id) {
            (true, Some(id)) => id,
            _ => config.gps_id,
        },
        fix_type: GpsFixType::GPS_FIX_TYPE_3D_FIX,
        satellites_visible: config.satellites,
    }
}

/// Degrees as MAVLink's degE7 integers (the protocol layer has checked the range).
fn degrees_e7(deg: f64) -> i32 {
    (deg * 1e7).round() as i32
}

#[cfg(test)]
mod tests {
    use super::*;
    use wildfix_protocol::{Degrees, LatLon, Velocity};

    fn fix(time_us: u64, velocity: Option<Velocity>) -> TimedFix {
        TimedFix {
            time_us,
            position: Position {
                point: LatLon::new(47.397_123_4, -8.545_678_9).unwrap(),
                horizontal_error: Metres(2.5),
                heading: Degrees(10.0),
                velocity,
                inliers: 120,
                confidence: 0.9,
            },
            onboard: false,
        }
    }

    #[test]
    fn gps_time_of_known_instants() {
        // The GPS epoch itself (plus the leap seconds GPS has gained since).
        assert_eq!(
            gps_time(GPS_EPOCH_UNIX_S * 1_000_000),
            GpsTime {
                week: 0,
                week_ms: 18_000
            }
        );
        // 2024-01-01T00:00:00Z is GPS week 2295, Monday 00:00:18 GPS (86,418 s into the week).
        assert_eq!(
            gps_time(1_704_067_200_000_000),
            GpsTime {
                week: 2295,
                week_ms: 86_418_000
            }
        );
    }

    #[test]
    fn fix_maps_with_honest_accuracies() {
        let v = Velocity {
            east_mps: 1.5,
            north_mps: -3.0,
        };
        let m = gps_input(
            &fix(2_000_000, Some(v)),
            Some(1_000_000),
            &GpsInputConfig::default(),
        );
        assert_eq!((m.lat, m.lon), (473_971_234, -85_456_789));
        assert_eq!(m.horiz_accuracy, 2.5);
        assert_eq!(m.hdop, 0.5);
        assert_eq!((m.vn, m.ve, m.vd), (-3.0, 1.5, 0.0));
        assert!((f64::from(m.speed_accuracy) - 2.5 * 2f64.sqrt()).abs() < 1e-5);
        assert_eq!(m.fix_type, GpsFixType::GPS_FIX_TYPE_3D_FIX);
        assert_eq!((m.satellites_visible, m.gps_id), (10, 0));
        assert_eq!(m.time_usec, 2_000_000);
        let onboard = TimedFix {
            onboard: true,
            ..fix(2_000_000, None)
        };
        let config = GpsInputConfig {
            onboard_gps_id: Some(1),
            ..GpsInputConfig::default()
        };
        assert_eq!(
            gps_input(&onboard, None, &config).gps_id,
            1,
            "its own instance"
        );
        let edge = fix(2_000_000, None);
        assert_eq!(gps_input(&edge, None, &config).gps_id, 0);
        use GpsInputIgnoreFlags as F;
        assert_eq!(
            m.ignore_flags,
            F::GPS_INPUT_IGNORE_FLAG_ALT
                | F::GPS_INPUT_IGNORE_FLAG_VDOP
                | F::GPS_INPUT_IGNORE_FLAG_VEL_VERT
                | F::GPS_INPUT_IGNORE_FLAG_VERTICAL_ACCURACY
        );
    }

    #[test]
    fn velocity_without_a_baseline_is_unknown() {
        let v = Some(Velocity {
            east_mps: 1.0,
            north_mps: 1.0,
        });
        let config = GpsInputConfig::default();
        for (velocity, previous) in [(v, None), (v, Some(5_000_000)), (None, Some(1))] {
            let m = gps_input(&fix(2_000_000, velocity), previous, &config);
            assert!(m
                .ignore_flags
                .contains(GpsInputIgnoreFlags::GPS_INPUT_IGNORE_FLAG_VEL_HORIZ));
            assert!(m
                .ignore_flags
                .contains(GpsInputIgnoreFlags::GPS_INPUT_IGNORE_FLAG_SPEED_ACCURACY));
            assert_eq!((m.vn, m.ve, m.speed_accuracy), (0.0, 0.0, 0.0));
        }
    }
}
