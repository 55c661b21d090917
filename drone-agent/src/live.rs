//! Live flight (`drone-agent fly`): frames from a [`crate::camera`] (an RTSP stream, a V4L2
//! device, a folder the camera writes into), each with its capture time on this computer's
//! clock; its attitude, gimbal angles and height are the autopilot's at that time (its
//! telemetry history, interpolated), and its fix goes to the autopilot stamped with that
//! capture time, so the forwarder's maximum fix age holds from the shutter.
//!
//! A frame is sent only when it is fresh (taken within the maximum photo age of now); every
//! photo a folder camera passes over is a row with the reason. The flight runs through the
//! agent's pacing loop ([`crate::pace`]), as a replay does: at each slot of the capture rate
//! (or the coordinator's grant) the camera's newest frame is taken and queued for the edge;
//! the camera is asked again shortly while it has none.
//!
//! [`forward_fix`] hands a frame's fix to the flight controller, live or replayed.

use std::time::Duration;

use crate::camera::{Camera, Shot};
use crate::link::EdgeLink;
use crate::pace::{self, Next, Pending, Steps};
use crate::prepare::build_frame;
use crate::replay::{Pacing, ReplayConfig};
use crate::rows::FrameRow;
use crate::rows::Side;
use crate::AgentError;
#[cfg(feature = "onboard")]
use crate::{
    link::{Answer, Exchange},
    rows::FrameOutcome,
};
use wildfix_autopilot::connection::FcLink;
use wildfix_autopilot::forward::Forwarder;
use wildfix_autopilot::gps_input::TimedFix;
use wildfix_autopilot::telemetry::{CameraPose, NEAR};
use wildfix_dataset::PhotoMeta;
use wildfix_geo::{Heading, LatLon, UnixMicros};
use wildfix_protocol::Frame;
#[cfg(feature = "onboard")]
use wildfix_protocol::{Fix, LatencyBreakdown, WorkerId};

#[cfg(feature = "onboard")]
pub use crate::onboard::Onboard;

/// Without the `onboard` feature there is no onboard localizer: [`fly`] is given `None`.
#[cfg(not(feature = "onboard"))]
#[derive(Debug)]
pub enum Onboard {}

/// Which frames are fresh enough, and how long to fly.
#[derive(Debug, Clone, PartialEq)]
pub struct LiveConfig {
    /// Frames taken longer ago than this, or further in the future, are not sent.
    pub max_photo_age: Duration,
    /// Stop after this long; `None`: until [`ReplayConfig::stop`].
    pub duration: Option<Duration>,
}

/// Flies live with `camera` until stopped or `live.duration` has passed: one row per frame
/// taken (and per photo a folder camera passed over), in order. With `onboard`, frames are
/// localized on this computer while no edge worker is up, and when the edge does not answer
/// one; edge fixes keep its track, so it searches near the last one.
///
/// # Errors
/// [`AgentError::Invalid`] for a bad configuration, lockstep pacing or a zero photo age; the
/// camera's error when it cannot be read any more. Link problems end up in the rows.
pub fn fly(
    camera: &mut dyn Camera,
    mut onboard: Option<&mut Onboard>,
    live: &LiveConfig,
    config: &ReplayConfig,
    fc: &FcLink,
    forwarder: &Forwarder,
    on_row: impl FnMut(&FrameRow),
) -> Result<Vec<FrameRow>, AgentError> {
    config.validate()?;
    if config.pacing == Pacing::Lockstep {
        return Err(AgentError::Invalid(
            "fly takes frames at the capture rate: give a rate > 0".into(),
        ));
    }
    if live.max_photo_age.is_zero() {
        return Err(AgentError::Invalid("maximum photo age must be > 0".into()));
    }
    let max_age_us = live.max_photo_age.as_micros() as u64;
    let mut seq = 0u64;
    let mut next_seq = || {
        seq += 1;
        seq - 1
    };
    let capture = |rows: &mut dyn FnMut(FrameRow)| {
        let grab = camera.grab()?;
        for passed in grab.passed {
            rows(FrameRow::not_sent(
                next_seq(),
                &passed.filename,
                passed.truth,
                passed.why,
            ));
        }
        let Some(shot) = grab.newest else {
            return Ok(Next::NotYet);
        };
        let p = Pending {
            seq: next_seq(),
            filename: shot.capture.meta.filename.clone(),
            truth: shot.capture.meta.truth,
            item: shot,
        };
        match freshness(p.item.taken.0, UnixMicros::now().0, max_age_us) {
            Ok(()) => Ok(Next::Photo(p)),
            Err(why) => {
                rows(p.not_sent(why));
                Ok(Next::NotYet)
            }
        }
    };
    let send = |link: &mut EdgeLink, p: Pending<Shot>| {
        let onboard = onboard.as_deref_mut();
        send(link, onboard, config, fc, forwarder, p, max_age_us)
    };
    let steps = Steps {
        capture,
        // Built when sent, with the telemetry around the capture time.
        prepare: Ok,
        send,
    };
    pace::fly(config, live.duration, steps, on_row)
}

/// `Ok` when a photo taken at `taken_us` may be sent at `now_us`; else the row's reason.
fn freshness(taken_us: u64, now_us: u64, max_age_us: u64) -> Result<(), String> {
    let age_s = (now_us as f64 - taken_us as f64) / 1e6;
    let bound_s = max_age_us as f64 / 1e6;
    if now_us.saturating_sub(taken_us) > max_age_us {
        Err(format!(
            "not sent: taken {age_s:.1} s ago, more than the maximum photo age of {bound_s} s"
        ))
    } else if taken_us.saturating_sub(now_us) > max_age_us {
        Err(format!(
            "not sent: taken {:.1} s in the future (camera clock ahead of this computer's?)",
            -age_s
        ))
    } else {
        Ok(())
    }
}

