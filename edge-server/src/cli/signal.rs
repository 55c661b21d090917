//! Waiting for the operator's stop: how the long-running subcommands (`serve`, `coordinate`,
//! `router`) know when to shut down.

use wildfix_edge::ServiceError;

/// Blocks until Ctrl-C or SIGTERM (systemd's and podman's stop), or until they cannot be
/// waited for, which is reported.
pub fn wait_for_ctrl_c() -> Result<(), ServiceError> {
    let waited = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(|e| ServiceError::Config(format!("cannot wait for Ctrl-C: {e}")))?
        .block_on(async {
            let mut term =
                tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())?;
            tokio::select! {
                r = tokio::signal::ctrl_c() => r,
                _ = term.recv() => Ok(()),
            }
        });
    if let Err(e) = waited {
        eprintln!("cannot wait for Ctrl-C ({e}); stopping");
    }
    Ok(())
}
