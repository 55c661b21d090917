//! The site's service health for Prometheus (`GET /metrics`), counted from what the operator
//! follows: every answer a worker publishes (one per frame it received) and every worker
//! status. Names are prefixed `wildfix_`; labels are the drone, the worker and the reason.

use prometheus_client::encoding::text::encode;
use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{exponential_buckets, Histogram};
use prometheus_client::registry::Registry;
use std::sync::atomic::AtomicU64;
use wildfix_protocol::{EdgeStatus, Fix, FixStatus, WorkerId};

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct FrameLabels {
    drone: String,
    worker: String,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct ReasonLabels {
    drone: String,
    worker: String,
    reason: String,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct WorkerLabels {
    worker: String,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
struct WhyLabels {
    why: &'static str,
}

type GaugeF = Gauge<f64, AtomicU64>;
type Seconds = Family<WorkerLabels, Histogram, fn() -> Histogram>;

/// The registry and its metric families.
pub struct Metrics {
    registry: Registry,
    frames: Family<FrameLabels, Counter>,
    fixes: Family<FrameLabels, Counter>,
    no_fixes: Family<ReasonLabels, Counter>,
    drops: Family<ReasonLabels, Counter>,
    engine: Seconds,
    edge: Seconds,
    queue_depth: Family<WorkerLabels, GaugeF>,
    frames_per_s: Family<WorkerLabels, GaugeF>,
    capacity_fps: Family<WorkerLabels, GaugeF>,
    rejected: Family<WhyLabels, Counter>,
}

/// 5 ms to about 20 s: an engine search on a busy CPU takes up to seconds.
fn seconds_histogram() -> Histogram {
    Histogram::new(exponential_buckets(0.005, 2.0, 13))
}

impl Default for Metrics {
    fn default() -> Self {
        let mut registry = Registry::with_prefix("wildfix");
        let frames = Family::<FrameLabels, Counter>::default();
        registry.register(
            "frames",
            "Frames the edge answered (each frame a worker received ends as one answer)",
            frames.clone(),
        );
        let fixes = Family::<FrameLabels, Counter>::default();
        registry.register("fixes", "Answers with a position", fixes.clone());
        let no_fixes = Family::<ReasonLabels, Counter>::default();
        registry.register(
            "no_fixes",
            "Frames the engine gave no position, by reason code",
            no_fixes.clone(),
        );
        let drops = Family::<ReasonLabels, Counter>::default();
        registry.register(
            "drops",
            "Frames a worker dropped unprocessed, by reason",
            drops.clone(),
        );
        let engine = Seconds::new_with_constructor(seconds_histogram as fn() -> Histogram);
        registry.register(
            "engine_seconds",
            "Engine time of processed frames (the edge's time less the queue wait)",
            engine.clone(),
        );
        let edge = Seconds::new_with_constructor(seconds_histogram as fn() -> Histogram);
        registry.register(
            "edge_seconds",
            "Edge time of answered frames, from receipt to reply (queue + engine)",
            edge.clone(),
        );
        let gauge = |registry: &mut Registry, name: &str, help: &str| {
            let family = Family::<WorkerLabels, GaugeF>::default();
            registry.register(name, help, family.clone());
            family
        };
        let queue_depth = gauge(
            &mut registry,
            "queue_depth",
            "Frames waiting in the worker's queue",
        );
        let frames_per_s = gauge(
            &mut registry,
            "worker_frames_per_second",
            "Frames the worker processed per second, as it reports",
        );
        let capacity_fps = gauge(
            &mut registry,
            "worker_capacity_fps",
            "Frames per second the worker can process, as it reports",
        );
        let rejected = Family::<WhyLabels, Counter>::default();
        registry.register(
            "rejected_messages",
            "Answers and statuses the view did not take in (undecodable, published on another's key, beyond its drone or worker bound)",
            rejected.clone(),
        );
        Self {
            rejected,
            registry,
            frames,
            fixes,
            no_fixes,
            drops,
            engine,
            edge,
            queue_depth,
            frames_per_s,
            capacity_fps,
        }
    }
}

impl Metrics {
    /// Counts one answer.
    pub fn answer(&self, fix: &Fix) {
        let labels = FrameLabels {
            drone: fix.drone_id.as_str().to_owned(),
            worker: fix.worker_id.as_str().to_owned(),
        };
        self.frames.get_or_create(&labels).inc();
        let with_reason = |reason: &str| ReasonLabels {
            drone: labels.drone.clone(),
            worker: labels.worker.clone(),
            reason: reason.to_owned(),
        };
        let worker = WorkerLabels {
            worker: labels.worker.clone(),
        };
        let total_s = fix.latency.total_us as f64 / 1e6;
        match &fix.status {
            FixStatus::Fix(_) => self.fixes.get_or_create(&labels).inc(),
            FixStatus::NoFix { code, .. } => self
                .no_fixes
                .get_or_create(&with_reason(code.as_str()))
                .inc(),
            FixStatus::Dropped { reason } => {
                self.drops
                    .get_or_create(&with_reason(reason.as_str()))
                    .inc();
                return;
            }
        };
        let engine_us = fix.latency.total_us.saturating_sub(fix.latency.queue_us);
        self.engine
            .get_or_create(&worker)
            .observe(engine_us as f64 / 1e6);
        self.edge.get_or_create(&worker).observe(total_s);
    }

    /// Sets a worker's gauges from its status.
    pub fn status(&self, status: &EdgeStatus) {
        let worker = WorkerLabels {
            worker: status.worker_id.as_str().to_owned(),
        };
        self.queue_depth
            .get_or_create(&worker)
            .set(f64::from(status.queue_depth));
        self.frames_per_s
            .get_or_create(&worker)
            .set(f64::from(status.frames_per_s));
        self.capacity_fps
            .get_or_create(&worker)
            .set(f64::from(status.capacity_fps));
    }

    /// Removes a forgotten worker's gauges (its counters stay: they are totals).
    pub fn forget(&self, worker: &WorkerId) {
        let worker = WorkerLabels {
            worker: worker.as_str().to_owned(),
        };
        for family in [&self.queue_depth, &self.frames_per_s, &self.capacity_fps] {
            family.remove(&worker);
        }
    }

    /// Counts a message not taken in; how many so far for that reason.
    pub fn reject(&self, why: &'static str) -> u64 {
        self.rejected.get_or_create(&WhyLabels { why }).inc() + 1
    }

    /// The OpenMetrics text exposition (Prometheus scrapes it as is).
    pub fn render(&self) -> String {
        let mut out = String::new();
        // Writing into a String cannot fail.
        let _ = encode(&mut out, &self.registry);
        out
    }
}
