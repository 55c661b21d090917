//! The edge's frame queue, fair by engine time: a short queue per drone, and the next frame
//! served is the one of the drone that used the least engine time recently (an exponentially
//! decayed sum of the engine time of its frames, reported by the engine threads). A drone
//! that floods raises its own usage and waits behind the others; a drone that sends now and
//! then finds its usage decayed and goes first. Items classed as relocalizations (frames
//! without a prior: a search of the map's retrieval shortlist) run on at most all engine
//! threads but one, so an item classed as tracked finds a thread free of them (the class is
//! the caller's guess, made when the item is pushed). A relocalization first in its drone's
//! line and held back past its expiry goes to the next idle consumer (one waiting wakes for
//! it), to be answered rather than run.

use std::collections::{HashMap, VecDeque};
use std::time::{Duration, Instant};

use parking_lot::{Condvar, Mutex};

use wildfix_protocol::DroneId;

/// Usage below this many seconds is forgotten with the drone (nothing queued or running).
const FORGOTTEN_USAGE_S: f64 = 1e-4;

/// What became of a pushed item.
#[derive(Debug, PartialEq)]
pub enum Admitted<T> {
    /// Queued, nothing displaced.
    Queued,
    /// Queued; this item made way for it: the same drone's oldest when the drone is at its
    /// bound, else (at the total bound) the oldest of the drone with the most queued and the
    /// most recent usage.
    Displaced(T),
}

/// When an item stops being worth running (it is then only answered).
pub trait Expiring {
    /// Its expiry, if it has one.
    fn expires(&self) -> Option<Instant>;
}

/// What an item will cost the engine, as far as the scheduler knows.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Class {
    /// A frame with a prior (tracked drone, or its own): a short search.
    Tracked,
    /// A frame without one: it searches the retrieval shortlist, many times the cost.
    Relocalization,
}

/// Engine time used recently, decaying by half every `half_life`.
#[derive(Debug, Clone, Copy)]
struct Usage {
    seconds: f64,
    at: Instant,
}

impl Usage {
    fn at(self, now: Instant, half_life: Duration) -> f64 {
        let age = now.saturating_duration_since(self.at).as_secs_f64();
        self.seconds * 0.5f64.powf(age / half_life.as_secs_f64())
    }
}

struct Drone<T> {
    /// Queued items with their arrival number (ties in usage go to the oldest).
    items: VecDeque<(u64, Class, T)>,
    usage: Usage,
    /// Items handed to an engine thread and not reported finished yet.
    running: usize,
}

struct State<T> {
    drones: HashMap<DroneId, Drone<T>>,
    arrivals: u64,
    len: usize,
    /// Relocalizations handed out and not reported finished.
    relocalizing: usize,
    closed: bool,
}

/// A bounded multi-producer, multi-consumer queue fair across drones by engine time.
pub struct FairQueue<T> {
    state: Mutex<State<T>>,
    ready: Condvar,
    per_drone_bound: usize,
    total_bound: usize,
    half_life: Duration,
    /// Relocalizations running at once at most.
    max_relocalizing: usize,
}

impl<T: Expiring> FairQueue<T> {
    /// A queue holding at most `per_drone_bound` items of one drone and `total_bound` in all
    /// (both at least 1), judging drones by their engine time of the last few `half_life`s,
    /// for `consumers` engine threads: relocalizations are handed to `consumers - 1` of them
    /// at once at most (1 with a single thread, which then cannot keep one free).
    pub fn new(
        per_drone_bound: usize,
        total_bound: usize,
        half_life: Duration,
        consumers: usize,
    ) -> Self {
        Self {
            state: Mutex::new(State {
                drones: HashMap::new(),
                arrivals: 0,
                len: 0,
                relocalizing: 0,
                closed: false,
            }),
            ready: Condvar::new(),
            per_drone_bound: per_drone_bound.max(1),
            total_bound: total_bound.max(1),
            half_life: half_life.max(Duration::from_millis(1)),
            max_relocalizing: consumers.saturating_sub(1).max(1),
        }
    }

