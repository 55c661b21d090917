//! Zenoh key expressions, all in one place so drone, edge and observers agree.
//!
//! | key | what travels on it |
//! | --- | --- |
//! | `wildfix/uav/<drone>/frame` | [`crate::Frame`] as a Zenoh query to any worker; the reply is the [`crate::Fix`] |
//! | `wildfix/uav/<drone>/frame/<worker>` | the same, to the worker the drone is assigned to |
//! | `wildfix/uav/<drone>/fix` | [`crate::Fix`] published for observers |
//! | `wildfix/uav/<drone>/assignment` | [`crate::Assignment`] from the coordinator |
//! | `wildfix/uav/<drone>/presence` | a drone's liveliness token while it flies |
//! | `wildfix/edge/<worker>` | a worker's liveliness token |
//! | `wildfix/edge/<worker>/status` | [`crate::EdgeStatus`] heartbeats |
//! | `wildfix/coordinator` | the coordinator's liveliness token |
//! | `wildfix/coordinator/fleet` | queryable: the [`crate::FleetReport`] |
//!
//! Every per-drone key starts `wildfix/uav/<drone>/`, so access control can give a drone
//! exactly its own keys.
//!
//! Builders take validated ids, so the result is always a concrete key with no
//! wildcards; parsers accept only these exact shapes.

use crate::error::{echo, ProtocolError};
use crate::{DroneId, WorkerId};

/// First chunk of every wildfix key.
pub const ROOT: &str = "wildfix";
/// What every edge worker's queryable declares: frames from any unassigned drone.
pub const ALL_FRAMES: &str = "wildfix/uav/*/frame";
/// Presence tokens of every drone.
pub const ALL_PRESENCE: &str = "wildfix/uav/*/presence";
/// Assignments of every drone.
pub const ALL_ASSIGNMENTS: &str = "wildfix/uav/*/assignment";
/// The coordinator's liveliness token.
pub const COORDINATOR: &str = "wildfix/coordinator";
/// The coordinator's queryable for the [`crate::FleetReport`].
pub const FLEET: &str = "wildfix/coordinator/fleet";
/// Fixes for every drone, for observers.
pub const ALL_FIXES: &str = "wildfix/uav/*/fix";
/// Liveliness tokens of every edge worker.
pub const ALL_EDGES: &str = "wildfix/edge/*";
/// Heartbeats of every edge worker.
pub const ALL_EDGE_STATUS: &str = "wildfix/edge/*/status";

/// The per-drone channels under `wildfix/uav/<drone>/`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum UavChannel {
    /// `.../frame`: frames (queries) to the edge.
    Frame,
    /// `.../fix`: fixes published for observers.
    Fix,
    /// `.../assignment`: worker assignments.
    Assignment,
    /// `.../presence`: the drone's liveliness token.
    Presence,
}

impl UavChannel {
    /// The last chunk of the key.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Frame => "frame",
            Self::Fix => "fix",
            Self::Assignment => "assignment",
            Self::Presence => "presence",
        }
    }
}

/// The per-worker keys under `wildfix/edge/<worker>`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum EdgeChannel {
    /// `wildfix/edge/<worker>` itself: the liveliness token.
    Liveliness,
    /// `.../status`: heartbeats.
    Status,
}

/// `wildfix/uav/<drone>/<channel>`.
pub fn uav(drone: &DroneId, channel: UavChannel) -> String {
    format!("{ROOT}/uav/{drone}/{}", channel.as_str())
}

/// `wildfix/uav/<drone>/frame`: where a drone sends its frames as queries.
pub fn frame(drone: &DroneId) -> String {
    uav(drone, UavChannel::Frame)
}

/// `wildfix/uav/<drone>/fix`: where fixes are published for observers.
pub fn fix(drone: &DroneId) -> String {
    uav(drone, UavChannel::Fix)
}

/// `wildfix/uav/<drone>/assignment`: where the coordinator tells a drone its worker.
pub fn assignment(drone: &DroneId) -> String {
    uav(drone, UavChannel::Assignment)
}

/// `wildfix/uav/<drone>/presence`: the drone's liveliness token while it flies.
pub fn presence(drone: &DroneId) -> String {
    uav(drone, UavChannel::Presence)
}

