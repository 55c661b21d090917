//! The drone's link to the edge: one Zenoh query per frame, answered by a [`Fix`] or by why
//! there is none. The link also follows the swarm coordinator: it declares the drone's
//! presence token, takes the [`Assignment`] published for it, and sends to the assigned worker
//! while that worker's liveliness token is up — to any worker otherwise, so a dead worker or a
//! silent coordinator never leaves the drone without a route.

use std::collections::HashSet;
use std::sync::Arc;
use std::time::{Duration, Instant};

use parking_lot::Mutex;

use wildfix_protocol::{
    decode_assignment, decode_fix, encode, keys, Assignment, DroneId, Fix, Frame, WorkerId,
    MAX_AGE_AT_SEND_US, MAX_TIMEOUT_MS,
};
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Subscriber;
use zenoh::query::{ConsolidationMode, QueryTarget};
use zenoh::sample::{Sample, SampleKind};
use zenoh::{Session, Wait};

use wildfix_geo::UnixMicros;
use wildfix_net::ZenohOptions;

/// What came back for one frame.
#[derive(Debug, Clone, PartialEq)]
pub enum Answer {
    /// The edge's answer (a position, a no-fix or a drop, with the server's timings).
    Fix(Fix),
    /// The edge refused the frame or sent something unreadable; the reason.
    Rejected(String),
    /// No edge took the query (none reachable, or the session is not open).
    Unavailable,
    /// An edge took it but did not answer in time.
    TimedOut,
}

/// One frame's exchange with the edge.
#[derive(Debug, Clone, PartialEq)]
pub struct Exchange {
    /// What came back.
    pub answer: Answer,
    /// From sending the query to its answer (or to giving up).
    pub round_trip: Duration,
}

/// What the coordinator last told this drone, and which workers are alive: where its next
/// frame goes and how fast it may send.
#[derive(Debug, Default)]
pub struct Routing {
    assignment: Mutex<Option<Assignment>>,
    live_workers: Mutex<HashSet<WorkerId>>,
}

impl Routing {
    /// The frame rate the coordinator granted, if it has spoken.
    pub fn granted_rate_hz(&self) -> Option<f64> {
        self.assignment
            .lock()
            .as_ref()
            .map(|a| f64::from(a.max_frame_rate_hz))
    }

    /// The worker frames go to now: the assigned one, while its liveliness token is up.
    pub fn worker(&self) -> Option<WorkerId> {
        let assigned = self
            .assignment
            .lock()
            .as_ref()
            .and_then(|a| a.worker_id.clone())?;
        self.live_workers
            .lock()
            .contains(&assigned)
            .then_some(assigned)
    }

    /// Whether any edge worker's liveliness token is up (followed from the first frame on).
    pub fn edge_up(&self) -> bool {
        !self.live_workers.lock().is_empty()
    }

    /// The key the next frame of `drone` is sent on.
    fn frame_key(&self, drone: &DroneId) -> String {
        match self.worker() {
            Some(worker) => keys::frame_to(drone, &worker),
            None => keys::frame(drone),
        }
    }

    fn assigned(&self, sample: &Sample, drone: &DroneId) {
        match decode_assignment(&sample.payload().to_bytes()) {
            Ok(a) if &a.drone_id == drone => {
                let mut current = self.assignment.lock();
                if current.as_ref() != Some(&a) {
                    tracing::info!(
                        "{drone}: assigned to {} at {:.2} Hz",
                        a.worker_id.as_ref().map_or("any worker", WorkerId::as_str),
                        a.max_frame_rate_hz
                    );
                }
                *current = Some(a);
            }
            Ok(a) => tracing::warn!("{drone}: ignored an assignment for {}", a.drone_id),
            Err(e) => tracing::warn!("{drone}: unreadable assignment: {e}"),
        }
    }

    fn worker_token(&self, sample: &Sample) {
        if let Ok((worker, _)) = keys::parse_edge_key(sample.key_expr().as_str()) {
            let mut live = self.live_workers.lock();
            if sample.kind() == SampleKind::Put {
                live.insert(worker);
            } else {
                live.remove(&worker);
            }
        }
    }
}

/// The session and what it declared for the drone; dropping it undeclares them.
struct Open {
    session: Session,
    /// Declared on the first frame, when the drone's id is known.
    declared: Option<(DroneId, LivelinessToken, Subscriber<()>, Subscriber<()>)>,
}

/// A lazily opened session to the edge. Zenoh reconnects a lost link by itself; when the
/// session could not be opened at all (client mode with the edge down), every frame tries again.
pub struct EdgeLink {
    options: ZenohOptions,
    timeout: Duration,
    open: Option<Open>,
    routing: Arc<Routing>,
}

impl EdgeLink {
    /// A link with these session options, giving up on a frame after `timeout`.
    pub fn new(options: ZenohOptions, timeout: Duration) -> Self {
        Self {
            options,
            timeout,
            open: None,
            routing: Arc::default(),
        }
    }

    /// The routing state the link follows (shared, so a capture loop can read the granted rate).
    pub fn routing(&self) -> Arc<Routing> {
        self.routing.clone()
    }

