//! Ending a run cleanly: SIGINT (Ctrl-C) or SIGTERM (systemd's and podman's stop) set a
//! [`Stop`] that the capture loops check, so no new frame is taken after it, the frames in
//! flight are answered (or time out) and every row is written. A second signal exits at once.

use std::sync::Arc;
use std::time::{Duration, Instant};

use parking_lot::{Condvar, Mutex};

use crate::AgentError;

/// Exit status after a second signal: 128 + SIGINT, the shell's convention for Ctrl-C.
pub const FORCED_EXIT: i32 = 130;

/// A stop request shared by the threads of a run; never set unless asked to.
#[derive(Debug, Clone, Default)]
pub struct Stop(Arc<(Mutex<bool>, Condvar)>);

impl PartialEq for Stop {
    fn eq(&self, other: &Self) -> bool {
        Arc::ptr_eq(&self.0, &other.0)
    }
}

impl Stop {
    /// A stop set by the first SIGINT or SIGTERM from now on (the handlers are installed
    /// before this returns); a second one ends the process with [`FORCED_EXIT`].
    ///
    /// # Errors
    /// [`AgentError::Invalid`] when the handlers cannot be installed.
    pub fn on_signals() -> Result<Self, AgentError> {
        use tokio::signal::unix::{signal, SignalKind};
        let failed = |e: std::io::Error| AgentError::Invalid(format!("signal handlers: {e}"));
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(failed)?;
        let (mut interrupt, mut terminate) = {
            let _entered = runtime.enter();
            (
                signal(SignalKind::interrupt()).map_err(failed)?,
                signal(SignalKind::terminate()).map_err(failed)?,
            )
        };
        let stop = Self::default();
        let set = stop.clone();
        std::thread::spawn(move || {
            runtime.block_on(async {
                for n in 0.. {
                    tokio::select! {
                        _ = interrupt.recv() => {}
                        _ = terminate.recv() => {}
                    }
                    if n > 0 {
                        eprintln!("second signal: exiting now");
                        std::process::exit(FORCED_EXIT);
                    }
                    eprintln!("signal: no new frames; finishing the frames in flight");
                    set.stop();
                }
            });
        });
        Ok(stop)
    }

    /// Asks the run to stop.
    pub fn stop(&self) {
        let (stopped, changed) = &*self.0;
        *stopped.lock() = true;
        changed.notify_all();
    }

    /// Whether a stop was asked for.
    pub fn is_stopped(&self) -> bool {
        *self.0 .0.lock()
    }

    /// Sleeps until `deadline` or a stop, whichever comes first; whether it was a stop.
    pub fn sleep_until(&self, deadline: Instant) -> bool {
        let (stopped, changed) = &*self.0;
        let mut stopped = stopped.lock();
        while !*stopped && !changed.wait_until(&mut stopped, deadline).timed_out() {}
        *stopped
    }

    /// [`Self::sleep_until`] for a duration.
    pub fn sleep(&self, duration: Duration) -> bool {
        self.sleep_until(Instant::now() + duration)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stop_wakes_sleepers_and_stays_set() {
        let stop = Stop::default();
        assert!(!stop.sleep(Duration::from_millis(1)));
        let other = stop.clone();
        let sleeper = std::thread::spawn(move || other.sleep(Duration::from_secs(60)));
        std::thread::sleep(Duration::from_millis(20));
        stop.stop();
        assert!(
            sleeper.join().unwrap(),
            "woken by the stop, not the timeout"
        );
        assert!(stop.is_stopped() && stop.sleep(Duration::from_secs(60)));
        assert_ne!(stop, Stop::default());
    }
}
