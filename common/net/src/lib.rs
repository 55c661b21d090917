//! # wildfix network settings
//!
//! Zenoh session settings shared by the drone agent, the edge server and the tests, so every
//! end builds its `zenoh::Config` the same way from a handful of options ([`ZenohOptions`],
//! with mutual TLS from [`TlsFiles`]), and the binaries' common logging ([`init_logging`],
//! text or JSON as [`LogFormat`] says).

#![warn(missing_docs)]

use std::fmt;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use serde::{Deserialize, Serialize};
use wildfix_protocol::MAX_FRAME_BYTES;
use zenoh::{Session, Wait};

/// A session that cannot be configured or opened.
#[derive(Debug, thiserror::Error)]
pub enum NetError {
    /// Zenoh refused a setting or could not open the session.
    #[error("zenoh: {what}: {source}")]
    Zenoh {
        /// What was being done.
        what: &'static str,
        /// Zenoh's error.
        #[source]
        source: zenoh::Error,
    },
    /// A TLS file that cannot be read, or a clear-text endpoint next to certificates.
    #[error("invalid option: {0}")]
    Invalid(String),
    /// No loopback port could be bound.
    #[error("127.0.0.1:0: {0}")]
    Loopback(#[source] std::io::Error),
}

/// Largest message any session of the project reassembles from fragments
/// (`transport/link/rx/max_message_size`; Zenoh's default is 1 GiB): the largest wire message,
/// a frame of [`MAX_FRAME_BYTES`], plus room for Zenoh's own headers (key, encoding, source
/// info). Fragments of a larger message are dropped as they arrive, so a hostile 100 MB query
/// costs the router and the worker at most this much per link and priority, instead of being
/// reassembled before the edge's size check. The sender gets no reply (its query times out);
/// the agent never sends one, as `encode` refuses a frame over [`MAX_FRAME_BYTES`].
pub const MAX_MESSAGE_BYTES: usize = MAX_FRAME_BYTES + 64 * 1024;

/// Zenoh role of a session.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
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

/// `ALL`, `as_str`, `Display` and `FromStr` for an option spelt as one of a few names on the
/// command lines and in the session files; a wrong name is refused with the ones it may be.
macro_rules! named_options {
    ($kind:ident, $what:literal, $($variant:ident => $name:literal),+ $(,)?) => {
        impl $kind {
            /// Every value, in the order the command lines list them.
            pub const ALL: &'static [Self] = &[$(Self::$variant),+];

            /// The value's name.
            pub fn as_str(self) -> &'static str {
                match self {
                    $(Self::$variant => $name),+
                }
            }
        }

        impl fmt::Display for $kind {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(self.as_str())
            }
        }

        impl FromStr for $kind {
            type Err = String;

            fn from_str(s: &str) -> Result<Self, Self::Err> {
                Self::ALL
                    .iter()
                    .copied()
                    .find(|v| v.as_str() == s)
                    .ok_or_else(|| format!(concat!("unknown ", $what, " {:?}: {}"), s, one_of(Self::ALL)))
            }
        }
    };
}

/// `a, b or c`: the names a value may take.
fn one_of<T: Copy + fmt::Display>(all: &[T]) -> String {
    let names: Vec<String> = all.iter().map(T::to_string).collect();
    match names.split_last() {
        Some((last, [])) => last.clone(),
        Some((last, rest)) => format!("{} or {last}", rest.join(", ")),
        None => String::new(),
    }
}

named_options!(Mode, "Zenoh mode", Peer => "peer", Client => "client", Router => "router");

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
    /// Certificates for `tls/` endpoints (mutual TLS); `None`: plain links. With it, every
    /// endpoint must be `tls/`, so a typo cannot silently fall back to clear text.
    pub tls: Option<TlsFiles>,
}

/// The PEM files of one mutual-TLS identity: the site CA that signs both ends, and this
/// end's certificate (its common name is the access-control subject) and private key.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TlsFiles {
    /// CA certificate the other end's certificate must chain to.
    pub root_ca: PathBuf,
    /// This end's certificate.
    pub cert: PathBuf,
    /// This end's private key.
    pub key: PathBuf,
}

