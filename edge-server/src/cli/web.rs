//! `web`: the operator's live map, GeoJSON and metrics over HTTP, following the site over
//! Zenoh until Ctrl-C.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use clap::Args;
use parking_lot::Mutex;
use wildfix_edge::operator::{basemap::Basemap, http, Follower, View};
use wildfix_edge::ServiceError;
use wildfix_engine::map::Map;

use super::signal::ready_until_stopped;
use super::swarm::JoinArgs;
use super::tools::MapArgs;

/// Wait between two attempts to join a site whose router is not up yet.
const JOIN_RETRY: Duration = Duration::from_secs(1);

/// `web`.
#[derive(Args)]
pub struct WebArgs {
    #[command(flatten)]
    join: JoinArgs,
    /// HTTP address of the page, `/api/fleet.geojson` and `/metrics`.
    #[arg(long, default_value = "127.0.0.1:8080")]
    listen: SocketAddr,
    /// The map whose imagery is the page's basemap (its sources, as `build-map` takes them).
    #[command(flatten)]
    map: MapArgs,
}

impl WebArgs {
    /// Paints the basemap, serves the page (READY to systemd from then on), joins the site
    /// in the background (retrying until its router answers), serves until Ctrl-C or SIGTERM.
    pub fn run(self) -> Result<(), ServiceError> {
        let map = Map::open(&self.map.spec()?)?;
        let view = View::new(Basemap::new(&map)?);
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .map_err(|e| ServiceError::Config(format!("cannot start the HTTP runtime: {e}")))?;
        let listener = runtime
            .block_on(tokio::net::TcpListener::bind(self.listen))
            .map_err(|e| ServiceError::Config(format!("cannot listen on {}: {e}", self.listen)))?;
        let options = self.join.options(Vec::new())?;
        // The page is up before the site is: it says what it has seen so far (nothing).
        let app = http::router(view.clone());
        runtime.spawn(async move {
            if let Err(e) = axum::serve(listener, app).await {
                tracing::error!("HTTP server stopped: {e}");
            }
        });
        // Joined in the background: the page (and READY) do not wait for the site's router.
        let follower = Arc::new(Mutex::new(None));
        let joined = follower.clone();
        std::thread::Builder::new()
            .name("join-site".into())
            .spawn(move || {
                let mut attempts = 0u32;
                let session = loop {
                    match options.open() {
                        Ok(session) => break session,
                        Err(e) => {
                            if attempts % 30 == 0 {
                                tracing::warn!(
                                    "cannot join the site yet ({e}); retrying every second"
                                );
                            }
                            attempts += 1;
                            std::thread::sleep(JOIN_RETRY);
                        }
                    }
                };
                match Follower::start(session, view) {
                    Ok(f) => {
                        tracing::info!("following the site");
                        *joined.lock() = Some(f);
                    }
                    Err(e) => tracing::error!("cannot follow the site: {e}"),
                }
            })
            .map_err(|e| ServiceError::Config(format!("cannot start a thread: {e}")))?;
        println!("operator view on http://{}/ ; Ctrl-C to stop", self.listen);
        ready_until_stopped()?;
        // Pages following the feed hold their connections open: they are cut, not awaited.
        runtime.shutdown_timeout(Duration::from_secs(1));
        drop(follower.lock().take());
        Ok(())
    }
}