/// Sends a waiting frame (if still fresh) with the autopilot's pose at its capture time; its
/// fix, if any, to the autopilot.
fn send(
    link: &mut EdgeLink,
    onboard: Option<&mut Onboard>,
    config: &ReplayConfig,
    fc: &FcLink,
    forwarder: &Forwarder,
    p: Pending<Shot>,
    max_age_us: u64,
) -> FrameRow {
    let Shot {
        capture: mut live,
        taken,
    } = p.item;
    if let Err(why) = freshness(taken.0, UnixMicros::now().0, max_age_us) {
        return FrameRow::not_sent(p.seq, &p.filename, p.truth, why);
    }
    apply_camera(fc.camera_at(taken), &mut live.meta);
    if live.meta.altitude.is_none() {
        // The edge needs a height to scale the photo; any other value would be a guess.
        let why = format!(
            "not sent: no altitude from the autopilot within {} ms of the capture time",
            NEAR.as_millis()
        );
        return FrameRow::not_sent(p.seq, &p.filename, p.truth, why);
    }
    match build_frame(&live, &config.drone_id, p.seq, taken.0, config.max_bytes) {
        Ok(mut frame) => {
            let row = FrameRow {
                captured_at_us: Some(taken.0),
                attitude: Some(frame.attitude),
                altitude: Some(frame.altitude),
                ..exchange(link, onboard, &mut frame, &p.filename, p.truth)
            };
            forward_fix(forwarder, &row);
            row
        }
        Err(why) => FrameRow::not_sent(p.seq, &p.filename, p.truth, format!("not sent: {why}")),
    }
}

/// The frame's answer: the edge's; with `onboard`, this computer's while no edge worker is up
/// or when the edge did not answer it.
fn exchange(
    link: &mut EdgeLink,
    onboard: Option<&mut Onboard>,
    frame: &mut Frame,
    filename: &str,
    truth: Option<LatLon>,
) -> FrameRow {
    let seq = frame.seq;
    let Some(onboard) = onboard else {
        return FrameRow::from_exchange(seq, filename, truth, &link.send(frame));
    };
    #[cfg(not(feature = "onboard"))]
    match *onboard {}
    #[cfg(feature = "onboard")]
    {
        if link.routing().edge_up() {
            let row = FrameRow::from_exchange(seq, filename, truth, &link.send(frame));
            match &row.outcome {
                FrameOutcome::Fix(position) => onboard.follow(frame.capture_time_us, position),
                FrameOutcome::NotAnswered(why) => {
                    tracing::warn!("#{seq}: no answer from the edge ({why}): localized onboard");
                }
                _ => {}
            }
            if !matches!(row.outcome, FrameOutcome::NotAnswered(_)) {
                return row;
            }
        }
        let begin = std::time::Instant::now();
        let status = onboard.localize(frame);
        let answer = Answer::Fix(Fix {
            drone_id: frame.drone_id.clone(),
            seq,
            // No worker: the drone's own engine answered.
            worker_id: WorkerId::new("onboard").expect("a valid id"),
            status,
            latency: LatencyBreakdown::default(),
        });
        let exchange = Exchange {
            answer,
            round_trip: begin.elapsed(),
        };
        FrameRow {
            side: Side::Onboard,
            server: None,
            ..FrameRow::from_exchange(seq, filename, truth, &exchange)
        }
    }
}

/// Overwrites what the autopilot knew of the camera at the capture time; the rest stays as
/// the photo said (a stream frame says nothing: a field with no telemetry near its capture
/// time is left out, never filled with a stale value).
fn apply_camera(camera: CameraPose, meta: &mut PhotoMeta) {
    meta.altitude = camera.altitude.map(|a| a.0).or(meta.altitude);
    meta.gimbal_pitch = camera.pitch.map(|d| d.0).or(meta.gimbal_pitch);
    meta.gimbal_roll = camera.roll.map(|d| d.0).or(meta.gimbal_roll);
    meta.gimbal_yaw = camera.yaw.map(Heading::degrees).or(meta.gimbal_yaw);
}

/// Offers the row's fix, if it has one, to the flight controller, stamped with the frame's
/// capture time (its send time when the capture time is unknown).
pub fn forward_fix(forwarder: &Forwarder, row: &FrameRow) {
    if let Some(&position) = row.position() {
        forwarder.offer(TimedFix {
            time_us: row.captured_at_us.unwrap_or(row.sent_at_us),
            position,
            onboard: row.side == Side::Onboard,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_photos_within_the_age_are_fresh() {
        let now = 10_000_000_000;
        assert_eq!(freshness(now - 1_500_000, now, 2_000_000), Ok(()));
        assert_eq!(freshness(now + 1_000_000, now, 2_000_000), Ok(()));
        let old = freshness(now - 3_600_000_000, now, 2_000_000).unwrap_err();
        assert!(old.contains("taken 3600.0 s ago"), "{old}");
        let ahead = freshness(now + 3_000_000, now, 2_000_000).unwrap_err();
        assert!(ahead.contains("3.0 s in the future"), "{ahead}");
    }
}
