//! The edge's frame queue: a short queue per drone, served round-robin. A drone that floods
//! gets one turn in N and its own oldest frames pushed out; everyone else keeps their latency.

use std::collections::{HashMap, VecDeque};
use std::sync::{Condvar, Mutex, MutexGuard, PoisonError};

use wildfix_protocol::DroneId;

/// What became of a pushed item.
#[derive(Debug, PartialEq)]
pub enum Admitted<T> {
    /// Queued, nothing displaced.
    Queued,
    /// Queued; this older item of the same drone made way for it.
    Displaced(T),
    /// Refused: every drone's slots together are at the total bound.
    Full(T),
}

struct State<T> {
    per_drone: HashMap<DroneId, VecDeque<T>>,
    /// Drones with queued items, in the order they will be served.
    turns: VecDeque<DroneId>,
    len: usize,
    closed: bool,
}

/// A bounded multi-producer, multi-consumer queue fair across drones.
pub struct FairQueue<T> {
    state: Mutex<State<T>>,
    ready: Condvar,
    per_drone_bound: usize,
    total_bound: usize,
}

impl<T> FairQueue<T> {
    /// A queue holding at most `per_drone_bound` items of one drone and `total_bound` in all
    /// (both at least 1).
    pub fn new(per_drone_bound: usize, total_bound: usize) -> Self {
        Self {
            state: Mutex::new(State {
                per_drone: HashMap::new(),
                turns: VecDeque::new(),
                len: 0,
                closed: false,
            }),
            ready: Condvar::new(),
            per_drone_bound: per_drone_bound.max(1),
            total_bound: total_bound.max(1),
        }
    }

    fn lock(&self) -> MutexGuard<'_, State<T>> {
        self.state.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Adds `item` of `drone`: its own oldest item makes way when the drone is at its bound;
    /// otherwise it is refused when the queue is at the total bound.
    pub fn push(&self, drone: &DroneId, item: T) -> Admitted<T> {
        let mut state = self.lock();
        let own = state.per_drone.get(drone).map_or(0, VecDeque::len);
        if own >= self.per_drone_bound {
            let queue = state.per_drone.entry(drone.clone()).or_default();
            let old = queue.pop_front();
            queue.push_back(item);
            return old.map_or(Admitted::Queued, Admitted::Displaced);
        }
        if state.len >= self.total_bound {
            return Admitted::Full(item);
        }
        if own == 0 {
            state.turns.push_back(drone.clone());
        }
        state
            .per_drone
            .entry(drone.clone())
            .or_default()
            .push_back(item);
        state.len += 1;
        self.ready.notify_one();
        Admitted::Queued
    }

    /// The next item in round-robin order across drones, waiting for one; `None` once the
    /// queue is closed and empty.
    pub fn pop(&self) -> Option<T> {
        let mut state = self.lock();
        loop {
            if let Some(item) = Self::take_turn(&mut state) {
                return Some(item);
            }
            if state.closed {
                return None;
            }
            state = self
                .ready
                .wait(state)
                .unwrap_or_else(PoisonError::into_inner);
        }
    }

    fn take_turn(state: &mut State<T>) -> Option<T> {
        let drone = state.turns.pop_front()?;
        let queue = state.per_drone.get_mut(&drone)?;
        let item = queue.pop_front();
        if queue.is_empty() {
            state.per_drone.remove(&drone);
        } else {
            state.turns.push_back(drone);
        }
        state.len -= usize::from(item.is_some());
        item
    }

    /// Items waiting now.
    pub fn len(&self) -> usize {
        self.lock().len
    }

    /// Wakes every waiting consumer; they get what is left, then `None`.
    pub fn close(&self) {
        self.lock().closed = true;
        self.ready.notify_all();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn id(s: &str) -> DroneId {
        DroneId::new(s).unwrap()
    }

    #[test]
    fn serves_drones_in_turn_whatever_their_rate() {
        let q = FairQueue::new(8, 64);
        for i in 0..6 {
            assert_eq!(q.push(&id("flood"), ("flood", i)), Admitted::Queued);
        }
        q.push(&id("a"), ("a", 0));
        q.push(&id("b"), ("b", 0));
        q.close();
        let order: Vec<_> = std::iter::from_fn(|| q.pop()).collect();
        // The flooder queued first, yet a and b are served within the first three.
        assert_eq!(&order[..3], &[("flood", 0), ("a", 0), ("b", 0)]);
        assert_eq!(order.len(), 8);
        assert_eq!(q.len(), 0);
    }

    #[test]
    fn a_drone_at_its_bound_displaces_its_own_oldest() {
        let q = FairQueue::new(2, 64);
        q.push(&id("a"), 1);
        q.push(&id("a"), 2);
        assert_eq!(q.push(&id("a"), 3), Admitted::Displaced(1));
        assert_eq!(q.len(), 2);
        q.close();
        assert_eq!(q.pop(), Some(2));
        assert_eq!(q.pop(), Some(3));
        assert_eq!(q.pop(), None);
    }

    #[test]
    fn total_bound_refuses_new_drones_not_queued_ones() {
        let q = FairQueue::new(1, 2);
        q.push(&id("a"), 1);
        q.push(&id("b"), 2);
        assert_eq!(q.push(&id("c"), 3), Admitted::Full(3));
        // A queued drone still replaces its own frame at the total bound.
        assert_eq!(q.push(&id("a"), 4), Admitted::Displaced(1));
    }

    #[test]
    fn pop_waits_for_a_producer() {
        let q = std::sync::Arc::new(FairQueue::new(1, 4));
        let consumer = {
            let q = q.clone();
            std::thread::spawn(move || q.pop())
        };
        std::thread::sleep(std::time::Duration::from_millis(20));
        q.push(&id("a"), 7);
        assert_eq!(consumer.join().unwrap(), Some(7));
    }
}
