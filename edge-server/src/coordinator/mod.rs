//! The swarm coordinator: watches workers (liveliness tokens `wildfix/edge/<id>` and their
//! heartbeats) and drones (presence tokens `wildfix/uav/<id>/presence` and the fixes workers
//! publish), decides who serves whom with [`view::SwarmView`], and publishes each drone's
//! [`Assignment`] on `wildfix/uav/<id>/assignment`. It answers operators' fleet queries on
//! `wildfix/coordinator/fleet`.
//!
//! It holds no state that matters beyond a restart: liveliness history and heartbeats (which
//! list the drones each worker serves) rebuild the view, and drones keep their last assignment
//! meanwhile. A dead worker's drones are re-planned as soon as its token disappears.

pub mod view;

use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use wildfix_net::ZenohOptions;
use wildfix_protocol::{
    decode_fix, decode_status, encode, keys, Assignment, DroneId, EdgeStatus, Fix, WorkerId,
};
use zenoh::liveliness::LivelinessToken;
use zenoh::query::Query;
use zenoh::sample::{Sample, SampleKind};
use zenoh::{Session, Wait};

use crate::ServiceError;
use view::{PolicyParams, SwarmView};

/// How the coordinator runs.
#[derive(Debug, Clone, PartialEq)]
pub struct CoordinatorConfig {
    /// Its Zenoh session (a client of the site router, usually).
    pub zenoh: ZenohOptions,
    /// How often the assignments are re-planned.
    pub tick: Duration,
    /// How often every assignment is re-published, for drones that missed one.
    pub republish: Duration,
    /// The assignment policy.
    pub policy: PolicyParams,
}

impl Default for CoordinatorConfig {
    fn default() -> Self {
        Self {
            zenoh: ZenohOptions::default(),
            tick: Duration::from_millis(200),
            republish: Duration::from_secs(1),
            policy: PolicyParams::default(),
        }
    }
}

/// What the Zenoh callbacks hand to the coordinator thread.
enum Event {
    WorkerUp(WorkerId),
    WorkerDown(WorkerId),
    Status(EdgeStatus),
    DroneUp(DroneId),
    DroneDown(DroneId),
    Fix(Fix),
    Fleet(Query),
}

/// A running coordinator. Stop it with [`Coordinator::shutdown`] (dropping it does the same).
pub struct Coordinator {
    stop: Option<Sender<()>>,
    thread: Option<JoinHandle<()>>,
}