impl TlsFiles {
    /// The files `deploy/make-test-pki.sh DIR <id>` writes for `id`: `DIR/ca.crt`,
    /// `DIR/<id>.crt`, `DIR/<id>.key`.
    pub fn in_pki_dir(dir: &Path, id: &str) -> Self {
        Self {
            root_ca: dir.join("ca.crt"),
            cert: dir.join(format!("{id}.crt")),
            key: dir.join(format!("{id}.key")),
        }
    }

    /// Checks that each file can be opened, so a wrong path is reported as such rather than
    /// as a failed handshake.
    ///
    /// # Errors
    /// [`NetError::Invalid`] naming the file, what it is for and why it cannot be read.
    pub fn check_readable(&self) -> Result<(), NetError> {
        for (what, path) in [
            ("CA certificate", &self.root_ca),
            ("certificate", &self.cert),
            ("private key", &self.key),
        ] {
            std::fs::File::open(path)
                .map_err(|e| NetError::Invalid(format!("TLS {what} {}: {e}", path.display())))?;
        }
        Ok(())
    }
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
            tls: None,
        }
    }
}

impl ZenohOptions {
    /// The Zenoh configuration these options describe.
    ///
    /// # Errors
    /// [`NetError::Zenoh`] when Zenoh refuses a value (e.g. a malformed endpoint);
    /// [`NetError::Invalid`] when a TLS file cannot be read or, with `tls`, an endpoint is
    /// not `tls/`.
    pub fn to_config(&self) -> Result<zenoh::Config, NetError> {
        let mut config = zenoh::Config::default();
        let mut set = |key: &str, value: String| {
            config
                .insert_json5(key, &value)
                .map_err(|source| NetError::Zenoh {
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
        set(
            "transport/link/rx/max_message_size",
            MAX_MESSAGE_BYTES.to_string(),
        )?;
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
        if let Some(tls) = &self.tls {
            if let Some(plain) = self
                .listen
                .iter()
                .chain(&self.connect)
                .find(|e| !e.starts_with("tls/"))
            {
                return Err(NetError::Invalid(format!(
                    "endpoint {plain} is not tls/ although TLS certificates are set"
                )));
            }
            tls.check_readable()?;
            let path = |p: &Path| quoted(&p.to_string_lossy());
            // One identity for both directions. A session that accepts TLS links needs a
            // certificate with serverAuth: in a site only the router listens, and client
            // certificates are clientAuth only (deploy/make-test-pki.sh), so peers refuse
            // a client certificate presented by a listener.
            set("transport/link/tls/root_ca_certificate", path(&tls.root_ca))?;
            set("transport/link/tls/connect_certificate", path(&tls.cert))?;
            set("transport/link/tls/connect_private_key", path(&tls.key))?;
            set("transport/link/tls/listen_certificate", path(&tls.cert))?;
            set("transport/link/tls/listen_private_key", path(&tls.key))?;
            set("transport/link/tls/enable_mtls", "true".into())?;
        }
        Ok(config)
    }

    /// Opens a session with these options.
    ///
    /// # Errors
    /// [`NetError::Zenoh`] when the configuration is refused or the session cannot open
    /// (a listen endpoint already in use; in client mode, nothing to connect to);
    /// [`NetError::Invalid`] as in [`Self::to_config`].
    pub fn open(&self) -> Result<Session, NetError> {
        let config = self.to_config()?;
        zenoh::open(config)
            .wait()
            .map_err(|source| NetError::Zenoh {
                what: "cannot open session",
                source,
            })
    }
}

/// A TCP endpoint on 127.0.0.1 with a port that was free a moment ago, for loopback demos
/// and tests (the OS picks the port; another process could take it before it is used).
///
/// # Errors
/// [`NetError::Loopback`] when no loopback port can be bound.
pub fn free_loopback_endpoint() -> Result<String, NetError> {
    let listener = std::net::TcpListener::bind(("127.0.0.1", 0))
        .and_then(|l| l.local_addr())
        .map_err(NetError::Loopback)?;
    Ok(format!("tcp/127.0.0.1:{}", listener.port()))
}

/// [`free_loopback_endpoint`] as a `tls/` endpoint, for secured loopback tests.
///
/// # Errors
/// [`NetError::Loopback`] when no loopback port can be bound.
pub fn free_loopback_tls_endpoint() -> Result<String, NetError> {
    free_loopback_endpoint().map(|e| e.replacen("tcp/", "tls/", 1))
}

fn quoted(s: &str) -> String {
    format!("{s:?}")
}

fn list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|s| quoted(s)).collect();
    format!("[{}]", quoted.join(","))
}

/// How the binaries write their logs to stderr.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LogFormat {
    /// One human-readable line per event; colours only when stderr is a terminal.
    #[default]
    Text,
    /// One JSON object per line (tracing-subscriber's JSON), for journald, Loki and the like.
    Json,
}

