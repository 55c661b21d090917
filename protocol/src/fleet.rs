//! The coordinator's view of the swarm, as operators read it: the reply to a query on
//! [`crate::keys::FLEET`].

use serde::{Deserialize, Serialize};

use crate::error::{check_f32, check_len, ProtocolError};
use wildfix_geo::{LatLon, Metres};

use crate::{DroneId, EdgeStatus, WorkerId, MAX_LISTED_DRONES};

/// Most workers one report lists.
pub const MAX_LISTED_WORKERS: usize = 64;

/// Coordinator -> operator: every known worker and drone.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FleetReport {
    /// Seconds since this coordinator started (a small figure after a restart says its
    /// view is being rebuilt).
    pub coordinator_uptime_s: u64,
    /// Live workers with their latest heartbeat, at most [`MAX_LISTED_WORKERS`].
    pub workers: Vec<EdgeStatus>,
    /// Known drones, at most [`MAX_LISTED_DRONES`].
    pub drones: Vec<DroneSummary>,
}

/// One drone as the coordinator sees it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DroneSummary {
    /// Which drone.
    pub drone_id: DroneId,
    /// Its assigned worker; `None` while no live worker covers it.
    pub worker_id: Option<WorkerId>,
    /// The frame rate it was granted.
    pub max_frame_rate_hz: f32,
    /// Whether its presence token is declared (it is flying and connected).
    pub online: bool,
    /// Its latest position fix, if any.
    pub last_fix: Option<LastFix>,
}

/// The latest fix of a drone.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LastFix {
    /// Where it was.
    pub point: LatLon,
    /// The fix's error estimate (1 sigma).
    pub horizontal_error: Metres,
    /// How long ago the coordinator received it, milliseconds.
    pub age_ms: u64,
}

impl FleetReport {
    /// Check the list bounds and every entry. [`crate::encode`] calls this.
    pub fn validate(&self) -> Result<(), ProtocolError> {
        check_len("workers", &self.workers, MAX_LISTED_WORKERS)?;
        check_len("drones", &self.drones, MAX_LISTED_DRONES)?;
        self.workers.iter().try_for_each(EdgeStatus::validate)?;
        self.drones.iter().try_for_each(|d| {
            check_f32(
                "max_frame_rate_hz",
                d.max_frame_rate_hz,
                |v| v >= 0.0,
                ">= 0",
            )?;
            d.last_fix.map_or(Ok(()), |f| {
                crate::error::check_f64(
                    "last_fix.horizontal_error",
                    f.horizontal_error.0,
                    |v| v >= 0.0,
                    ">= 0",
                )
            })
        })
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::status::tests::sample_status;

    /// A valid report with one worker and one drone.
    pub(crate) fn sample_fleet() -> FleetReport {
        FleetReport {
            coordinator_uptime_s: 12,
            workers: vec![sample_status()],
            drones: vec![DroneSummary {
                drone_id: DroneId::new("m30t-07").unwrap(),
                worker_id: Some(WorkerId::new("edge-a1").unwrap()),
                max_frame_rate_hz: 2.0,
                online: true,
                last_fix: Some(LastFix {
                    point: LatLon::new(60.405, 22.45).unwrap(),
                    horizontal_error: Metres(3.2),
                    age_ms: 420,
                }),
            }],
        }
    }

    #[test]
    fn fleet_validation() {
        sample_fleet().validate().unwrap();
        let mut f = sample_fleet();
        f.drones[0].last_fix.as_mut().unwrap().horizontal_error = Metres(f64::NAN);
        assert!(f.validate().is_err());
        let mut f = sample_fleet();
        f.workers = vec![sample_status(); MAX_LISTED_WORKERS + 1];
        assert!(matches!(
            f.validate(),
            Err(ProtocolError::TooMany {
                field: "workers",
                ..
            })
        ));
    }
}