impl Coordinator {
    /// Opens the session, declares the subscribers, the fleet queryable and the liveliness
    /// token, and starts planning.
    ///
    /// # Errors
    /// [`ServiceError::Net`] when the session cannot open, [`ServiceError::Zenoh`] when a
    /// declaration fails.
    pub fn start(config: &CoordinatorConfig) -> Result<Self, ServiceError> {
        let session = config.zenoh.open()?;
        let zenoh = |what| move |source| ServiceError::Zenoh { what, source };
        let (tx, events) = mpsc::channel::<Event>();
        let send = move |tx: &Sender<Event>, e: Event| {
            // Fails only while the coordinator thread is stopping.
            let _ = tx.send(e);
        };
        let edge_events = tx.clone();
        let edges = session
            .liveliness()
            .declare_subscriber(keys::ALL_EDGES)
            .history(true)
            .callback(
                move |s: Sample| match keys::parse_edge_key(s.key_expr().as_str()) {
                    Ok((id, _)) if s.kind() == SampleKind::Put => {
                        send(&edge_events, Event::WorkerUp(id))
                    }
                    Ok((id, _)) => send(&edge_events, Event::WorkerDown(id)),
                    Err(e) => tracing::warn!("ignored worker token: {e}"),
                },
            )
            .wait()
            .map_err(zenoh("cannot subscribe to worker liveliness"))?;
        let drone_events = tx.clone();
        let presence = session
            .liveliness()
            .declare_subscriber(keys::ALL_PRESENCE)
            .history(true)
            .callback(
                move |s: Sample| match keys::parse_uav_key(s.key_expr().as_str()) {
                    Ok((id, _)) if s.kind() == SampleKind::Put => {
                        send(&drone_events, Event::DroneUp(id))
                    }
                    Ok((id, _)) => send(&drone_events, Event::DroneDown(id)),
                    Err(e) => tracing::warn!("ignored presence token: {e}"),
                },
            )
            .wait()
            .map_err(zenoh("cannot subscribe to drone presence"))?;
        let status_events = tx.clone();
        let statuses = session
            .declare_subscriber(keys::ALL_EDGE_STATUS)
            .callback(
                move |s: Sample| match decode_status(&s.payload().to_bytes()) {
                    Ok(status) => send(&status_events, Event::Status(status)),
                    Err(e) => tracing::warn!("ignored status on {}: {e}", s.key_expr()),
                },
            )
            .wait()
            .map_err(zenoh("cannot subscribe to worker status"))?;
        let fix_events = tx.clone();
        let fixes = session
            .declare_subscriber(keys::ALL_FIXES)
            .callback(move |s: Sample| match decode_fix(&s.payload().to_bytes()) {
                Ok(fix) => send(&fix_events, Event::Fix(fix)),
                Err(e) => tracing::warn!("ignored fix on {}: {e}", s.key_expr()),
            })
            .wait()
            .map_err(zenoh("cannot subscribe to fixes"))?;
        let fleet_events = tx;
        let fleet = session
            .declare_queryable(keys::FLEET)
            .callback(move |q: Query| send(&fleet_events, Event::Fleet(q)))
            .wait()
            .map_err(zenoh("cannot declare the fleet queryable"))?;
        let token = session
            .liveliness()
            .declare_token(keys::COORDINATOR)
            .wait()
            .map_err(zenoh("cannot declare the liveliness token"))?;
        let (stop, stopped) = mpsc::channel();
        let config = config.clone();
        let thread = std::thread::Builder::new()
            .name("coordinator".into())
            .spawn(move || {
                let running = Running {
                    view: SwarmView::new(config.policy.clone(), Instant::now()),
                    session,
                    config,
                };
                running.run(&events, &stopped, token);
                // Declarations live until the loop ends.
                drop((edges, presence, statuses, fixes, fleet));
            })
            .map_err(|e| ServiceError::Config(format!("cannot start a thread: {e}")))?;
        tracing::info!("coordinator up");
        Ok(Self {
            stop: Some(stop),
            thread: Some(thread),
        })
    }

    /// Stops planning, undeclares the token and closes the session. Drones keep their last
    /// assignment.
    pub fn shutdown(mut self) {
        self.stop_now();
    }

    fn stop_now(&mut self) {
        self.stop.take();
        if let Some(t) = self.thread.take() {
            if t.join().is_err() {
                tracing::error!("the coordinator thread panicked");
            }
        }
    }
}

impl Drop for Coordinator {
    fn drop(&mut self) {
        self.stop_now();
    }
}

struct Running {
    view: SwarmView,
    session: Session,
    config: CoordinatorConfig,
}

