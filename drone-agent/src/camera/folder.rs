//! A folder the camera writes its photos into, watched for new ones: each photo's capture
//! time from its EXIF, its attitude and altitude from its XMP when a DJI camera wrote them
//! (the autopilot's at that time override them when flying with one).

use std::collections::hash_map::DefaultHasher;
use std::collections::{HashMap, HashSet};
use std::hash::{Hash, Hasher};
use std::path::{Path, PathBuf};
use std::time::SystemTime;

use wildfix_dataset::exif::exif_capture_time_us;
use wildfix_geo::UnixMicros;

use super::{Camera, Grab, Passed, Shot};
use crate::source::{file_name, jpegs, Capture};
use crate::AgentError;

/// A folder camera: at each grab, the newest new photo; the other new ones are passed over.
#[derive(Debug)]
pub struct FolderCamera {
    watch: FolderWatch,
    /// The photos handed over in this run, by content: a copy is not sent again.
    taken: HashSet<u64>,
}

impl FolderCamera {
    /// Watches `dir`; the photos already in it count as new at first (and are too old to be
    /// sent, unless just taken).
    pub fn new(dir: &Path) -> Self {
        Self {
            watch: FolderWatch::new(dir),
            taken: HashSet::new(),
        }
    }
}

impl Camera for FolderCamera {
    fn grab(&mut self) -> Result<Grab, AgentError> {
        let mut grab = Grab::default();
        let mut new = Vec::new();
        for path in self.watch.changed()? {
            let Some((filename, bytes)) = self.watch.read(&path) else {
                continue;
            };
            let hash = {
                let mut h = DefaultHasher::new();
                bytes.hash(&mut h);
                h.finish()
            };
            let taken = exif_capture_time_us(&bytes);
            let capture = Capture::dji(filename, bytes);
            match taken {
                Some(_) if self.taken.contains(&hash) => grab.passed.push(passed(
                    &capture,
                    "not sent: the same photo was already taken in this run",
                )),
                Some(taken) => new.push((
                    Shot {
                        capture,
                        taken: UnixMicros(taken),
                    },
                    hash,
                )),
                None => grab.passed.push(passed(
                    &capture,
                    "not sent: no EXIF capture time (DateTimeOriginal)",
                )),
            }
        }
        // The newest photo is taken at this slot; the others are passed over.
        new.sort_by_key(|(shot, _)| shot.taken);
        if let Some((newest, hash)) = new.pop() {
            self.taken.insert(hash);
            grab.newest = Some(newest);
        }
        grab.passed.extend(
            new.iter()
                .map(|(shot, _)| passed(&shot.capture, "skipped: a newer photo came first")),
        );
        Ok(grab)
    }
}

fn passed(capture: &Capture, why: &str) -> Passed {
    Passed {
        filename: capture.meta.filename.clone(),
        truth: capture.meta.truth,
        why: why.to_owned(),
    }
}

/// A camera folder watched for new photos: [`FolderWatch::changed`] lists the JPEGs that
/// appeared, or changed, since they were last read with [`FolderWatch::read`]. Photos are
/// read one at a time, so a card full of old photos never sits in memory at once.
#[derive(Debug)]
struct FolderWatch {
    dir: PathBuf,
    /// Size and modification time of every file already read: a file still being written
    /// comes back once complete.
    seen: HashMap<PathBuf, (u64, Option<SystemTime>)>,
}

impl FolderWatch {
    /// Watches `dir`; the photos already in it count as new at first.
    fn new(dir: &Path) -> Self {
        Self {
            dir: dir.to_path_buf(),
            seen: HashMap::new(),
        }
    }

    /// The new or changed photos, in file name order.
    ///
    /// # Errors
    /// [`AgentError::Io`] when the folder cannot be listed.
    fn changed(&self) -> Result<Vec<PathBuf>, AgentError> {
        Ok(jpegs(&self.dir)?
            .into_iter()
            .filter(|path| stamp(path).is_some_and(|stamp| self.seen.get(path) != Some(&stamp)))
            .collect())
    }

    /// A photo's file name and bytes, marking it read; `None` (and retried next time) when
    /// it cannot be read now.
    fn read(&mut self, path: &Path) -> Option<(String, Vec<u8>)> {
        let stamp = stamp(path)?;
        match std::fs::read(path) {
            Ok(bytes) => {
                self.seen.insert(path.to_path_buf(), stamp);
                Some((file_name(path), bytes))
            }
            Err(e) => {
                tracing::warn!("{}: {e}", path.display());
                None
            }
        }
    }
}

/// A file's size and modification time.
fn stamp(path: &Path) -> Option<(u64, Option<SystemTime>)> {
    let meta = std::fs::metadata(path).ok()?;
    Some((meta.len(), meta.modified().ok()))
}