    /// Adds `item` of `drone`. At its own bound the drone's oldest item makes way; at the
    /// total bound the newcomer is not refused: the drone with the most queued (then the most
    /// recent usage) gives up its oldest.
    pub fn push(&self, drone: &DroneId, item: T, class: Class) -> Admitted<T> {
        let now = Instant::now();
        let mut state = self.state.lock();
        let half_life = self.half_life;
        if !state.drones.contains_key(drone) {
            // Drones with nothing queued or running and no usage left are forgotten.
            state.drones.retain(|_, d| {
                !d.items.is_empty()
                    || d.running > 0
                    || d.usage.at(now, half_life) > FORGOTTEN_USAGE_S
            });
        }
        let own = state.drones.get(drone).map_or(0, |d| d.items.len());
        let victim = if own >= self.per_drone_bound {
            Some(drone.clone())
        } else if state.len >= self.total_bound {
            state
                .drones
                .iter()
                .filter(|(_, d)| !d.items.is_empty())
                .max_by(|(_, a), (_, b)| {
                    (a.items.len(), a.usage.at(now, half_life))
                        .partial_cmp(&(b.items.len(), b.usage.at(now, half_life)))
                        .unwrap_or(std::cmp::Ordering::Equal)
                })
                .map(|(id, _)| id.clone())
        } else {
            None
        };
        let displaced = victim
            .and_then(|v| state.drones.get_mut(&v))
            .and_then(|d| d.items.pop_front())
            .map(|(_, _, item)| item);
        state.arrivals += 1;
        let arrival = state.arrivals;
        state
            .drones
            .entry(drone.clone())
            .or_insert_with(|| Drone {
                items: VecDeque::new(),
                usage: Usage {
                    seconds: 0.0,
                    at: now,
                },
                running: 0,
            })
            .items
            .push_back((arrival, class, item));
        // Displacing or not, a consumer may be waiting for just such an item (one held back
        // from relocalizations while theirs are all busy).
        self.ready.notify_one();
        match displaced {
            Some(old) => Admitted::Displaced(old),
            None => {
                state.len += 1;
                Admitted::Queued
            }
        }
    }

    /// The next item, waiting for one; `None` once the queue is closed and empty. It is the
    /// oldest item of the drone with the least recent usage, preferring drones with nothing
    /// running (a drone's frames are localized one at a time, so a second engine thread would
    /// only wait for the first), skipping relocalizations while as many run as may. Report
    /// its engine time with [`FairQueue::finished`].
    pub fn pop(&self) -> Option<T> {
        let mut state = self.state.lock();
        loop {
            if let Some(item) = self.take_next(&mut state) {
                return Some(item);
            }
            if state.closed {
                return None;
            }
            // A held-back relocalization may expire before a slot frees.
            match Self::next_expiry(&state) {
                Some(at) => {
                    self.ready.wait_until(&mut state, at);
                }
                None => self.ready.wait(&mut state),
            }
        }
    }

    /// The earliest expiry of a relocalization first in its drone's line.
    fn next_expiry(state: &State<T>) -> Option<Instant> {
        state
            .drones
            .values()
            .filter_map(|d| d.items.front())
            .filter(|(_, class, _)| *class == Class::Relocalization)
            .filter_map(|(_, _, item)| item.expires())
            .min()
    }

    fn take_next(&self, state: &mut State<T>) -> Option<T> {
        let now = Instant::now();
        let key = |d: &Drone<T>| {
            (
                d.running > 0,
                d.usage.at(now, self.half_life),
                d.items.front().map_or(u64::MAX, |(arrival, _, _)| *arrival),
            )
        };
        // Once closed, whatever is left is handed out: the consumers are about to stop. An
        // expired item is handed out too: it is answered, not run.
        let relocalize = state.closed || state.relocalizing < self.max_relocalizing;
        let drone = state
            .drones
            .values_mut()
            .filter(|d| {
                d.items.front().is_some_and(|(_, class, item)| {
                    relocalize
                        || *class == Class::Tracked
                        || item.expires().is_some_and(|at| at <= now)
                })
            })
            .min_by(|a, b| {
                key(a)
                    .partial_cmp(&key(b))
                    .unwrap_or(std::cmp::Ordering::Equal)
            })?;
        let (_, class, item) = drone.items.pop_front()?;
        drone.running += 1;
        state.len -= 1;
        if class == Class::Relocalization {
            state.relocalizing += 1;
        }
        Some(item)
    }

    /// An engine thread is done with an item of `drone` and `class` it popped, after
    /// `engine_time`.
    pub fn finished(&self, drone: &DroneId, class: Class, engine_time: Duration) {
        let now = Instant::now();
        let mut state = self.state.lock();
        if class == Class::Relocalization {
            state.relocalizing = state.relocalizing.saturating_sub(1);
            // A consumer may be waiting with only relocalizations queued.
            self.ready.notify_one();
        }
        if let Some(d) = state.drones.get_mut(drone) {
            d.running = d.running.saturating_sub(1);
            d.usage = Usage {
                seconds: d.usage.at(now, self.half_life) + engine_time.as_secs_f64(),
                at: now,
            };
        }
    }

    /// Items waiting now.
    pub fn len(&self) -> usize {
        self.state.lock().len
    }