impl Running {
    fn run(mut self, events: &Receiver<Event>, stopped: &Receiver<()>, token: LivelinessToken) {
        let mut next_plan = Instant::now();
        let mut next_republish = Instant::now() + self.config.republish;
        while let Err(mpsc::TryRecvError::Empty) = stopped.try_recv() {
            let wait = next_plan.saturating_duration_since(Instant::now());
            match events.recv_timeout(wait) {
                Ok(event) => {
                    // A dead worker's drones must not wait for the next tick.
                    let urgent = matches!(event, Event::WorkerDown(_));
                    self.apply(event);
                    if urgent {
                        next_plan = Instant::now();
                    }
                }
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => break,
            }
            let now = Instant::now();
            if now >= next_plan {
                for a in self.view.plan(now) {
                    tracing::info!(
                        "assign {} -> {} at {:.2} Hz",
                        a.drone_id,
                        a.worker_id.as_ref().map_or("any worker", WorkerId::as_str),
                        a.max_frame_rate_hz
                    );
                    self.publish(&a);
                }
                next_plan = now + self.config.tick;
            }
            if now >= next_republish {
                let all: Vec<Assignment> = self.view.assignments().cloned().collect();
                for a in &all {
                    self.publish(a);
                }
                next_republish = now + self.config.republish;
            }
        }
        if let Err(e) = token.undeclare().wait() {
            tracing::warn!("coordinator token not undeclared: {e}");
        }
        if let Err(e) = self.session.close().wait() {
            tracing::warn!("coordinator session not closed cleanly: {e}");
        }
    }

    fn apply(&mut self, event: Event) {
        let now = Instant::now();
        match event {
            Event::WorkerUp(id) => {
                tracing::info!("worker {id} up");
                self.view.worker_up(id);
            }
            Event::WorkerDown(id) => {
                tracing::warn!("worker {id} gone");
                self.view.worker_down(&id);
            }
            Event::Status(status) => self.view.status(status),
            Event::DroneUp(id) => self.view.drone_up(id),
            Event::DroneDown(id) => self.view.drone_down(&id, now),
            Event::Fix(fix) => self.view.fix(&fix, now),
            Event::Fleet(query) => {
                let sent = match encode(&self.view.report(now)) {
                    Ok(bytes) => query.reply(keys::FLEET, bytes).wait(),
                    Err(e) => query.reply_err(format!("fleet report: {e}")).wait(),
                };
                if let Err(e) = sent {
                    tracing::warn!("fleet reply not sent: {e}");
                }
            }
        }
    }

    fn publish(&self, a: &Assignment) {
        let sent = encode(a).map_err(|e| e.to_string()).and_then(|bytes| {
            self.session
                .put(keys::assignment(&a.drone_id), bytes)
                .wait()
                .map_err(|e| e.to_string())
        });
        if let Err(e) = sent {
            tracing::warn!("assignment of {} not published: {e}", a.drone_id);
        }
    }
}

/// Asks the coordinator for its fleet report, waiting at most `timeout`.
///
/// # Errors
/// [`ServiceError::Config`] saying why there is no report: no coordinator answered, or its
/// answer was an error or unreadable.
pub fn fetch_fleet(
    session: &Session,
    timeout: Duration,
) -> Result<wildfix_protocol::FleetReport, ServiceError> {
    let replies = session
        .get(keys::FLEET)
        .timeout(timeout)
        .wait()
        .map_err(|source| ServiceError::Zenoh {
            what: "fleet query failed",
            source,
        })?;
    let reply = replies
        .recv()
        .map_err(|_| ServiceError::Config("no coordinator answered the fleet query".into()))?;
    match reply.result() {
        Ok(sample) => wildfix_protocol::decode_fleet(&sample.payload().to_bytes())
            .map_err(|e| ServiceError::Config(format!("unreadable fleet report: {e}"))),
        Err(e) => Err(ServiceError::Config(format!(
            "coordinator refused: {}",
            e.payload()
                .try_to_string()
                .unwrap_or_else(|_| "<binary>".into())
        ))),
    }
}