/// `wildfix/uav/<drone>/frame/<worker>`: frames of a drone to the worker it is assigned to.
pub fn frame_to(drone: &DroneId, worker: &WorkerId) -> String {
    format!("{}/{worker}", frame(drone))
}

/// `wildfix/uav/*/frame/<worker>`: what a worker's second queryable declares, for the drones
/// assigned to it.
pub fn frames_to(worker: &WorkerId) -> String {
    format!("{ALL_FRAMES}/{worker}")
}

/// `wildfix/edge/<worker>`: the worker's liveliness token.
pub fn edge(worker: &WorkerId) -> String {
    format!("{ROOT}/edge/{worker}")
}

/// `wildfix/edge/<worker>/status`: the worker's heartbeats.
pub fn edge_status(worker: &WorkerId) -> String {
    format!("{ROOT}/edge/{worker}/status")
}

/// Split a concrete `wildfix/uav/<drone>/<channel>` key into its drone id and channel.
pub fn parse_uav_key(key: &str) -> Result<(DroneId, UavChannel), ProtocolError> {
    let bad = |reason| ProtocolError::InvalidKey {
        key: echo(key),
        reason,
    };
    let mut chunks = key.split('/');
    let (Some(ROOT), Some("uav"), Some(id), Some(channel), None) = (
        chunks.next(),
        chunks.next(),
        chunks.next(),
        chunks.next(),
        chunks.next(),
    ) else {
        return Err(bad("expected wildfix/uav/<drone>/<channel>"));
    };
    let channel = match channel {
        "frame" => UavChannel::Frame,
        "fix" => UavChannel::Fix,
        "assignment" => UavChannel::Assignment,
        "presence" => UavChannel::Presence,
        _ => {
            return Err(bad(
                "unknown channel (expected frame, fix, assignment or presence)",
            ))
        }
    };
    Ok((DroneId::new(id)?, channel))
}

/// The drone id and, when addressed to one, the worker of a concrete
/// `wildfix/uav/<drone>/frame[/<worker>]` key: what a worker's queryables need for each query.
pub fn parse_frame_key(key: &str) -> Result<(DroneId, Option<WorkerId>), ProtocolError> {
    let (head, worker) = match key.strip_prefix(ROOT).and_then(|k| k.strip_prefix("/uav/")) {
        // `<drone>/frame/<worker>`: split off the worker, if there are four chunks.
        Some(rest) if rest.split('/').count() == 3 => match key.rsplit_once('/') {
            Some((head, worker)) => (head, Some(WorkerId::new(worker)?)),
            None => (key, None),
        },
        _ => (key, None),
    };
    match parse_uav_key(head)? {
        (id, UavChannel::Frame) => Ok((id, worker)),
        _ => Err(ProtocolError::InvalidKey {
            key: echo(key),
            reason: "not a frame key",
        }),
    }
}

/// The drone id of a concrete `wildfix/uav/<drone>/frame[/<worker>]` key.
pub fn drone_id_from_frame_key(key: &str) -> Result<DroneId, ProtocolError> {
    parse_frame_key(key).map(|(id, _)| id)
}