    /// Wakes every waiting consumer; they get what is left (relocalizations no longer held
    /// back), then `None`.
    pub fn close(&self) {
        self.state.lock().closed = true;
        self.ready.notify_all();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn id(s: &str) -> DroneId {
        DroneId::new(s).unwrap()
    }

    impl Expiring for i32 {
        fn expires(&self) -> Option<Instant> {
            None
        }
    }

    impl Expiring for (&'static str, i32) {
        fn expires(&self) -> Option<Instant> {
            None
        }
    }

    /// An item expiring at a given time.
    #[derive(Debug, PartialEq)]
    struct Until(&'static str, Instant);

    impl Expiring for Until {
        fn expires(&self) -> Option<Instant> {
            Some(self.1)
        }
    }

    const LONG: Duration = Duration::from_secs(3600);
    const T: Class = Class::Tracked;
    const R: Class = Class::Relocalization;

    /// Pops `n` items, reporting each as taking `cost` of engine time.
    fn serve(q: &FairQueue<(&'static str, i32)>, n: usize, cost: Duration) -> Vec<&'static str> {
        (0..n)
            .map(|_| {
                let (drone, _) = q.pop().unwrap();
                q.finished(&id(drone), T, cost);
                drone
            })
            .collect()
    }

    #[test]
    fn a_low_use_drone_is_served_before_a_heavy_one() {
        let q = FairQueue::new(8, 64, LONG, 2);
        for i in 0..4 {
            q.push(&id("heavy"), ("heavy", i), T);
        }
        // The heavy drone has used the engine for a while...
        assert_eq!(
            serve(&q, 3, Duration::from_millis(500)),
            ["heavy", "heavy", "heavy"]
        );
        // ...so a newcomer and a light drone go before its last queued frame, whatever the
        // arrival order.
        q.push(&id("light"), ("light", 0), T);
        q.push(&id("new"), ("new", 0), T);
        q.push(&id("light"), ("light", 1), T);
        assert_eq!(
            serve(&q, 4, Duration::from_millis(100)),
            ["light", "new", "light", "heavy"]
        );
        assert_eq!(q.len(), 0);
    }

    #[test]
    fn drones_with_a_frame_running_wait_for_the_others() {
        let q = FairQueue::new(8, 64, LONG, 2);
        q.push(&id("a"), ("a", 0), T);
        q.push(&id("a"), ("a", 1), T);
        q.push(&id("b"), ("b", 0), T);
        // a's first frame is running: the second engine thread takes b's, not a's second.
        assert_eq!(q.pop(), Some(("a", 0)));
        assert_eq!(q.pop(), Some(("b", 0)));
        // Nothing else waiting: a's second frame is handed out anyway.
        assert_eq!(q.pop(), Some(("a", 1)));
    }

    #[test]
    fn relocalizations_leave_one_thread_to_tracked_drones() {
        // Three engine threads: two relocalizations at once at most.
        let q = FairQueue::new(1, 64, LONG, 3);
        for d in ["lost1", "lost2", "lost3"] {
            q.push(&id(d), (d, 0), R);
        }
        assert_eq!(q.pop(), Some(("lost1", 0)));
        assert_eq!(q.pop(), Some(("lost2", 0)));
        // The third thread waits for a tracked frame rather than take the third search...
        q.push(&id("tracked"), ("tracked", 0), T);
        assert_eq!(q.pop(), Some(("tracked", 0)));
        q.finished(&id("tracked"), T, Duration::from_millis(50));
        // ...and gets the search once a relocalization is done.
        let q = std::sync::Arc::new(q);
        let third = {
            let q = q.clone();
            std::thread::spawn(move || q.pop())
        };
        std::thread::sleep(Duration::from_millis(20));
        q.finished(&id("lost1"), R, Duration::from_millis(500));
        assert_eq!(third.join().unwrap(), Some(("lost3", 0)));
        // One engine thread cannot keep one free: it takes the search.
        let single = FairQueue::new(1, 64, LONG, 1);
        single.push(&id("lost"), 1, R);
        assert_eq!(single.pop(), Some(1));
    }

    #[test]
    fn a_tracked_frame_displacing_a_held_back_search_wakes_a_waiting_consumer() {
        // Two engine threads: one runs a relocalization, one waits with only another queued.
        let q = std::sync::Arc::new(FairQueue::new(1, 64, LONG, 2));
        q.push(&id("lost"), ("lost", 0), R);
        assert_eq!(q.pop(), Some(("lost", 0)));
        q.push(&id("found"), ("found", 0), R);
        let (tx, rx) = std::sync::mpsc::channel();
        {
            let q = q.clone();
            std::thread::spawn(move || tx.send(q.pop()));
        }
        std::thread::sleep(Duration::from_millis(20));
        // The drone found its track: its newer frame has a prior and pushes the older out.
        assert_eq!(
            q.push(&id("found"), ("found", 1), T),
            Admitted::Displaced(("found", 0))
        );
        assert_eq!(
            rx.recv_timeout(Duration::from_secs(10)),
            Ok(Some(("found", 1)))
        );
        q.close();
    }

    #[test]
    fn a_held_back_relocalization_is_handed_out_once_it_expires() {
        // Two engine threads: one runs a relocalization that never ends here.
        let q = std::sync::Arc::new(FairQueue::new(1, 64, LONG, 2));
        let far = Instant::now() + LONG;
        q.push(&id("lost"), Until("lost", far), R);
        assert_eq!(q.pop(), Some(Until("lost", far)));
        // What the other thread gets, waiting at most 10 s.
        let pop = || {
            let (tx, rx) = std::sync::mpsc::channel();
            let q = q.clone();
            std::thread::spawn(move || tx.send(q.pop()));
            rx.recv_timeout(Duration::from_secs(10))
        };
        // One already past its expiry is handed out at once, to be answered.
        let past = Instant::now();
        q.push(&id("late"), Until("late", past), R);
        assert_eq!(pop(), Ok(Some(Until("late", past))));
        q.finished(&id("late"), R, Duration::ZERO);
        // One expiring soon: a consumer gets it then, with no slot freed.
        let soon = Instant::now() + Duration::from_millis(300);
        q.push(&id("soon"), Until("soon", soon), R);
        assert_eq!(pop(), Ok(Some(Until("soon", soon))));
        assert!(Instant::now() >= soon);
        q.finished(&id("soon"), R, Duration::ZERO);
        // A consumer already waiting when it is pushed wakes for its expiry.
        let (tx, rx) = std::sync::mpsc::channel();
        {
            let q = q.clone();
            std::thread::spawn(move || tx.send(q.pop()));
        }
        std::thread::sleep(Duration::from_millis(50));
        let later = Instant::now() + Duration::from_millis(100);
        q.push(&id("later"), Until("later", later), R);
        assert_eq!(
            rx.recv_timeout(Duration::from_secs(10)),
            Ok(Some(Until("later", later)))
        );
        assert!(Instant::now() >= later);
        q.close();
    }

    #[test]
    fn a_drone_at_its_bound_displaces_its_own_oldest() {
        let q = FairQueue::new(2, 64, LONG, 2);
        q.push(&id("a"), 1, T);
        q.push(&id("a"), 2, T);
        assert_eq!(q.push(&id("a"), 3, T), Admitted::Displaced(1));
        assert_eq!(q.len(), 2);
        q.close();
        assert_eq!(q.pop(), Some(2));
        assert_eq!(q.pop(), Some(3));
        assert_eq!(q.pop(), None);
    }

    #[test]
    fn a_newcomer_at_the_total_bound_displaces_the_largest_consumer() {
        let q = FairQueue::new(2, 4, LONG, 2);
        q.push(&id("big"), ("big", 0), T);
        assert_eq!(q.pop(), Some(("big", 0)));
        q.finished(&id("big"), T, Duration::from_secs(2));
        q.push(&id("big"), ("big", 1), T);
        q.push(&id("big"), ("big", 2), T);
        q.push(&id("small"), ("small", 0), T);
        q.push(&id("small"), ("small", 1), T);
        // Both have two queued; the one that used the engine more gives way.
        assert_eq!(
            q.push(&id("c"), ("c", 0), T),
            Admitted::Displaced(("big", 1))
        );
        assert_eq!(q.len(), 4);
        // Now the most queued gives way, whatever its usage.
        assert_eq!(
            q.push(&id("d"), ("d", 0), T),
            Admitted::Displaced(("small", 0))
        );
        q.close();
        let order: Vec<_> = std::iter::from_fn(|| q.pop()).map(|(d, _)| d).collect();
        assert_eq!(order, ["small", "c", "d", "big"]);
    }

    #[test]
    fn old_usage_decays() {
        let half_life = Duration::from_millis(40);
        let q = FairQueue::new(8, 64, half_life, 2);
        q.push(&id("early"), ("early", 0), T);
        q.pop();
        q.finished(&id("early"), T, Duration::from_millis(400));
        // Ten half-lives later its 400 ms count for less than 1 ms.
        std::thread::sleep(half_life * 10);
        q.push(&id("recent"), ("recent", 0), T);
        q.pop();
        q.finished(&id("recent"), T, Duration::from_millis(50));
        q.push(&id("recent"), ("recent", 1), T);
        q.push(&id("early"), ("early", 1), T);
        assert_eq!(q.pop(), Some(("early", 1)));
    }

    #[test]
    fn pop_waits_for_a_producer() {
        let q = std::sync::Arc::new(FairQueue::new(1, 4, LONG, 2));
        let consumer = {
            let q = q.clone();
            std::thread::spawn(move || q.pop())
        };
        std::thread::sleep(Duration::from_millis(20));
        q.push(&id("a"), 7, T);
        assert_eq!(consumer.join().unwrap(), Some(7));
    }
}