named_options!(LogFormat, "log format", Text => "text", Json => "json");

/// Logs to stderr for every binary in `format`: `RUST_LOG` when set, else warnings only, with
/// Zenoh's own reconnect chatter limited to errors. No colour codes unless stderr is a
/// terminal, so files and journals get plain text.
pub fn init_logging(format: LogFormat) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| "warn,zenoh=error".into());
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    match format {
        LogFormat::Text => builder.with_ansi(std::io::stderr().is_terminal()).init(),
        LogFormat::Json => builder.json().init(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn modes_round_trip_their_names() {
        for &mode in Mode::ALL {
            assert_eq!(mode.to_string().parse::<Mode>(), Ok(mode));
        }
        assert!("server"
            .parse::<Mode>()
            .unwrap_err()
            .contains("peer, client or router"));
    }

    #[test]
    fn builds_config_and_rejects_bad_endpoints() {
        let good = ZenohOptions {
            listen: vec!["tcp/127.0.0.1:0".into()],
            ..ZenohOptions::default()
        };
        let config = good.to_config().unwrap();
        // Every session bounds reassembly, with room for the largest frame.
        let max: usize = config
            .get_json("transport/link/rx/max_message_size")
            .unwrap()
            .parse()
            .unwrap();
        assert_eq!(max, MAX_MESSAGE_BYTES);
        assert!(max > MAX_FRAME_BYTES);
        let bad = ZenohOptions {
            connect: vec!["not an endpoint".into()],
            ..ZenohOptions::default()
        };
        assert!(bad.to_config().is_err());
    }

    #[test]
    fn maps_tls_files_to_mutual_tls() {
        let dir = std::env::temp_dir().join(format!("wildfix-net-tls-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let tls = TlsFiles::in_pki_dir(&dir, "d1");
        for f in [&tls.root_ca, &tls.cert, &tls.key] {
            std::fs::write(f, "pem").unwrap();
        }
        let options = ZenohOptions {
            mode: Mode::Client,
            connect: vec!["tls/localhost:7447".into()],
            tls: Some(tls.clone()),
            ..ZenohOptions::default()
        };
        let config = options.to_config().unwrap();
        let get = |key: &str| config.get_json(key).unwrap();
        let json = |p: &Path| format!("{:?}", p.to_string_lossy());
        assert_eq!(
            get("transport/link/tls/root_ca_certificate"),
            json(&tls.root_ca)
        );
        assert_eq!(
            get("transport/link/tls/connect_certificate"),
            json(&tls.cert)
        );
        assert_eq!(
            get("transport/link/tls/connect_private_key"),
            json(&tls.key)
        );
        assert_eq!(
            get("transport/link/tls/listen_certificate"),
            json(&tls.cert)
        );
        assert_eq!(get("transport/link/tls/listen_private_key"), json(&tls.key));
        assert_eq!(get("transport/link/tls/enable_mtls"), "true");

        // A clear-text endpoint next to certificates is refused, not silently unencrypted.
        let mixed = ZenohOptions {
            listen: vec!["tcp/127.0.0.1:0".into()],
            ..options.clone()
        };
        let err = mixed.to_config().unwrap_err().to_string();
        assert!(err.contains("tcp/127.0.0.1:0 is not tls/"), "{err}");

        // A missing file is named, with what it was for.
        std::fs::remove_file(&tls.key).unwrap();
        let err = options.to_config().unwrap_err().to_string();
        assert!(
            err.contains("TLS private key") && err.contains(&tls.key.display().to_string()),
            "{err}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
