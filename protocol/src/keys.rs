//! Zenoh key expressions, all in one place so drone, edge and observers agree.
//!
//! | key | what travels on it |
//! | --- | --- |
//! | `wildfix/uav/<drone>/frame` | [`crate::Frame`] as a Zenoh query; the reply is the [`crate::Fix`] |
//! | `wildfix/uav/<drone>/fix` | [`crate::Fix`] published for observers |
//! | `wildfix/uav/<drone>/assignment` | [`crate::Assignment`] from the coordinator |
//! | `wildfix/edge/<worker>` | a worker's liveliness token |
//! | `wildfix/edge/<worker>/status` | [`crate::EdgeStatus`] heartbeats |
//!
//! Builders take validated ids, so the result is always a concrete key with no
//! wildcards; parsers accept only these exact shapes.

use crate::error::{echo, ProtocolError};
use crate::{DroneId, WorkerId};

/// First chunk of every wildfix key.
pub const ROOT: &str = "wildfix";
/// What the edge server's queryable declares: frames from any drone.
pub const ALL_FRAMES: &str = "wildfix/uav/*/frame";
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
}

impl UavChannel {
    /// The last chunk of the key.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Frame => "frame",
            Self::Fix => "fix",
            Self::Assignment => "assignment",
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
        _ => return Err(bad("unknown channel (expected frame, fix or assignment)")),
    };
    Ok((DroneId::new(id)?, channel))
}

/// The drone id from a concrete `wildfix/uav/<drone>/frame` key: what the edge
/// server's queryable needs for each incoming query.
pub fn drone_id_from_frame_key(key: &str) -> Result<DroneId, ProtocolError> {
    match parse_uav_key(key)? {
        (id, UavChannel::Frame) => Ok(id),
        _ => Err(ProtocolError::InvalidKey {
            key: echo(key),
            reason: "not a frame key",
        }),
    }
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
        for ch in [UavChannel::Frame, UavChannel::Fix, UavChannel::Assignment] {
            assert_eq!(parse_uav_key(&uav(&drone(), ch)).unwrap(), (drone(), ch));
        }
        assert_eq!(drone_id_from_frame_key(&frame(&drone())).unwrap(), drone());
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
            "wildfix/uav/m30t-07/frame/extra",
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