    fn session(&mut self) -> Option<&Session> {
        if self.open.is_none() {
            match self.options.open() {
                Ok(session) => {
                    self.open = Some(Open {
                        session,
                        declared: None,
                    })
                }
                Err(e) => tracing::warn!("edge link: {e}"),
            }
        }
        self.open.as_ref().map(|o| &o.session)
    }

    /// Opens the session if needed, declares `drone`'s presence and follows its assignments
    /// (once per session; the first [`EdgeLink::send`] does it otherwise).
    pub fn announce(&mut self, drone: &DroneId) {
        if self.session().is_none() {
            return;
        }
        let Some(open) = self.open.as_mut() else {
            return;
        };
        if open.declared.as_ref().is_some_and(|d| &d.0 == drone) {
            return;
        }
        let session = &open.session;
        let routing = self.routing.clone();
        let assignments = {
            let (routing, drone) = (routing.clone(), drone.clone());
            session
                .declare_subscriber(keys::assignment(&drone))
                .callback(move |s: Sample| routing.assigned(&s, &drone))
                .wait()
        };
        let workers = session
            .liveliness()
            .declare_subscriber(keys::ALL_EDGES)
            .history(true)
            .callback(move |s: Sample| routing.worker_token(&s))
            .wait();
        let token = session
            .liveliness()
            .declare_token(keys::presence(drone))
            .wait();
        match (token, assignments, workers) {
            (Ok(t), Ok(a), Ok(w)) => open.declared = Some((drone.clone(), t, a, w)),
            (t, a, w) => {
                let e = [t.err(), a.err(), w.err()].into_iter().flatten().next();
                tracing::warn!(
                    "{drone}: not following the coordinator: {}",
                    e.map_or_else(String::new, |e| e.to_string())
                );
            }
        }
    }

    /// Waits up to `patience` for an edge's liveliness token; whether one was seen.
    pub fn wait_for_edge(&mut self, patience: Duration) -> bool {
        let deadline = Instant::now() + patience;
        loop {
            if let Some(session) = self.session() {
                let seen = session
                    .liveliness()
                    .get(keys::ALL_EDGES)
                    .timeout(Duration::from_millis(200))
                    .wait()
                    // Every reply is read: dropping the channel early makes Zenoh log an error
                    // for each further worker's token.
                    .is_ok_and(|replies| {
                        std::iter::from_fn(|| replies.recv().ok())
                            .filter(|r| r.result().is_ok())
                            .count()
                            > 0
                    });
                if seen {
                    return true;
                }
            }
            if Instant::now() >= deadline {
                return false;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Stamps `frame`'s age at send (now minus its capture time, both on this drone's clock:
    /// the edge never compares the two clocks) and the link's timeout (the edge gives up on
    /// the frame when this drone does), sends it and waits for its answer, at most that
    /// timeout.
    pub fn send(&mut self, frame: &mut Frame) -> Exchange {
        let age_us = UnixMicros::now().0.saturating_sub(frame.capture_time_us);
        frame.age_at_send_us = u32::try_from(age_us)
            .unwrap_or(u32::MAX)
            .min(MAX_AGE_AT_SEND_US);
        frame.timeout_ms = u32::try_from(self.timeout.as_millis())
            .unwrap_or(u32::MAX)
            .clamp(1, MAX_TIMEOUT_MS);
        let start = Instant::now();
        let answer = self.query(frame, start);
        Exchange {
            answer,
            round_trip: start.elapsed(),
        }
    }

    fn query(&mut self, frame: &Frame, start: Instant) -> Answer {
        let bytes = match encode(frame) {
            Ok(bytes) => bytes,
            Err(e) => return Answer::Rejected(format!("not sent: {e}")),
        };
        let timeout = self.timeout;
        self.announce(&frame.drone_id);
        let key = self.routing.frame_key(&frame.drone_id);
        let Some(session) = self.open.as_ref().map(|o| &o.session) else {
            return Answer::Unavailable;
        };
        let replies = match session
            .get(key)
            .payload(bytes)
            // Deliver the first answer at once rather than after every edge has finished.
            .consolidation(ConsolidationMode::None)
            .target(QueryTarget::BestMatching)
            .timeout(timeout)
            .wait()
        {
            Ok(replies) => replies,
            Err(e) => return Answer::Rejected(format!("query failed: {e}")),
        };
        let Ok(reply) = replies.recv() else {
            // The query ended without any reply: nobody serves frames right now.
            return if start.elapsed() >= timeout {
                Answer::TimedOut
            } else {
                Answer::Unavailable
            };
        };
        match reply.result() {
            Ok(sample) => match decode_fix(&sample.payload().to_bytes()) {
                Ok(fix) if fix.drone_id == frame.drone_id && fix.seq == frame.seq => {
                    Answer::Fix(fix)
                }
                Ok(fix) => Answer::Rejected(format!(
                    "answer for another frame ({} #{})",
                    fix.drone_id, fix.seq
                )),
                Err(e) => Answer::Rejected(format!("unreadable answer: {e}")),
            },
            Err(err) => {
                let text = err
                    .payload()
                    .try_to_string()
                    .map(|s| s.into_owned())
                    .unwrap_or_else(|_| "<binary>".to_owned());
                // Zenoh's own error when the query's timeout fires.
                if text == "Timeout" {
                    Answer::TimedOut
                } else {
                    Answer::Rejected(text)
                }
            }
        }
    }
}
