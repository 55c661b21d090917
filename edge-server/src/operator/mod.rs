//! The operator's view of a site: follows it over Zenoh as an operator (every published
//! answer, every worker status, the coordinator's fleet report when there is one) and serves
//! a live web map, the fleet as GeoJSON and Prometheus metrics (`edge-server web`).
//!
//! - [`picture`]: what is known of each drone and worker, bounded.
//! - [`metrics`]: the Prometheus counters, histograms and gauges.
//! - [`basemap`]: the map's imagery as XYZ tiles.
//! - [`http`]: the axum routes and the server-sent events.

pub mod basemap;
pub mod http;
pub mod metrics;
pub mod picture;

use std::sync::mpsc;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use parking_lot::Mutex;
use tokio::sync::broadcast;
use wildfix_geo::UnixMicros;
use wildfix_protocol::{decode_fix, decode_status, keys};
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

use crate::coordinator;
use crate::ServiceError;
use basemap::Basemap;
use metrics::Metrics;
use picture::{Event, Ignored, Picture};

/// How often the coordinator is asked for the fleet report (its grants), and how long an
/// answer is waited for; with no coordinator on the site the view works without grants.
const FLEET_PERIOD: Duration = Duration::from_secs(2);
const FLEET_TIMEOUT: Duration = Duration::from_millis(1500);
/// Events buffered per page; a page further behind gets a fresh snapshot instead.
const EVENT_BUFFER: usize = 1024;

/// What the web server reads: the picture, the metrics, the basemap and the event feed.
pub struct View {
    picture: Mutex<Picture>,
    metrics: Metrics,
    basemap: Basemap,
    events: broadcast::Sender<Event>,
}

impl View {
    /// A view over `basemap`, with nothing seen yet.
    pub fn new(basemap: Basemap) -> Arc<Self> {
        Arc::new(Self {
            picture: Mutex::new(Picture::default()),
            metrics: Metrics::default(),
            basemap,
            events: broadcast::channel(EVENT_BUFFER).0,
        })
    }

    /// Takes in one published answer (on `key`, which must name its drone).
    fn answer(&self, key: &str, bytes: &[u8]) {
        let fix = match decode_fix(bytes) {
            Ok(fix) => fix,
            Err(e) => return self.reject("undecodable", &format!("answer on {key}: {e}")),
        };
        if !keys::parse_uav_key(key).is_ok_and(|(drone, _)| drone == fix.drone_id) {
            return self.reject(
                "key_mismatch",
                &format!("answer of {} on {key}", fix.drone_id),
            );
        }
        // Sent under the picture's lock: pages get the changes in the order the picture took
        // them, and a snapshot's event number tells a page which events it already holds.
        let mut picture = self.picture.lock();
        match picture.answer(&fix, UnixMicros::now()) {
            Ok(event) => {
                self.metrics.answer(&fix);
                // No page listening is not an error.
                let _ = self.events.send(event);
            }
            Err(why) => {
                drop(picture);
                self.reject(ignored(why), &format!("answer of {}", fix.drone_id));
            }
        }
    }

    /// Takes in one worker status (on `key`, which must name its worker).
    fn status(&self, key: &str, bytes: &[u8]) {
        let status = match decode_status(bytes) {
            Ok(status) => status,
            Err(e) => return self.reject("undecodable", &format!("status on {key}: {e}")),
        };
        if !keys::parse_edge_key(key).is_ok_and(|(worker, _)| worker == status.worker_id) {
            let what = format!("status of {} on {key}", status.worker_id);
            return self.reject("key_mismatch", &what);
        }
        let worker = status.worker_id.clone();
        let taken = self
            .picture
            .lock()
            .status(status.clone(), UnixMicros::now());
        match taken {
            Ok(forgotten) => {
                self.metrics.status(&status);
                forgotten.iter().for_each(|w| self.metrics.forget(w));
            }
            Err(why) => self.reject(ignored(why), &format!("status of {worker}")),
        }
    }

