//! # wildfix edge server
//!
//! The localization service around the engine (`wildfix-engine`): drones send frames as Zenoh
//! queries, the edge answers each with a fix or the reason there is none.
//!
//! - [`config`]: the service's settings (JSON5 file + command-line overrides), and the
//!   session file of a coordinator or operator console.
//! - [`convert`]: protocol frame -> engine request, engine outcome -> protocol fix.
//! - [`service`]: the Zenoh queryables, the queue fair by engine time, the coordinator's
//!   grants enforced, the engine worker pool and its watchdog, per-drone tracking, status.
//! - [`coordinator`]: the swarm coordinator (who serves which drone, how fast) and the
//!   operators' fleet report.
//! - [`site`]: a secured site's router: its zenohd configuration (mutual TLS, per-drone and
//!   per-worker access control) written or run in-process.
//! - [`operator`]: the operator's view: follows a site over Zenoh, serves a live web map,
//!   GeoJSON and Prometheus metrics.
//! - [`heap`]: the C allocator tuned so a long-running worker's memory stays flat.
//! - [`demo`]: an edge and a drone agent in one process over loopback.
//!
//! The `edge-server` binary is the command line over this library (its `cli` module, one
//! submodule per role: tools, worker, swarm, site); `bench` measures the engine.
//!
//! See `docs/ARCHITECTURE.md` ("Edge offload over Zenoh") for the path of a frame and where
//! each decision lives.

#![warn(missing_docs)]

mod admission;
pub mod config;
pub mod convert;
pub mod coordinator;
pub mod demo;
mod error;
mod fair_queue;
pub mod heap;
pub mod operator;
pub mod service;
pub mod site;

pub use error::ServiceError;
