//! Zenoh session settings shared by the drone agent and the edge server, so both ends build
//! their `zenoh::Config` the same way from a handful of options.

use serde::{Deserialize, Serialize};
use zenoh::{Session, Wait};

use crate::AgentError;

/// Zenoh role of a session.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Talks directly to the peers it connects to or that connect to it; retries its
    /// `connect` endpoints in the background, so it opens even when the other side is down.
    #[default]
    Peer,
    /// Attaches to one router or peer; its session fails to open while that is unreachable.
    Client,
    /// Routes for clients and other routers.
    Router,
}

impl Mode {
    fn as_str(self) -> &'static str {
        match self {
            Self::Peer => "peer",
            Self::Client => "client",
            Self::Router => "router",
        }
    }
}

/// The options of a session; everything else keeps Zenoh's defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ZenohOptions {
    /// Role of the session.
    pub mode: Mode,
    /// Endpoints to listen on, e.g. `tcp/0.0.0.0:7447`.
    pub listen: Vec<String>,
    /// Endpoints to connect to, e.g. `tcp/10.0.0.2:7447`.
    pub connect: Vec<String>,
    /// Multicast scouting (peer discovery on the LAN). Off by default: field networks and
    /// tests connect to explicit endpoints, and stray peers on a LAN would join the session.
    pub multicast_scouting: bool,
    /// Link lease in milliseconds: how long a silent link lives before it is declared dead.
    pub lease_ms: Option<u64>,
    /// Longest wait between two attempts to reconnect a lost `connect` endpoint, milliseconds.
    pub reconnect_max_ms: Option<u64>,
}

impl Default for ZenohOptions {
    fn default() -> Self {
        Self {
            mode: Mode::Peer,
            listen: Vec::new(),
            connect: Vec::new(),
            multicast_scouting: false,
            lease_ms: None,
            reconnect_max_ms: Some(1000),
        }
    }
}

impl ZenohOptions {
    /// The Zenoh configuration these options describe.
    ///
    /// # Errors
    /// [`AgentError::Zenoh`] when Zenoh refuses a value (e.g. a malformed endpoint).
    pub fn to_config(&self) -> Result<zenoh::Config, AgentError> {
        let mut config = zenoh::Config::default();
        let mut set = |key: &str, value: String| {
            config
                .insert_json5(key, &value)
                .map_err(|source| AgentError::Zenoh {
                    what: "invalid session option",
                    source,
                })
        };
        set("mode", quoted(self.mode.as_str()))?;
        set(
            "scouting/multicast/enabled",
            self.multicast_scouting.to_string(),
        )?;
        set("listen/endpoints", list(&self.listen))?;
        set("connect/endpoints", list(&self.connect))?;
        if let Some(lease) = self.lease_ms {
            set("transport/link/tx/lease", lease.to_string())?;
        }
        if let Some(max) = self.reconnect_max_ms {
            // Start retrying quickly: a drone that lost its edge wants it back within a frame or two.
            let init = max.min(250);
            set(
                "connect/retry",
                format!("{{period_init_ms:{init},period_max_ms:{max},period_increase_factor:2}}"),
            )?;
        }
        Ok(config)
    }

    /// Opens a session with these options.
    ///
    /// # Errors
    /// [`AgentError::Zenoh`] when the configuration is refused or the session cannot open
    /// (a listen endpoint already in use; in client mode, nothing to connect to).
    pub fn open(&self) -> Result<Session, AgentError> {
        let config = self.to_config()?;
        zenoh::open(config)
            .wait()
            .map_err(|source| AgentError::Zenoh {
                what: "cannot open session",
                source,
            })
    }
}

/// A TCP endpoint on 127.0.0.1 with a port that was free a moment ago, for loopback demos
/// and tests (the OS picks the port; another process could take it before it is used).
///
/// # Errors
/// [`AgentError::Io`] when no loopback port can be bound.
pub fn free_loopback_endpoint() -> Result<String, AgentError> {
    let listener = std::net::TcpListener::bind(("127.0.0.1", 0))
        .and_then(|l| l.local_addr())
        .map_err(|source| AgentError::Io {
            path: "127.0.0.1:0".into(),
            source,
        })?;
    Ok(format!("tcp/127.0.0.1:{}", listener.port()))
}

fn quoted(s: &str) -> String {
    format!("{s:?}")
}

fn list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|s| quoted(s)).collect();
    format!("[{}]", quoted.join(","))
}

/// Logs to stderr for both ends' binaries: `RUST_LOG` when set, else warnings only, with
/// Zenoh's own reconnect chatter limited to errors.
pub fn init_logging() {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| "warn,zenoh=error".into()),
        )
        .with_writer(std::io::stderr)
        .init();
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builds_config_and_rejects_bad_endpoints() {
        let good = ZenohOptions {
            listen: vec!["tcp/127.0.0.1:0".into()],
            ..ZenohOptions::default()
        };
        good.to_config().unwrap();
        let bad = ZenohOptions {
            connect: vec!["not an endpoint".into()],
            ..ZenohOptions::default()
        };
        assert!(bad.to_config().is_err());
    }
}
