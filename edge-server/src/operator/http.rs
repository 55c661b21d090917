//! The operator's HTTP server (axum): the live map page and its assets (embedded at build
//! time, Leaflet included: no CDN), basemap tiles, the event feed, GeoJSON and metrics.
//!
//! | route | what |
//! | --- | --- |
//! | `GET /` | the live map page (`web/index.html`, `app.js`, `style.css`) |
//! | `GET /vendor/leaflet/*` | Leaflet 1.9.4 and its licence (`scripts/vendor-leaflet.sh`) |
//! | `GET /tiles/{z}/{x}/{y}.png` | the map's imagery as XYZ tiles |
//! | `GET /api/map` | the imagery's bounds |
//! | `GET /api/events` | server-sent events: `state` first, then `fix`, `nofix`, `panel` (1 s) |
//! | `GET /api/fleet.geojson` | the fleet as an RFC 7946 FeatureCollection |
//! | `GET /metrics` | Prometheus (OpenMetrics text) |

use std::convert::Infallible;
use std::sync::Arc;
use std::time::Duration;

use axum::extract::{Path, State};
use axum::http::{header, StatusCode};
use axum::response::sse::{Event as SseEvent, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use serde_json::json;
use tokio::sync::broadcast::error::RecvError;
use tokio::sync::Semaphore;
use tokio_stream::wrappers::ReceiverStream;
use tokio_stream::StreamExt;

use super::picture::Event;
use super::View;

/// Pages following the feed at once; more get 503 (each holds a connection and a buffer).
pub const MAX_PAGES: usize = 64;
/// How often the side panel's figures (ages, worker load) are pushed.
const PANEL_PERIOD: Duration = Duration::from_secs(1);
/// Events queued for one page's connection; beyond, its forwarder falls behind the broadcast.
const PAGE_BUFFER: usize = 64;
/// Tiles rendered at once; more requests get 503 (the page's tile layer retries on scroll).
const TILE_RENDERS: usize = 4;

struct App {
    view: Arc<View>,
    pages: Arc<Semaphore>,
    /// Snapshots and GeoJSON being built (each walks every track under the picture's lock).
    heavy: Semaphore,
    /// Tiles being rendered (each a few ms of CPU off the async threads).
    tiles: Arc<Semaphore>,
}

/// The routes over `view`.
pub fn router(view: Arc<View>) -> Router {
    let app = Arc::new(App {
        view,
        pages: Arc::new(Semaphore::new(MAX_PAGES)),
        heavy: Semaphore::new(2),
        tiles: Arc::new(Semaphore::new(TILE_RENDERS)),
    });
    Router::new()
        .route("/", get(|| asset("text/html; charset=utf-8", INDEX)))
        .route("/app.js", get(|| asset(JS, APP_JS)))
        .route("/style.css", get(|| asset(CSS, STYLE)))
        .route("/vendor/leaflet/leaflet.js", get(|| asset(JS, LEAFLET_JS)))
        .route(
            "/vendor/leaflet/leaflet.css",
            get(|| asset(CSS, LEAFLET_CSS)),
        )
        .route(
            "/vendor/leaflet/LICENSE",
            get(|| asset("text/plain; charset=utf-8", LEAFLET_LICENSE)),
        )
        .route("/tiles/{z}/{x}/{y}", get(tile))
        .route("/api/map", get(map_info))
        .route("/api/events", get(events))
        .route("/api/fleet.geojson", get(geojson))
        .route("/metrics", get(metrics))
        .with_state(app)
}

const JS: &str = "text/javascript; charset=utf-8";
const CSS: &str = "text/css; charset=utf-8";
const INDEX: &str = include_str!("../../web/index.html");
const APP_JS: &str = include_str!("../../web/app.js");
const STYLE: &str = include_str!("../../web/style.css");
const LEAFLET_JS: &str = include_str!("../../web/vendor/leaflet/leaflet.js");
const LEAFLET_CSS: &str = include_str!("../../web/vendor/leaflet/leaflet.css");
const LEAFLET_LICENSE: &str = include_str!("../../web/vendor/leaflet/LICENSE");

async fn asset(content_type: &'static str, body: &'static str) -> Response {
    ([(header::CONTENT_TYPE, content_type)], body).into_response()
}

/// `/tiles/{z}/{x}/{y}.png`, rendered off the async threads.
async fn tile(State(app): State<Arc<App>>, Path((z, x, y)): Path<(u8, u32, String)>) -> Response {
    let Some(y) = y.strip_suffix(".png").and_then(|y| y.parse::<u32>().ok()) else {
        return StatusCode::NOT_FOUND.into_response();
    };
    let Ok(permit) = app.tiles.clone().try_acquire_owned() else {
        return busy("busy, retry");
    };
    let view = app.view.clone();
    let render = move || {
        let _rendering = permit;
        view.basemap().tile(z, x, y)
    };
    match tokio::task::spawn_blocking(render).await {
        Ok(Some(png)) => (
            [
                (header::CONTENT_TYPE, "image/png"),
                // The imagery does not change while the server runs.
                (header::CACHE_CONTROL, "public, max-age=3600"),
            ],
            png,
        )
            .into_response(),
        Ok(None) => StatusCode::NOT_FOUND.into_response(),
        Err(e) => {
            tracing::error!("tile {z}/{x}/{y} failed: {e}");
            StatusCode::INTERNAL_SERVER_ERROR.into_response()
        }
    }
}

/// The imagery's bounds, `[[south, west], [north, east]]` as Leaflet takes them, and the
/// deepest zoom with imagery of its own (Leaflet enlarges it beyond).
async fn map_info(State(app): State<Arc<App>>) -> Json<serde_json::Value> {
    let basemap = app.view.basemap();
    let (nw, se) = basemap.bounds();
    Json(json!({
        "bounds": [[se.lat_deg(), nw.lon_deg()], [nw.lat_deg(), se.lon_deg()]],
        "max_zoom": super::basemap::MAX_ZOOM,
        "native_zoom": basemap.native_zoom(),
    }))
}

/// The event feed of one page: the snapshot, then every change and the panel each second.
/// One task per page forwards them; a page that reads too slowly makes it fall behind the
/// broadcast, and it starts over from a fresh snapshot (whose event number tells the page
/// which of the events after it are already in).
async fn events(State(app): State<Arc<App>>) -> Response {
    let Ok(permit) = app.pages.clone().try_acquire_owned() else {
        return busy("too many pages following");
    };
    let Ok(_building) = app.heavy.try_acquire() else {
        return busy("busy, retry");
    };
    let (snapshot, mut changes) = app.view.subscribe();
    let (tx, rx) = tokio::sync::mpsc::channel::<Event>(PAGE_BUFFER);
    let view = app.view.clone();
    tokio::spawn(async move {
        let _page = permit;
        let mut panel = tokio::time::interval(PANEL_PERIOD);
        panel.tick().await;
        let mut next = snapshot;
        // Ends when the page goes (its receiver dropped) or the view does.
        while tx.send(next).await.is_ok() {
            next = tokio::select! {
                change = changes.recv() => match change {
                    Ok(event) => event,
                    Err(RecvError::Lagged(_)) => {
                        let (snapshot, fresh) = view.subscribe();
                        changes = fresh;
                        snapshot
                    }
                    Err(RecvError::Closed) => return,
                },
                _ = panel.tick() => view.panel(),
            };
        }
    });
    let stream = ReceiverStream::new(rx).map(|event| Ok::<_, Infallible>(sse(&event)));
    Sse::new(stream)
        .keep_alive(KeepAlive::default())
        .into_response()
}

/// 503 with a reason: the client may retry.
fn busy(why: &'static str) -> Response {
    (StatusCode::SERVICE_UNAVAILABLE, why).into_response()
}

/// One SSE message named by the event's `type`.
fn sse(event: &Event) -> SseEvent {
    let name = event["type"].as_str().unwrap_or("message");
    SseEvent::default().event(name).data(event.to_string())
}

async fn geojson(State(app): State<Arc<App>>) -> Response {
    let Ok(_building) = app.heavy.try_acquire() else {
        return busy("busy, retry");
    };
    (
        [(header::CONTENT_TYPE, "application/geo+json")],
        app.view.geojson().to_string(),
    )
        .into_response()
}

async fn metrics(State(app): State<Arc<App>>) -> Response {
    (
        [(
            header::CONTENT_TYPE,
            "application/openmetrics-text; version=1.0.0; charset=utf-8",
        )],
        app.view.metrics(),
    )
        .into_response()
}
