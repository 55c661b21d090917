//! The edge service's settings: a JSON5 file (every field optional), then command-line
//! overrides on top; and the JSON5 session file of a coordinator or operator console.

use std::path::Path;
use std::time::Duration;

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use wildfix_net::ZenohOptions;
use wildfix_protocol::WorkerId;

use crate::ServiceError;

/// Everything `edge-server serve` can be told besides the map.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServiceConfig {
    /// The Zenoh session: mode, listen and connect endpoints, scouting.
    pub zenoh: ZenohOptions,
    /// This worker's id, in its liveliness token and status key.
    pub worker_id: WorkerId,
    /// Engine threads; 0 = one per CPU core.
    pub workers: usize,
    /// A frame older than this when a worker picks it up is dropped as stale: a position
    /// that old is of no use to the drone's navigation filter. Its age is the edge's own time
    /// since it arrived plus the age the drone reported at send, never a comparison of the
    /// two clocks. Kept below the agent's 2 s answer timeout, so a frame that could no longer
    /// be answered in time is dropped with a reason instead of costing engine time for an
    /// answer nobody waits for.
    pub stale_after_ms: u64,
    /// Frames waiting for a worker at most; at the bound a newcomer pushes out the oldest
    /// frame of the drone with the most queued (answered queue-full). One frame of a drone
    /// waits at most: a newer one cancels its older ones, queued or running.
    pub queue_bound: usize,
    /// No longer used: one frame of a drone waits at most (its newer frame cancels the
    /// older). Accepted, with a warning, so that files written for older releases still load.
    #[serde(skip_serializing)]
    pub per_drone_queue: Option<usize>,
    /// Frames per second this worker announces it can serve; `None`: measured (engine
    /// threads over the mean engine time).
    pub capacity_fps: Option<f32>,
    /// Period of the status heartbeat.
    pub status_period_ms: u64,
    /// An engine job running longer than this (stuck, or far over its deadline) withdraws the
    /// worker's liveliness token, so the coordinator and the drones move away; it is declared
    /// again once no job is over it.
    pub watchdog_ms: u64,
}

impl Default for ServiceConfig {
    fn default() -> Self {
        Self {
            // No endpoint by default: a standalone edge listens (`--listen`), a site worker
            // connects to its router (`--connect`), and a default port would clash with a
            // router on the same host.
            zenoh: ZenohOptions::default(),
            worker_id: WorkerId::new("edge-1")
                .unwrap_or_else(|_| unreachable!("a valid literal id")),
            workers: 0,
            stale_after_ms: 1500,
            queue_bound: 16,
            per_drone_queue: None,
            capacity_fps: None,
            status_period_ms: 1000,
            watchdog_ms: 10_000,
        }
    }
}

impl ServiceConfig {
    /// Reads a JSON5 file; missing fields keep their defaults.
    ///
    /// # Errors
    /// [`ServiceError::Config`] when the file cannot be read or parsed.
    pub fn load(path: &Path) -> Result<Self, ServiceError> {
        let config: Self = read_json5(path)?;
        config.validate()?;
        if config.per_drone_queue.is_some() {
            tracing::warn!(
                "{}: per_drone_queue is no longer used (a drone's newer frame cancels its older one)",
                path.display()
            );
        }
        Ok(config)
    }

    /// Checks the values that have no sensible meaning at zero.
    ///
    /// # Errors
    /// [`ServiceError::Config`] naming the bad value.
    pub fn validate(&self) -> Result<(), ServiceError> {
        if self.zenoh.listen.is_empty() && self.zenoh.connect.is_empty() {
            return Err(ServiceError::Config(
                "give an endpoint to listen on (--listen tcp/0.0.0.0:7447) or a router to connect to (--connect)".into(),
            ));
        }
        if self.queue_bound == 0 {
            return Err(ServiceError::Config(
                "queue_bound must be at least 1".into(),
            ));
        }
        if self
            .capacity_fps
            .is_some_and(|c| !(c.is_finite() && c > 0.0))
        {
            return Err(ServiceError::Config(
                "capacity_fps must be a positive number".into(),
            ));
        }
        if self.stale_after_ms == 0 || self.status_period_ms == 0 || self.watchdog_ms == 0 {
            return Err(ServiceError::Config(
                "stale_after_ms, status_period_ms and watchdog_ms must be > 0".into(),
            ));
        }
        Ok(())
    }

    /// Engine threads to start: `workers`, or one per core.
    pub fn worker_threads(&self) -> usize {
        match self.workers {
            0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
            n => n,
        }
    }

    /// The stale-frame age.
    pub fn stale_after(&self) -> Duration {
        Duration::from_millis(self.stale_after_ms)
    }

    /// The longest an engine job may run before the worker withdraws its token.
    pub fn watchdog(&self) -> Duration {
        Duration::from_millis(self.watchdog_ms)
    }
}

/// Reads the JSON5 session options (mode, listen and connect endpoints, TLS) of a
/// coordinator or operator console; missing fields keep their defaults.
///
/// # Errors
/// [`ServiceError::Config`] when the file cannot be read or parsed.
pub fn load_session(path: &Path) -> Result<ZenohOptions, ServiceError> {
    read_json5(path)
}

/// Reads and parses a JSON5 file, an error naming the file.
fn read_json5<T: DeserializeOwned>(path: &Path) -> Result<T, ServiceError> {
    let bad = |reason: String| ServiceError::Config(format!("{}: {reason}", path.display()));
    let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
    json5::from_str(&text).map_err(|e| bad(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_partial_json5_and_rejects_unknown_fields() {
        let c: ServiceConfig = json5::from_str("{ worker_id: 'edge-b', zenoh: { mode: 'router', connect: ['tcp/10.0.0.1:7447'] }, queue_bound: 4 }").unwrap();
        assert_eq!(c.worker_id.as_str(), "edge-b");
        assert_eq!(c.queue_bound, 4);
        assert_eq!(c.stale_after_ms, 1500);
        assert_eq!(c.zenoh.connect, ["tcp/10.0.0.1:7447"]);
        assert!(json5::from_str::<ServiceConfig>("{ queue: 4 }").is_err());
        assert!(json5::from_str::<ServiceConfig>("{ worker_id: 'bad id' }").is_err());
        // A file of an older release still loads.
        let old: ServiceConfig = json5::from_str("{ per_drone_queue: 2 }").unwrap();
        assert_eq!(old.per_drone_queue, Some(2));
        assert!(ServiceConfig {
            queue_bound: 0,
            ..c.clone()
        }
        .validate()
        .is_err());
        c.validate().unwrap();
        // Neither listening nor connecting is a configuration mistake, not a silent edge.
        assert!(ServiceConfig::default().validate().is_err());
    }
}