    /// Counts a message not taken in; logs the first few and then every thousandth.
    fn reject(&self, why: &'static str, what: &str) {
        let n = self.metrics.reject(why);
        if n <= 10 || n % 1000 == 0 {
            tracing::warn!("ignored {what}: {why} ({n} ignored so far)");
        }
    }

    /// The current snapshot and a receiver of every event after it (taken under one lock,
    /// so a page misses nothing and sees nothing twice).
    pub fn subscribe(&self) -> (Event, broadcast::Receiver<Event>) {
        let picture = self.picture.lock();
        (picture.snapshot(UnixMicros::now()), self.events.subscribe())
    }

    /// The side panel's figures now.
    pub fn panel(&self) -> Event {
        self.picture.lock().panel(UnixMicros::now())
    }

    /// The fleet as an RFC 7946 FeatureCollection.
    pub fn geojson(&self) -> serde_json::Value {
        self.picture.lock().geojson(UnixMicros::now())
    }

    /// The metrics as OpenMetrics text.
    pub fn metrics(&self) -> String {
        self.metrics.render()
    }

    /// The basemap.
    pub fn basemap(&self) -> &Basemap {
        &self.basemap
    }
}

/// The Zenoh side of the view: its subscriptions and the fleet poller, until dropped.
pub struct Follower {
    session: Session,
    _subscribers: Vec<Subscriber<()>>,
    stop: Option<mpsc::Sender<()>>,
    poller: Option<JoinHandle<()>>,
}

impl Follower {
    /// Subscribes `view` to the site's answers and worker status on `session`, and asks the
    /// coordinator for its fleet report every two seconds.
    pub fn start(session: Session, view: Arc<View>) -> Result<Self, ServiceError> {
        let subscribe = |key: &'static str, what, take: fn(&View, &str, &[u8])| {
            let view = view.clone();
            session
                .declare_subscriber(key)
                .callback(move |s: Sample| {
                    take(&view, s.key_expr().as_str(), &s.payload().to_bytes())
                })
                .wait()
                .map_err(|source| ServiceError::Zenoh { what, source })
        };
        let subscribers = vec![
            subscribe(keys::ALL_FIXES, "cannot subscribe to answers", View::answer)?,
            subscribe(
                keys::ALL_EDGE_STATUS,
                "cannot subscribe to worker status",
                View::status,
            )?,
        ];
        view.picture.lock().joined();
        let (stop, stopped) = mpsc::channel::<()>();
        let poll_session = session.clone();
        let poller = std::thread::Builder::new()
            .name("fleet-poll".into())
            .spawn(move || loop {
                match coordinator::fetch_fleet(&poll_session, FLEET_TIMEOUT) {
                    Ok(report) => view.picture.lock().fleet(&report, UnixMicros::now()),
                    Err(e) => tracing::debug!("no fleet report: {e}"),
                }
                if !matches!(
                    stopped.recv_timeout(FLEET_PERIOD),
                    Err(mpsc::RecvTimeoutError::Timeout)
                ) {
                    break;
                }
            })
            .map_err(|e| ServiceError::Config(format!("cannot start a thread: {e}")))?;
        Ok(Self {
            session,
            _subscribers: subscribers,
            stop: Some(stop),
            poller: Some(poller),
        })
    }
}

impl Drop for Follower {
    fn drop(&mut self) {
        self.stop.take();
        if let Some(poller) = self.poller.take() {
            if poller.join().is_err() {
                tracing::error!("the fleet poller panicked");
            }
        }
        if let Err(e) = self.session.close().wait() {
            tracing::warn!("session not closed cleanly: {e}");
        }
    }
}

/// The metric label of why a message was not taken in.
fn ignored(why: Ignored) -> &'static str {
    match why {
        Ignored::TooManyDrones => "too_many_drones",
        Ignored::TooManyWorkers => "too_many_workers",
    }
}
