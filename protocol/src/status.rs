//! Edge-side bookkeeping messages: a worker's heartbeat, and the coordinator's
//! assignment of a drone to a worker.

use serde::{Deserialize, Serialize};

use crate::error::{check_f32, check_len, ProtocolError};
use crate::units::check_area;
use crate::{Area, DroneId, WorkerId};

/// Highest frame rate an [`Assignment`] may grant, in frames per second.
pub const MAX_ASSIGNED_FPS: f32 = 120.0;
/// Most drones one heartbeat lists; keeps a status message far below the small-message limit.
pub const MAX_LISTED_DRONES: usize = 512;

/// Heartbeat an edge worker publishes on [`crate::keys::edge_status`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EdgeStatus {
    /// Which worker.
    pub worker_id: WorkerId,
    /// Frames per second it can serve: engine threads over the recent mean engine time
    /// (or the configured figure). The coordinator shares this among the drones it assigns.
    pub capacity_fps: f32,
    /// The part of the map it holds; drones over it are assigned here first.
    pub coverage: Area,
    /// Frames processed per second, recent average.
    pub frames_per_s: f32,
    /// Frames waiting in the queue now.
    pub queue_depth: u32,
    /// Recent end-to-end latency percentiles.
    pub latency_ms: LatencyPercentiles,
    /// Drones served recently (at most [`MAX_LISTED_DRONES`]): what a restarted
    /// coordinator rebuilds its assignments from.
    pub drones: Vec<DroneId>,
    /// The clock offset estimated for each drone of `drones` that sent a frame recently (at
    /// most [`MAX_LISTED_DRONES`]).
    pub clocks: Vec<DroneClock>,
    /// Seconds since the worker started.
    pub uptime_s: u64,
}

/// How far a drone's clock is from the edge worker's, as the worker estimates it from the
/// frames it receives (edge receive time against the drone's capture time plus the frame's
/// age at send; the best of a few seconds, as network delay only adds).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct DroneClock {
    /// Which drone.
    pub drone_id: DroneId,
    /// The drone's clock minus the worker's, milliseconds (negative: the drone is behind).
    pub offset_ms: i64,
}

/// Latency percentiles in milliseconds.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct LatencyPercentiles {
    /// Median.
    pub p50: f32,
    /// 95th percentile.
    pub p95: f32,
    /// 99th percentile.
    pub p99: f32,
}

impl EdgeStatus {
    /// Check that every rate and latency is finite and non-negative, the coverage box is
    /// ordered and the drone list is bounded. [`crate::encode`] calls this.
    pub fn validate(&self) -> Result<(), ProtocolError> {
        let non_negative = |v: f32| v >= 0.0;
        check_f32("capacity_fps", self.capacity_fps, non_negative, ">= 0")?;
        check_area(&self.coverage, "coverage")?;
        check_len("drones", &self.drones, MAX_LISTED_DRONES)?;
        check_len("clocks", &self.clocks, MAX_LISTED_DRONES)?;
        check_f32("frames_per_s", self.frames_per_s, non_negative, ">= 0")?;
        check_f32("latency_ms.p50", self.latency_ms.p50, non_negative, ">= 0")?;
        check_f32("latency_ms.p95", self.latency_ms.p95, non_negative, ">= 0")?;
        check_f32("latency_ms.p99", self.latency_ms.p99, non_negative, ">= 0")
    }
}

/// Coordinator -> drone, on [`crate::keys::assignment`]: which worker to send
/// frames to, and how fast.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Assignment {
    /// The drone being assigned.
    pub drone_id: DroneId,
    /// The worker it should use ([`crate::keys::frame_to`]); `None`: any worker
    /// ([`crate::keys::frame`]), when no live worker is known to cover it.
    pub worker_id: Option<WorkerId>,
    /// Frames per second it may send, in (0, [`MAX_ASSIGNED_FPS`]].
    pub max_frame_rate_hz: f32,
}

impl Assignment {
    /// Check the frame rate. [`crate::encode`] calls this.
    pub fn validate(&self) -> Result<(), ProtocolError> {
        check_f32(
            "max_frame_rate_hz",
            self.max_frame_rate_hz,
            |v| v > 0.0 && v <= MAX_ASSIGNED_FPS,
            "(0, 120] Hz",
        )
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A valid heartbeat.
    pub(crate) fn sample_status() -> EdgeStatus {
        EdgeStatus {
            worker_id: WorkerId::new("edge-a1").unwrap(),
            capacity_fps: 20.0,
            coverage: Area {
                north_west: wildfix_geo::LatLon::new(60.41, 22.44).unwrap(),
                south_east: wildfix_geo::LatLon::new(60.40, 22.46).unwrap(),
            },
            frames_per_s: 14.5,
            queue_depth: 3,
            latency_ms: LatencyPercentiles {
                p50: 38.0,
                p95: 61.5,
                p99: 90.2,
            },
            drones: vec![DroneId::new("m30t-07").unwrap()],
            clocks: vec![DroneClock {
                drone_id: DroneId::new("m30t-07").unwrap(),
                offset_ms: -3_000,
            }],
            uptime_s: 86_400,
        }
    }

    /// A valid assignment.
    pub(crate) fn sample_assignment() -> Assignment {
        Assignment {
            drone_id: DroneId::new("m30t-07").unwrap(),
            worker_id: Some(WorkerId::new("edge-a1").unwrap()),
            max_frame_rate_hz: 5.0,
        }
    }

    #[test]
    fn status_validation() {
        sample_status().validate().unwrap();
        let mut s = sample_status();
        s.latency_ms.p99 = f32::NAN;
        assert_eq!(
            s.validate(),
            Err(ProtocolError::NotFinite {
                field: "latency_ms.p99"
            })
        );
        let mut s = sample_status();
        s.frames_per_s = -1.0;
        assert!(s.validate().is_err());
        let mut s = sample_status();
        s.drones = vec![DroneId::new("d").unwrap(); MAX_LISTED_DRONES + 1];
        assert!(matches!(
            s.validate(),
            Err(ProtocolError::TooMany {
                field: "drones",
                ..
            })
        ));
        let mut s = sample_status();
        s.clocks = vec![s.clocks[0].clone(); MAX_LISTED_DRONES + 1];
        assert!(s.validate().is_err());
        let mut s = sample_status();
        std::mem::swap(&mut s.coverage.north_west, &mut s.coverage.south_east);
        assert!(s.validate().is_err());
    }

    #[test]
    fn assignment_validation() {
        sample_assignment().validate().unwrap();
        for hz in [0.0, -1.0, 121.0, f32::INFINITY, f32::NAN] {
            let mut a = sample_assignment();
            a.max_frame_rate_hz = hz;
            assert!(a.validate().is_err(), "{hz}");
        }
    }
}
