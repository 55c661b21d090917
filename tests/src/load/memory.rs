//! Resident memory of the site's processes over a run, sampled from `/proc`, so a long run
//! (the soak) shows whether the router, the workers and the coordinator stay flat.

use std::collections::BTreeMap;

use serde_json::{json, Value};

/// Samples taken before this age of a process are its start-up (map load, first searches),
/// not its steady state.
const WARM_UP_S: f64 = 10.0;

/// One process's life: a respawned role (a restarted router) is a new instance.
struct Instance {
    pid: u32,
    /// (seconds since the run started, KiB resident).
    samples: Vec<(f64, u64)>,
}

/// RSS series per role name (`router`, `w0`, `coordinator`, ...).
#[derive(Default)]
pub(super) struct MemoryLog {
    roles: BTreeMap<String, Vec<Instance>>,
}

impl MemoryLog {
    /// Records the RSS of each `(role, pid)` at `t_s`; a pid that has exited is skipped.
    pub(super) fn sample<'a>(&mut self, t_s: f64, procs: impl IntoIterator<Item = (&'a str, u32)>) {
        for (role, pid) in procs {
            let Some(kib) = rss_kib(pid) else { continue };
            let instances = self.roles.entry(role.to_owned()).or_default();
            match instances.last_mut() {
                Some(last) if last.pid == pid => last.samples.push((t_s, kib)),
                _ => instances.push(Instance {
                    pid,
                    samples: vec![(t_s, kib)],
                }),
            }
        }
    }

    /// Per role: instances seen, and for the longest-lived one its RSS after warm-up, at
    /// the end, at the peak, and the growth in between (total and per minute).
    pub(super) fn to_json(&self) -> Value {
        let mb = |kib: u64| (kib as f64 / 1024.0 * 10.0).round() / 10.0;
        let roles = self.roles.iter().filter_map(|(role, instances)| {
            let longest = instances.iter().max_by_key(|i| i.samples.len())?;
            let &(born, _) = longest.samples.first()?;
            let &(t_end, end) = longest.samples.last()?;
            let &(t_start, start) = longest
                .samples
                .iter()
                .find(|(t, _)| t - born >= WARM_UP_S)
                .unwrap_or(&longest.samples[0]);
            let peak = longest.samples.iter().map(|&(_, k)| k).max().unwrap_or(end);
            let growth = mb(end) - mb(start);
            // The middle of the steady part: growth that only happens in its first half is
            // settling, growth in both halves is a leak.
            let &(_, middle) = longest
                .samples
                .iter()
                .find(|(t, _)| *t >= (t_start + t_end) / 2.0)
                .unwrap_or(&(t_end, end));
            let minutes = (t_end - t_start) / 60.0;
            Some((
                role.clone(),
                json!({
                    "instances": instances.len(),
                    "samples": longest.samples.len(),
                    "start_mb": mb(start),
                    "end_mb": mb(end),
                    "peak_mb": mb(peak),
                    "growth_mb": (growth * 10.0).round() / 10.0,
                    "growth_first_half_mb": ((mb(middle) - mb(start)) * 10.0).round() / 10.0,
                    "growth_second_half_mb": ((mb(end) - mb(middle)) * 10.0).round() / 10.0,
                    "growth_mb_per_min": (minutes > 0.0)
                        .then(|| (growth / minutes * 100.0).round() / 100.0),
                }),
            ))
        });
        Value::Object(roles.collect())
    }
}

/// `VmRSS` of a process in KiB; `None` once it has exited.
fn rss_kib(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_its_own_rss_and_reports_growth_after_warm_up() {
        let me = std::process::id();
        assert!(rss_kib(me).is_some_and(|k| k > 0));
        let mut log = MemoryLog::default();
        log.sample(0.0, [("router", me)]);
        // Synthetic series: 100 MiB at warm-up end, 110 MiB a minute later.
        log.roles.get_mut("router").unwrap()[0].samples = vec![
            (0.0, 50 * 1024),
            (10.0, 100 * 1024),
            (40.0, 120 * 1024),
            (70.0, 110 * 1024),
        ];
        let r = log.to_json();
        assert_eq!(r["router"]["start_mb"], 100.0);
        assert_eq!(r["router"]["peak_mb"], 120.0);
        assert_eq!(r["router"]["growth_mb"], 10.0);
        assert_eq!(r["router"]["growth_first_half_mb"], 20.0);
        assert_eq!(r["router"]["growth_second_half_mb"], -10.0);
        assert_eq!(r["router"]["growth_mb_per_min"], 10.0);
        // A respawned role (another pid) is a new instance; the longest one is reported.
        log.sample(80.0, [("router", 1)]);
        assert_eq!(log.to_json()["router"]["instances"], 2);
        assert_eq!(log.to_json()["router"]["start_mb"], 100.0);
    }
}