/// Split a concrete `wildfix/edge/<worker>[/status]` key into its worker id and channel.
pub fn parse_edge_key(key: &str) -> Result<(WorkerId, EdgeChannel), ProtocolError> {
    let mut chunks = key.split('/');
    let parsed = match (
        chunks.next(),
        chunks.next(),
        chunks.next(),
        chunks.next(),
        chunks.next(),
    ) {
        (Some(ROOT), Some("edge"), Some(id), None, None) => Some((id, EdgeChannel::Liveliness)),
        (Some(ROOT), Some("edge"), Some(id), Some("status"), None) => {
            Some((id, EdgeChannel::Status))
        }
        _ => None,
    };
    let (id, channel) = parsed.ok_or_else(|| ProtocolError::InvalidKey {
        key: echo(key),
        reason: "expected wildfix/edge/<worker> or wildfix/edge/<worker>/status",
    })?;
    Ok((WorkerId::new(id)?, channel))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn drone() -> DroneId {
        DroneId::new("m30t-07").unwrap()
    }

    fn worker() -> WorkerId {
        WorkerId::new("edge-a1").unwrap()
    }

    #[test]
    fn builds_keys() {
        assert_eq!(frame(&drone()), "wildfix/uav/m30t-07/frame");
        assert_eq!(fix(&drone()), "wildfix/uav/m30t-07/fix");
        assert_eq!(assignment(&drone()), "wildfix/uav/m30t-07/assignment");
        assert_eq!(edge(&worker()), "wildfix/edge/edge-a1");
        assert_eq!(edge_status(&worker()), "wildfix/edge/edge-a1/status");
        assert_eq!(presence(&drone()), "wildfix/uav/m30t-07/presence");
        assert_eq!(
            frame_to(&drone(), &worker()),
            "wildfix/uav/m30t-07/frame/edge-a1"
        );
        assert_eq!(frames_to(&worker()), "wildfix/uav/*/frame/edge-a1");
    }

    #[test]
    fn wildcards_match_builders_shape() {
        // The wildcard constants are the builders with `*` for the id chunk.
        assert_eq!(frame(&drone()).replace("m30t-07", "*"), ALL_FRAMES);
        assert_eq!(fix(&drone()).replace("m30t-07", "*"), ALL_FIXES);
        assert_eq!(edge(&worker()).replace("edge-a1", "*"), ALL_EDGES);
        assert_eq!(
            edge_status(&worker()).replace("edge-a1", "*"),
            ALL_EDGE_STATUS
        );
    }

    #[test]
    fn parses_round_trip() {
        for ch in [
            UavChannel::Frame,
            UavChannel::Fix,
            UavChannel::Assignment,
            UavChannel::Presence,
        ] {
            assert_eq!(parse_uav_key(&uav(&drone(), ch)).unwrap(), (drone(), ch));
        }
        assert_eq!(drone_id_from_frame_key(&frame(&drone())).unwrap(), drone());
        assert_eq!(
            parse_frame_key(&frame_to(&drone(), &worker())).unwrap(),
            (drone(), Some(worker()))
        );
        assert_eq!(parse_frame_key(&frame(&drone())).unwrap(), (drone(), None));
        for key in [
            "wildfix/uav/m30t-07/fix/edge-a1",
            "wildfix/uav/m30t-07/frame/edge a1",
            "wildfix/uav/m30t-07/frame/*",
            "wildfix/uav/m30t-07/frame/a/b",
        ] {
            assert!(parse_frame_key(key).is_err(), "{key:?}");
        }
        assert_eq!(
            parse_edge_key(&edge(&worker())).unwrap(),
            (worker(), EdgeChannel::Liveliness)
        );
        assert_eq!(
            parse_edge_key(&edge_status(&worker())).unwrap(),
            (worker(), EdgeChannel::Status)
        );
    }

    #[test]
    fn rejects_malformed_keys() {
        for key in [
            "",
            "wildfix",
            "wildfix/uav",
            "wildfix/uav/m30t-07",
            "wildfix/uav/m30t-07/frame/",
            "/wildfix/uav/m30t-07/frame",
            "other/uav/m30t-07/frame",
            "wildfix/edge/m30t-07/frame",
            "wildfix/uav/m30t-07/status",
            "wildfix/uav//frame",
            "wildfix/uav/*/frame",
            "wildfix/uav/**/frame",
            "wildfix/uav/a$b/frame",
            "wildfix/uav/a?b/frame",
            "wildfix/uav/a#b/frame",
            "wildfix/uav/a b/frame",
        ] {
            assert!(parse_uav_key(key).is_err(), "{key:?}");
            assert!(drone_id_from_frame_key(key).is_err(), "{key:?}");
        }
        // A worker chunk makes a frame key, never another channel's key.
        assert!(parse_uav_key("wildfix/uav/m30t-07/frame/edge-a1").is_err());
        assert!(matches!(
            drone_id_from_frame_key("wildfix/uav/m30t-07/fix"),
            Err(ProtocolError::InvalidKey {
                reason: "not a frame key",
                ..
            })
        ));
        for key in [
            "wildfix/edge",
            "wildfix/edge/",
            "wildfix/edge/*",
            "wildfix/edge/a1/stats",
            "wildfix/edge/a1/status/x",
            "wildfix/uav/a1",
        ] {
            assert!(parse_edge_key(key).is_err(), "{key:?}");
        }
    }
}