/// The fleet report as an operator's table.
pub fn render_fleet(report: &wildfix_protocol::FleetReport) -> String {
    use std::fmt::Write;
    let mut out = String::new();
    let _ = writeln!(
        out,
        "coordinator up {} s; {} workers, {} drones",
        report.coordinator_uptime_s,
        report.workers.len(),
        report.drones.len()
    );
    let _ = writeln!(
        out,
        "{:<16} {:>9} {:>8} {:>6} {:>9} {:>9} {:>7}",
        "WORKER", "CAP fps", "fps", "queue", "p50 ms", "p95 ms", "drones"
    );
    for w in &report.workers {
        let _ = writeln!(
            out,
            "{:<16} {:>9.1} {:>8.1} {:>6} {:>9.0} {:>9.0} {:>7}",
            w.worker_id.as_str(),
            w.capacity_fps,
            w.frames_per_s,
            w.queue_depth,
            w.latency_ms.p50,
            w.latency_ms.p95,
            w.drones.len()
        );
    }
    let _ = writeln!(
        out,
        "{:<16} {:<16} {:>7} {:>7} {:>12} {:>12} {:>8} {:>8} {:>9}",
        "DRONE", "WORKER", "Hz", "online", "lat", "lon", "age s", "err m", "clock s"
    );
    for d in &report.drones {
        let worker = d.worker_id.as_ref().map_or("-", WorkerId::as_str);
        // The drone's clock as its worker estimates it (any worker that lists it otherwise).
        let clock = report
            .workers
            .iter()
            .filter(|w| d.worker_id.as_ref() == Some(&w.worker_id))
            .chain(&report.workers)
            .find_map(|w| w.clocks.iter().find(|c| c.drone_id == d.drone_id))
            .map_or("-".to_owned(), |c| {
                format!("{:+.1}", c.offset_ms as f64 / 1000.0)
            });
        let (lat, lon, age, err) = d.last_fix.map_or(
            (
                "-".to_owned(),
                "-".to_owned(),
                "-".to_owned(),
                "-".to_owned(),
            ),
            |f| {
                (
                    format!("{:.6}", f.point.lat_deg()),
                    format!("{:.6}", f.point.lon_deg()),
                    format!("{:.1}", f.age_ms as f64 / 1000.0),
                    format!("{:.1}", f.horizontal_error.0),
                )
            },
        );
        let _ = writeln!(
            out,
            "{:<16} {:<16} {:>7.2} {:>7} {:>12} {:>12} {:>8} {:>8} {:>9}",
            d.drone_id.as_str(),
            worker,
            d.max_frame_rate_hz,
            if d.online { "yes" } else { "no" },
            lat,
            lon,
            age,
            err,
            clock
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use wildfix_protocol::{
        Area, DroneClock, DroneSummary, FleetReport, LatLon, LatencyPercentiles,
    };

    #[test]
    fn fleet_table_shows_each_drones_clock_offset() {
        let (w, d) = (
            WorkerId::new("edge-a").unwrap(),
            DroneId::new("d1").unwrap(),
        );
        let corner = LatLon::new(0.0, 0.0).unwrap();
        let report = FleetReport {
            coordinator_uptime_s: 3,
            workers: vec![EdgeStatus {
                worker_id: w.clone(),
                capacity_fps: 4.0,
                coverage: Area {
                    north_west: corner,
                    south_east: corner,
                },
                frames_per_s: 1.0,
                queue_depth: 0,
                latency_ms: LatencyPercentiles::default(),
                drones: vec![d.clone()],
                clocks: vec![DroneClock {
                    drone_id: d.clone(),
                    offset_ms: -3_040,
                }],
                uptime_s: 9,
            }],
            drones: vec![
                DroneSummary {
                    drone_id: d,
                    worker_id: Some(w),
                    max_frame_rate_hz: 1.0,
                    online: true,
                    last_fix: None,
                },
                DroneSummary {
                    drone_id: DroneId::new("d2").unwrap(),
                    worker_id: None,
                    max_frame_rate_hz: 1.0,
                    online: false,
                    last_fix: None,
                },
            ],
        };
        let table = render_fleet(&report);
        let row = |name: &str| {
            table
                .lines()
                .find(|l| l.starts_with(name))
                .unwrap_or_else(|| panic!("{table}"))
                .split_whitespace()
                .last()
                .map(str::to_owned)
        };
        assert_eq!(row("d1 ").as_deref(), Some("-3.0"), "{table}");
        assert_eq!(row("d2 ").as_deref(), Some("-"), "{table}");
    }
}
