//! The drone's link to the edge: one Zenoh query per frame, answered by a [`Fix`] or by why
//! there is none.

use std::time::{Duration, Instant};

use wildfix_protocol::{decode_fix, encode, keys, Fix, Frame};
use zenoh::query::{ConsolidationMode, QueryTarget};
use zenoh::{Session, Wait};

use crate::net::ZenohOptions;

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

/// A lazily opened session to the edge. Zenoh reconnects a lost link by itself; when the
/// session could not be opened at all (client mode with the edge down), every frame tries again.
pub struct EdgeLink {
    options: ZenohOptions,
    timeout: Duration,
    session: Option<Session>,
}

impl EdgeLink {
    /// A link with these session options, giving up on a frame after `timeout`.
    pub fn new(options: ZenohOptions, timeout: Duration) -> Self {
        Self {
            options,
            timeout,
            session: None,
        }
    }

    fn session(&mut self) -> Option<&Session> {
        if self.session.is_none() {
            match self.options.open() {
                Ok(session) => self.session = Some(session),
                Err(e) => tracing::warn!("edge link: {e}"),
            }
        }
        self.session.as_ref()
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
                    .is_ok_and(|replies| replies.recv().is_ok_and(|r| r.result().is_ok()));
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

    /// Sends `frame` and waits for its answer, at most the link's timeout.
    pub fn send(&mut self, frame: &Frame) -> Exchange {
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
        let Some(session) = self.session() else {
            return Answer::Unavailable;
        };
        let replies = match session
            .get(keys::frame(&frame.drone_id))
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
