//! The long-running subcommands' life (`serve`, `coordinate`, `router`, `web`): telling systemd when
//! they are up, and waiting for the operator's stop.

use sd_notify::NotifyState;
use wildfix_edge::ServiceError;

/// Tells systemd that the service is up (`READY=1`: the map is loaded, the sessions are open;
/// nothing is sent outside a `Type=notify` unit, which sets `NOTIFY_SOCKET`), then blocks until
/// Ctrl-C or SIGTERM (systemd's and podman's stop), or until they cannot be waited for, which
/// is reported, and says `STOPPING=1`.
pub fn ready_until_stopped() -> Result<(), ServiceError> {
    let waited = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| ServiceError::Config(format!("cannot wait for Ctrl-C: {e}")))?
        .block_on(async {
            // The SIGTERM handler is in place before systemd hears that it may stop us.
            let mut term =
                tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
            notify(NotifyState::Ready);
            tokio::select! {
                r = tokio::signal::ctrl_c() => r,
                _ = term.recv() => Ok(()),
            }
        });
    if let Err(e) = waited {
        eprintln!("cannot wait for Ctrl-C ({e}); stopping");
    }
    notify(NotifyState::Stopping);
    Ok(())
}

/// One state to systemd; a failure to say it is logged, never fatal.
fn notify(state: NotifyState<'_>) {
    if let Err(e) = sd_notify::notify(false, &[state]) {
        tracing::warn!("cannot notify systemd: {e}");
    }
}
