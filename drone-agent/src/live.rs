//! Live flight (`drone-agent fly`): the folder the camera writes into is watched for new
//! photos; each one's capture time comes from its EXIF, its attitude and height from the
//! autopilot's telemetry when it is sent, and the fix of a frame goes to the autopilot
//! stamped with that capture time, so the forwarder's maximum fix age holds from the shutter.
//!
//! A photo is sent only when it is fresh (taken within the maximum photo age of now, by this
//! computer's clock) and was not sent before in this run; every other photo is a row with the
//! reason. The flight runs through the agent's pacing loop ([`crate::pace`]), as a replay
//! does: at each slot of the capture rate the newest fresh photo is taken (the others seen
//! with it are skipped) and queued for the edge; the folder is looked at again shortly while
//! there is none.
//!
//! [`forward_fix`] hands a frame's fix to the flight controller, live or replayed.

use std::collections::hash_map::DefaultHasher;
use std::collections::HashSet;
use std::hash::{Hash, Hasher};
use std::path::PathBuf;
use std::time::Duration;

use parking_lot::Mutex;

use crate::link::EdgeLink;
use crate::pace::{self, Next, Pending, Steps};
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
use wildfix_geo::{Heading, UnixMicros};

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
    capture: Capture,
    taken_us: u64,
    hash: u64,
}

/// Flies live until stopped or `live.duration` has passed: one row per photo seen, in order.
///
/// # Errors
/// [`AgentError::Invalid`] for a bad configuration, lockstep pacing or a zero photo age;
/// [`AgentError::Io`] when the folder cannot be listed. Link problems end up in the rows.
pub fn fly(
    live: &LiveConfig,
    config: &ReplayConfig,
    fc: &FcLink,
    forwarder: &Forwarder,
    on_row: impl FnMut(&FrameRow),
) -> Result<Vec<FrameRow>, AgentError> {
    config.validate()?;
    if config.pacing == Pacing::Lockstep {
        return Err(AgentError::Invalid(
            "fly watches its folder at the capture rate: give a rate > 0".into(),
        ));
    }
    if live.max_photo_age.is_zero() {
        return Err(AgentError::Invalid("maximum photo age must be > 0".into()));
    }
    let max_age_us = live.max_photo_age.as_micros() as u64;
    let mut watch = FolderWatch::new(&live.folder);
    // Filled by the sender, read by the capture loop.
    let sent: Mutex<HashSet<u64>> = Mutex::default();
    let mut seq = 0u64;
    let capture = |rows: &mut dyn FnMut(FrameRow)| {
        let mut newest: Option<Pending<Candidate>> = None;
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
            let refused = if sent.lock().contains(&hash) {
                Err("not sent: this photo was already sent in this run".to_owned())
            } else {
                taken_us
                    .ok_or_else(|| "not sent: no EXIF capture time (DateTimeOriginal)".to_owned())
            }
            .and_then(|taken_us| {
                freshness(taken_us, UnixMicros::now().0, max_age_us).map(|()| taken_us)
            });
            let taken_us = match refused {
                Ok(taken_us) => taken_us,
                Err(why) => {
                    let (name, truth) = (&capture.meta.filename, capture.meta.truth);
                    rows(FrameRow::not_sent(this, name, truth, why));
                    continue;
                }
            };
            let new = Pending {
                seq: this,
                filename: capture.meta.filename.clone(),
                truth: capture.meta.truth,
                item: Candidate {
                    capture,
                    taken_us,
                    hash,
                },
            };
            // The newest photo is captured at this slot; the other one becomes a row.
            let (kept, older) = match newest.take() {
                Some(old) if old.item.taken_us > new.item.taken_us => (old, Some(new)),
                old => (new, old),
            };
            newest = Some(kept);
            if let Some(older) = older {
                rows(older.not_sent("skipped: a newer photo came first".into()));
            }
        }
        Ok(newest.map_or(Next::NotYet, Next::Photo))
    };
    let send = |link: &mut EdgeLink, c: Pending<Candidate>| {
        send(link, config, fc, forwarder, c, max_age_us, &sent)
    };
    let steps = Steps {
        capture,
        // Built when sent, with the attitude of that moment.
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

/// Sends a waiting photo (if still fresh) with the autopilot's attitude; its fix, if any, to
/// the autopilot.
fn send(
    link: &mut EdgeLink,
    config: &ReplayConfig,
    fc: &FcLink,
    forwarder: &Forwarder,
    p: Pending<Candidate>,
    max_age_us: u64,
    sent: &Mutex<HashSet<u64>>,
) -> FrameRow {
    let Candidate {
        capture: mut live,
        taken_us,
        hash,
    } = p.item;
    if let Err(why) = freshness(taken_us, UnixMicros::now().0, max_age_us) {
        return FrameRow::not_sent(p.seq, &p.filename, p.truth, why);
    }
    apply_camera(fc.telemetry().camera(), &mut live.meta);
    match build_frame(&live, &config.drone_id, p.seq, taken_us, config.max_bytes) {
        Ok(mut frame) => {
            sent.lock().insert(hash);
            let row = FrameRow {
                captured_at_us: Some(taken_us),
                ..FrameRow::from_exchange(p.seq, &p.filename, p.truth, &link.send(&mut frame))
            };
            forward_fix(forwarder, &row);
            row
        }
        Err(why) => FrameRow::not_sent(p.seq, &p.filename, p.truth, format!("not sent: {why}")),
    }
}

/// Overwrites what the autopilot knows of the camera; the rest stays as the photo said.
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
