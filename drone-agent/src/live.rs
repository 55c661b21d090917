//! Live flight (`drone-agent fly`): the folder the camera writes into is watched for new
//! photos; each one's capture time comes from its EXIF, its attitude and height from the
//! autopilot's telemetry when it is sent, and the fix of a frame goes to the autopilot
//! stamped with that capture time, so the forwarder's maximum fix age holds from the shutter.
//!
//! A photo is sent only when it is fresh (taken within the maximum photo age of now, by this
//! computer's clock) and was not sent before in this run; every other photo is a row with the
//! reason. One frame at a time, at most at the capture rate: the newest fresh photo waits for
//! its slot and replaces an older waiting one.
//!
//! [`forward_fix`] hands a frame's fix to the flight controller, live or replayed.

use std::collections::hash_map::DefaultHasher;
use std::collections::HashSet;
use std::hash::{Hash, Hasher};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use crate::link::EdgeLink;
use crate::prepare::build_frame;
use crate::replay::{Pacing, ReplayConfig};
use crate::rows::FrameRow;
use crate::source::{Capture, FolderWatch};
use crate::AgentError;
use wildfix_autopilot::connection::FcLink;
use wildfix_autopilot::forward::Forwarder;
use wildfix_autopilot::gps_input::TimedFix;
use wildfix_autopilot::telemetry::CameraPose;
use wildfix_dataset::exif::exif_capture_time_us;
use wildfix_dataset::PhotoMeta;
use wildfix_geo::UnixMicros;

/// The folder is looked at this often at least, so a photo is not left to age.
const MAX_POLL: Duration = Duration::from_millis(100);

/// Where live photos come from and which are fresh enough.
#[derive(Debug, Clone, PartialEq)]
pub struct LiveConfig {
    /// The folder the camera writes its JPEGs into.
    pub folder: PathBuf,
    /// Photos taken longer ago than this, or further in the future, are not sent.
    pub max_photo_age: Duration,
    /// Stop after this long; `None`: until [`ReplayConfig::stop`].
    pub duration: Option<Duration>,
}

/// A fresh photo waiting for its slot.
struct Candidate {
    seq: u64,
    capture: Capture,
    taken_us: u64,
    hash: u64,
}

/// Flies live until stopped or `live.duration` has passed: one row per photo seen, in order.
///
/// # Errors
/// [`AgentError::Invalid`] for a rate that is not > 0 or a zero photo age; [`AgentError::Io`]
/// when the folder cannot be listed. Link problems end up in the rows.
pub fn fly(
    live: &LiveConfig,
    config: &ReplayConfig,
    fc: &FcLink,
    forwarder: &Forwarder,
    mut on_row: impl FnMut(&FrameRow),
) -> Result<Vec<FrameRow>, AgentError> {
    let period = match config.pacing {
        Pacing::Rate(hz) if hz.is_finite() && hz > 0.0 => Duration::from_secs_f64(1.0 / hz),
        Pacing::Rate(hz) => return Err(AgentError::Invalid(format!("rate must be > 0, got {hz}"))),
        Pacing::Lockstep => {
            return Err(AgentError::Invalid(
                "fly watches its folder at the capture rate: give a rate > 0".into(),
            ))
        }
    };
    if live.max_photo_age.is_zero() {
        return Err(AgentError::Invalid("maximum photo age must be > 0".into()));
    }
    let mut watch = FolderWatch::new(&live.folder);
    let mut link = EdgeLink::new(config.link.clone(), config.timeout);
    link.announce(&config.drone_id);
    if !link.wait_for_edge(config.wait_for_edge) {
        tracing::warn!("no edge seen within {:?}", config.wait_for_edge);
    }
    let max_age_us = live.max_photo_age.as_micros() as u64;
    let end = live.duration.map(|d| Instant::now() + d);
    let mut sent: HashSet<u64> = HashSet::new();
    let mut rows = Vec::new();
    let mut emit = |row: FrameRow| {
        on_row(&row);
        rows.push(row);
    };
    let skipped = |c: Candidate, why: &str| {
        FrameRow::not_sent(
            c.seq,
            &c.capture.meta.filename,
            c.capture.meta.truth,
            why.into(),
        )
    };
    let mut seq = 0u64;
    let mut waiting: Option<Candidate> = None;
    let mut next_send = Instant::now();
    while !config.stop.is_stopped() && end.is_none_or(|end| Instant::now() < end) {
        for path in watch.changed()? {
            let Some((filename, bytes)) = watch.read(&path) else {
                continue;
            };
            let hash = {
                let mut h = DefaultHasher::new();
                bytes.hash(&mut h);
                h.finish()
            };
            let taken_us = exif_capture_time_us(&bytes);
            let capture = Capture::dji(filename, bytes);
            let this = seq;
            seq += 1;
            let refused = if sent.contains(&hash) {
                Err("not sent: this photo was already sent in this run".to_owned())
            } else {
                taken_us
                    .ok_or_else(|| "not sent: no EXIF capture time (DateTimeOriginal)".to_owned())
            }
            .and_then(|taken_us| {
                freshness(taken_us, UnixMicros::now().0, max_age_us).map(|()| taken_us)
            });
            match refused {
                Err(why) => emit(FrameRow::not_sent(
                    this,
                    &capture.meta.filename,
                    capture.meta.truth,
                    why,
                )),
                Ok(taken_us) => {
                    let new = Candidate {
                        seq: this,
                        capture,
                        taken_us,
                        hash,
                    };
                    // Keep the newest photo; the other one becomes a row.
                    let older = match waiting.take() {
                        Some(old) if old.taken_us > new.taken_us => {
                            waiting = Some(old);
                            Some(new)
                        }
                        old => {
                            waiting = Some(new);
                            old
                        }
                    };
                    if let Some(older) = older {
                        emit(skipped(older, "skipped: a newer photo came first"));
                    }
                }
            }
        }
        if Instant::now() >= next_send {
            if let Some(c) = waiting.take() {
                next_send = Instant::now() + period;
                emit(send(
                    &mut link, config, fc, forwarder, c, max_age_us, &mut sent,
                ));
            }
        }
        let wake = next_send.max(Instant::now() + MAX_POLL.min(period));
        if config
            .stop
            .sleep_until(end.map_or(wake, |end| end.min(wake)))
        {
            break;
        }
    }
    if let Some(c) = waiting {
        emit(skipped(c, "interrupted: stopped before it was sent"));
    }
    Ok(rows)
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

/// Sends a waiting photo (if still fresh) with the autopilot's attitude; its fix, if any, to
/// the autopilot.
fn send(
    link: &mut EdgeLink,
    config: &ReplayConfig,
    fc: &FcLink,
    forwarder: &Forwarder,
    c: Candidate,
    max_age_us: u64,
    sent: &mut HashSet<u64>,
) -> FrameRow {
    let mut live = c.capture;
    if let Err(why) = freshness(c.taken_us, UnixMicros::now().0, max_age_us) {
        return FrameRow::not_sent(c.seq, &live.meta.filename, live.meta.truth, why);
    }
    apply_camera(fc.telemetry().camera(), &mut live.meta);
    match build_frame(&live, &config.drone_id, c.seq, c.taken_us, config.max_bytes) {
        Ok(mut frame) => {
            sent.insert(c.hash);
            let row = FrameRow {
                captured_at_us: Some(c.taken_us),
                ..FrameRow::from_exchange(
                    c.seq,
                    &live.meta.filename,
                    live.meta.truth,
                    &link.send(&mut frame),
                )
            };
            forward_fix(forwarder, &row);
            row
        }
        Err(why) => FrameRow::not_sent(
            c.seq,
            &live.meta.filename,
            live.meta.truth,
            format!("not sent: {why}"),
        ),
    }
}

/// Overwrites what the autopilot knows of the camera; the rest stays as the photo said.
fn apply_camera(camera: CameraPose, meta: &mut PhotoMeta) {
    meta.altitude = camera.altitude.map(|a| a.0).or(meta.altitude);
    meta.gimbal_pitch = camera.pitch.map(|d| d.0).or(meta.gimbal_pitch);
    meta.gimbal_roll = camera.roll.map(|d| d.0).or(meta.gimbal_roll);
    meta.gimbal_yaw = camera.yaw.map(|d| d.0).or(meta.gimbal_yaw);
}

/// Offers the row's fix, if it has one, to the flight controller, stamped with the frame's
/// capture time (its send time when the capture time is unknown).
pub fn forward_fix(forwarder: &Forwarder, row: &FrameRow) {
    if let Some(&position) = row.position() {
        forwarder.offer(TimedFix {
            time_us: row.captured_at_us.unwrap_or(row.sent_at_us),
            position,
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
