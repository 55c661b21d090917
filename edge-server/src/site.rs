//! A secured edge site: one Zenoh router that every drone, worker, coordinator and operator
//! reaches as a client over mutual TLS, and whose access control gives each of them only its
//! own keys (see `docs/SECURITY.md` for the threat model and the table of rules).
//!
//! [`SiteConfig::to_json5`] writes the router's configuration in the format `zenohd -c` reads
//! (`edge-server site-config`); [`run_router`] runs the same configuration in-process
//! (`edge-server router`, and the tests). Identities are certificate common names: a client's
//! certificate CN is its drone, worker, coordinator or operator name.

use std::collections::HashSet;
use std::path::Path;

use wildfix_net::{Mode, TlsFiles, ZenohOptions, MAX_MESSAGE_BYTES};
use wildfix_protocol::{keys, DroneId, ProtocolError, WorkerId};
use zenoh::{Session, Wait};

use crate::ServiceError;

/// Name of the router's certificate and key in a PKI folder (`router.crt`, `router.key`).
pub const ROUTER_CERT_NAME: &str = "router";
/// The host name clients reach the router by unless told otherwise: a SAN of the router's
/// certificate (`deploy/make-test-pki.sh`'s default `ROUTER_HOSTS`).
pub const DEFAULT_ROUTER_HOST: &str = "wildfix-router";
/// Names no client may have, in any case: the CA's and the router's files in a PKI folder,
/// and this host (a SAN of every router certificate the test PKI makes).
const RESERVED_NAMES: [&str; 3] = ["ca", ROUTER_CERT_NAME, "localhost"];

/// Everyone allowed on the site, by certificate common name.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Roster {
    /// Drones: each may send only its own frames and read only its own fixes and assignments.
    pub drones: Vec<DroneId>,
    /// Edge workers: serve frames, publish fixes and their own status.
    pub workers: Vec<WorkerId>,
    /// Coordinators (normally one): watch the fleet, publish assignments, answer the fleet query.
    pub coordinators: Vec<String>,
    /// Operators' consoles: read fixes and worker status, query the fleet report.
    pub operators: Vec<String>,
}

/// One entry of the roster: its role decides its rules.
#[derive(Debug, Clone, Copy)]
enum Principal<'a> {
    Drone(&'a DroneId),
    Worker(&'a WorkerId),
    Coordinator(&'a str),
    Operator(&'a str),
}

impl<'a> Principal<'a> {
    fn role(self) -> &'static str {
        match self {
            Self::Drone(_) => "drone",
            Self::Worker(_) => "worker",
            Self::Coordinator(_) => "coordinator",
            Self::Operator(_) => "operator",
        }
    }

    /// Its certificate common name.
    fn name(self) -> &'a str {
        match self {
            Self::Drone(d) => d.as_str(),
            Self::Worker(w) => w.as_str(),
            Self::Coordinator(n) | Self::Operator(n) => n,
        }
    }
}

impl Roster {
    /// Every principal, in roster order.
    fn principals(&self) -> impl Iterator<Item = Principal<'_>> {
        let drones = self.drones.iter().map(Principal::Drone);
        let workers = self.workers.iter().map(Principal::Worker);
        let coordinators = self.coordinators.iter().map(|c| Principal::Coordinator(c));
        let operators = self.operators.iter().map(|o| Principal::Operator(o));
        drones.chain(workers).chain(coordinators).chain(operators)
    }

    /// Checks that every name follows the id rules (1..=32 of `[A-Za-z0-9_-]`), that no name
    /// is used twice, even in another case (two roles on one certificate name would merge
    /// their rights), and that no name is reserved: a PKI file name (`ca`, `router`),
    /// `localhost`, a name of the router (the first label of each of `router_hosts`) or one
    /// that resolvers read as an IPv4 address (`1234`, `0x7f000001`). A client certificate
    /// named like a host clients connect to could otherwise be mistaken for the router's.
    ///
    /// # Errors
    /// [`ServiceError::Config`] naming the offending entry.
    pub fn validate(&self, router_hosts: &[String]) -> Result<(), ServiceError> {
        let router_labels: Vec<&str> = router_hosts
            .iter()
            .filter(|h| h.parse::<std::net::IpAddr>().is_err())
            .filter_map(|h| h.split('.').next())
            .collect();
        let mut seen = HashSet::new();
        for principal in self.principals() {
            let (role, name) = (principal.role(), principal.name());
            // Drone and worker ids are valid by construction; the same rule for the others.
            if let Err(ProtocolError::InvalidId { reason, .. }) = DroneId::new(name) {
                return Err(ServiceError::Config(format!(
                    "invalid {role} name {name:?}: {reason}"
                )));
            }
            let is = |reserved: &&str| name.eq_ignore_ascii_case(reserved);
            let why = if RESERVED_NAMES.iter().any(is) {
                Some("it names the PKI's own files or this host")
            } else if router_labels.iter().any(is) {
                Some("it is a name of the router (--router-hosts)")
            } else if reads_as_ipv4(name) {
                Some("resolvers read it as an IPv4 address")
            } else {
                None
            };
            if let Some(why) = why {
                return Err(ServiceError::Config(format!(
                    "{role} name {name:?} is reserved: {why}"
                )));
            }
            if !seen.insert(name.to_ascii_lowercase()) {
                return Err(ServiceError::Config(format!(
                    "{name:?} appears twice in the roster (names are compared ignoring case): \
                     one certificate name, one role"
                )));
            }
        }
        Ok(())
    }
}

/// Whether `inet_aton` (which `getaddrinfo` and most resolvers use) takes `name` for an IPv4
/// address: a decimal or `0x` hexadecimal number (octal is decimal digits too).
fn reads_as_ipv4(name: &str) -> bool {
    let hex = name.strip_prefix("0x").or_else(|| name.strip_prefix("0X"));
    match hex {
        Some(digits) => digits.bytes().all(|b| b.is_ascii_hexdigit()),
        None => name.bytes().all(|b| b.is_ascii_digit()),
    }
}

/// Direction of a message as the router sees it.
#[derive(Debug, Clone, Copy)]
enum Flow {
    /// From the client into the router: what the client may do.
    Ingress,
    /// From the router out to the client: what the client may be told.
    Egress,
}

/// One allow rule of one principal.
struct Grant {
    /// Short id, unique per principal.
    id: &'static str,
    /// Why the principal needs it, written as a comment next to the rule.
    why: &'static str,
    flow: Flow,
    messages: &'static [&'static str],
    keys: Vec<String>,
}

fn grant(
    id: &'static str,
    why: &'static str,
    flow: Flow,
    messages: &'static [&'static str],
    keys: Vec<String>,
) -> Grant {
    Grant {
        id,
        why,
        flow,
        messages,
        keys,
    }
}

/// The rules of one principal. A declared publisher (or querier) sends only where it has been
/// told of a subscriber (or queryable), so senders also need the egress `declare_*` of the
/// keys they send on (measured: without it a worker's heartbeats never leave it); those only
/// reveal that someone listens.
#[rustfmt::skip] // A table, one rule per line.
fn grants(principal: Principal<'_>) -> Vec<Grant> {
    use Flow::{Egress, Ingress};
    match principal {
        Principal::Drone(id) => {
            let frames = vec![keys::frame(id), format!("{}/*", keys::frame(id))];
            let own = vec![keys::fix(id), keys::assignment(id)];
            vec![
                grant("frames", "send its own frames, to any worker or its assigned one", Ingress, &["query"], frames.clone()),
                grant("fixes", "receive the fixes answering its frames", Egress, &["reply"], frames),
                grant("workers", "learn the frame queryables, for a declared querier", Egress, &["declare_queryable"], vec![keys::ALL_FRAMES.into(), format!("{}/*", keys::ALL_FRAMES)]),
                grant("subscribe", "subscribe to its own fixes and assignments", Ingress, &["declare_subscriber"], own.clone()),
                grant("receive", "receive its own fixes and assignments", Egress, &["put"], own),
                grant("presence", "hold its presence token", Ingress, &["liveliness_token"], vec![keys::presence(id)]),
                grant("watch-edges", "watch and query which workers are alive", Ingress, &["declare_liveliness_subscriber", "liveliness_query"], vec![keys::ALL_EDGES.into()]),
                grant("edge-tokens", "see the workers' tokens", Egress, &["liveliness_token"], vec![keys::ALL_EDGES.into()]),
            ]
        }
        Principal::Worker(id) => {
            let frames = vec![keys::ALL_FRAMES.to_owned(), keys::frames_to(id)];
            vec![
                grant("queryables", "serve frames of any drone, and those addressed to it", Ingress, &["declare_queryable"], frames.clone()),
                grant("frames", "receive those frames", Egress, &["query"], frames.clone()),
                grant("answers", "answer them with fixes", Ingress, &["reply"], frames),
                grant("publish", "publish fixes and its own status", Ingress, &["put"], vec![keys::ALL_FIXES.into(), keys::edge_status(id)]),
                grant("listeners", "learn who subscribes to fixes and status: its status publisher sends only to them", Egress, &["declare_subscriber"], vec![keys::ALL_FIXES.into(), keys::ALL_EDGE_STATUS.into()]),
                grant("token", "hold its liveliness token", Ingress, &["liveliness_token"], vec![keys::edge(id)]),
                grant("grants", "follow the coordinator's grants, to enforce them", Ingress, &["declare_subscriber"], vec![keys::ALL_ASSIGNMENTS.into()]),
                grant("grants-receive", "receive them", Egress, &["put"], vec![keys::ALL_ASSIGNMENTS.into()]),
            ]
        }
        Principal::Coordinator(_) => {
            let watched = vec![keys::ALL_FIXES.to_owned(), keys::ALL_EDGE_STATUS.to_owned()];
            let alive = vec![keys::ALL_PRESENCE.to_owned(), keys::ALL_EDGES.to_owned()];
            let assignments = vec![keys::ALL_ASSIGNMENTS.to_owned()];
            let fleet = vec![keys::FLEET.to_owned()];
            vec![
                grant("subscribe", "subscribe to every fix and worker status", Ingress, &["declare_subscriber"], watched.clone()),
                grant("receive", "receive them", Egress, &["put"], watched),
                grant("watch-alive", "watch and query drone presence and worker tokens", Ingress, &["declare_liveliness_subscriber", "liveliness_query"], alive.clone()),
                grant("tokens", "see those tokens", Egress, &["liveliness_token"], alive),
                grant("assign", "publish assignments", Ingress, &["put"], assignments.clone()),
                grant("drones", "learn the drones' assignment subscribers, for a declared publisher", Egress, &["declare_subscriber"], assignments),
                grant("fleet", "serve the fleet report", Ingress, &["declare_queryable", "reply"], fleet.clone()),
                grant("fleet-queries", "receive the operators' fleet queries", Egress, &["query"], fleet),
                grant("token", "hold the coordinator token", Ingress, &["liveliness_token"], vec![keys::COORDINATOR.into()]),
            ]
        }
        Principal::Operator(_) => {
            let fleet = vec![keys::FLEET.to_owned()];
            let watched = vec![keys::ALL_FIXES.to_owned(), keys::ALL_EDGE_STATUS.to_owned()];
            vec![
                grant("fleet", "query the fleet report", Ingress, &["query"], fleet.clone()),
                grant("fleet-reply", "receive it", Egress, &["reply", "declare_queryable"], fleet),
                grant("subscribe", "subscribe to every fix and worker status (the web view)", Ingress, &["declare_subscriber"], watched.clone()),
                grant("receive", "receive them", Egress, &["put"], watched),
            ]
        }
    }
}

/// The router of a site: who is on it, where it listens, its certificate.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SiteConfig {
    /// Everyone allowed on the site.
    pub roster: Roster,
    /// `tls/` endpoints to listen on, e.g. `tls/0.0.0.0:7447`.
    pub listen: Vec<String>,
    /// The site CA (clients' certificates must chain to it) and the router's certificate and
    /// key (its names must match what clients connect to).
    pub tls: TlsFiles,
    /// Host names and IPs clients reach the router by (its certificate's SANs); no client
    /// may be named after one.
    pub router_hosts: Vec<String>,
}

impl SiteConfig {
    /// A site whose files are in a PKI folder laid out as `deploy/make-test-pki.sh` writes it
    /// (`ca.crt`, `router.crt`, `router.key`), with the router known as
    /// [`DEFAULT_ROUTER_HOST`].
    pub fn new(roster: Roster, listen: Vec<String>, pki_dir: &Path) -> Self {
        Self {
            roster,
            listen,
            tls: TlsFiles::in_pki_dir(pki_dir, ROUTER_CERT_NAME),
            router_hosts: vec![DEFAULT_ROUTER_HOST.to_owned()],
        }
    }

    /// The router configuration as annotated JSON5, in the format `zenohd -c` reads.
    ///
    /// # Errors
    /// [`ServiceError::Config`] for an invalid roster, no listen endpoint, or one that is not
    /// `tls/` (the site accepts TLS only).
    pub fn to_json5(&self) -> Result<String, ServiceError> {
        self.roster.validate(&self.router_hosts)?;
        if self.listen.is_empty() {
            return Err(ServiceError::Config(
                "the router needs a listen endpoint".into(),
            ));
        }
        if let Some(plain) = self.listen.iter().find(|e| !e.starts_with("tls/")) {
            return Err(ServiceError::Config(format!(
                "listen endpoint {plain} is not tls/: a secured site accepts TLS links only"
            )));
        }
        let path = |p: &Path| json_string(&p.to_string_lossy());
        let mut rules = String::new();
        let mut subjects = String::new();
        let mut policies = String::new();
        for principal in self.roster.principals() {
            let name = principal.name();
            rules += &format!("\n      // {} {name}\n", principal.role());
            let mut ids = Vec::new();
            for g in grants(principal) {
                let id = format!("{name}/{}", g.id);
                let flow = match g.flow {
                    Flow::Ingress => "ingress",
                    Flow::Egress => "egress",
                };
                rules += &format!(
                    "      {{ id: {}, permission: \"allow\", flows: [\"{flow}\"], messages: {}, key_exprs: {} }}, // {}\n",
                    json_string(&id),
                    json_list(g.messages.iter().copied()),
                    json_list(g.keys.iter().map(String::as_str)),
                    g.why,
                );
                ids.push(id);
            }
            let name_json = json_string(name);
            subjects +=
                &format!("      {{ id: {name_json}, cert_common_names: [{name_json}] }},\n");
            policies += &format!(
                "      {{ id: {name_json}, subjects: [{name_json}], rules: {} }},\n",
                json_list(ids.iter().map(String::as_str))
            );
        }
        Ok(format!(
            r#"// Zenoh router of a wildfix edge site, written by `edge-server site-config`.
// Run it with `zenohd -c THIS_FILE` or `edge-server router --config THIS_FILE`.
// Drones, workers, the coordinator and operators connect to it as clients over mutual TLS;
// each certificate's common name is its name below. See docs/SECURITY.md.
{{
  mode: "router",
  listen: {{ endpoints: {listen} }},
  // Nobody joins by discovery: clients connect to the endpoint above.
  scouting: {{ multicast: {{ enabled: false }}, gossip: {{ enabled: false }} }},
  transport: {{
    link: {{
      // TLS links only: a clear-text link cannot be opened to or from this router.
      protocols: ["tls"],
      // Fragments of a message larger than the largest frame are dropped as they arrive,
      // instead of being reassembled (up to 1 GiB by default) before anyone checks its size.
      rx: {{ max_message_size: {max_message} }},
      tls: {{
        // Every client certificate must chain to this CA.
        root_ca_certificate: {ca},
        // Its names (SAN) must be the host names/IPs clients connect to, and its extended
        // key usage serverAuth: clients refuse a clientAuth-only (client's) certificate here.
        listen_certificate: {cert},
        listen_private_key: {key},
        // No client certificate, no link.
        enable_mtls: true,
        // An expired certificate ends its link.
        close_link_on_expiration: true,
      }},
    }},
  }},
  access_control: {{
    enabled: true,
    // Anything not allowed below is dropped, including zenohd's admin space (@/**).
    default_permission: "deny",
    // ingress: client -> router (what the client may do); egress: router -> client (what it
    // may be told). Senders also need the egress declare_* of their keys: a declared publisher
    // (or querier) sends only where it has been told of a subscriber (or queryable).
    rules: [{rules}    ],
    subjects: [
{subjects}    ],
    policies: [
{policies}    ],
  }},
}}
"#,
            listen = json_list(self.listen.iter().map(String::as_str)),
            ca = path(&self.tls.root_ca),
            cert = path(&self.tls.cert),
            key = path(&self.tls.key),
            max_message = MAX_MESSAGE_BYTES,
        ))
    }

    /// The router configuration as a `zenoh::Config`, for [`run_router`].
    ///
    /// # Errors
    /// As [`SiteConfig::to_json5`]; [`ServiceError::Config`] if Zenoh refuses the result.
    pub fn to_zenoh(&self) -> Result<zenoh::Config, ServiceError> {
        zenoh::Config::from_json5(&self.to_json5()?)
            .map_err(|e| ServiceError::Config(format!("generated router config refused: {e}")))
    }
}

/// The session options of a client of the site: client mode, connecting to the router at
/// `router_endpoint`, with `name`'s certificate from `pki_dir`.
pub fn client_options(router_endpoint: &str, pki_dir: &Path, name: &str) -> ZenohOptions {
    ZenohOptions {
        mode: Mode::Client,
        connect: vec![router_endpoint.to_owned()],
        tls: Some(TlsFiles::in_pki_dir(pki_dir, name)),
        ..ZenohOptions::default()
    }
}

/// Reads a router configuration file in `zenohd`'s format.
///
/// # Errors
/// [`ServiceError::Config`] naming the file when it cannot be read or parsed.
pub fn load_router_config(path: &Path) -> Result<zenoh::Config, ServiceError> {
    zenoh::Config::from_file(path)
        .map_err(|e| ServiceError::Config(format!("{}: {e}", path.display())))
}

/// Opens a Zenoh session in router mode with `config` (the same configuration `zenohd` takes;
/// plugins are not loaded). The router runs until the session is closed or dropped.
///
/// # Errors
/// [`ServiceError::Config`] when `config` is not in router mode or a TLS file it names cannot
/// be read; [`ServiceError::Zenoh`] when the router cannot start (e.g. the port is taken).
pub fn run_router(config: zenoh::Config) -> Result<Session, ServiceError> {
    if config.get_json("mode").ok().as_deref() != Some("\"router\"") {
        return Err(ServiceError::Config(
            "the router config must say mode: \"router\"".into(),
        ));
    }
    for key in [
        "root_ca_certificate",
        "listen_certificate",
        "listen_private_key",
    ] {
        let key = format!("transport/link/tls/{key}");
        let path = config
            .get_json(&key)
            .ok()
            .and_then(|json| json5::from_str::<Option<String>>(&json).ok().flatten());
        if let Some(path) = path {
            std::fs::File::open(&path)
                .map_err(|e| ServiceError::Config(format!("{key}: {path}: {e}")))?;
        }
    }
    zenoh::open(config)
        .wait()
        .map_err(|source| ServiceError::Zenoh {
            what: "cannot start the router",
            source,
        })
}

/// `s` as a JSON string literal (also valid JSON5).
fn json_string(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if c.is_control() => out.push_str(&format!("\\u{:04x}", u32::from(c))),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

fn json_list<'a>(items: impl Iterator<Item = &'a str>) -> String {
    let items: Vec<String> = items.map(json_string).collect();
    format!("[{}]", items.join(", "))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn roster() -> Roster {
        Roster {
            drones: vec![DroneId::new("d1").unwrap(), DroneId::new("d2").unwrap()],
            workers: vec![WorkerId::new("w1").unwrap()],
            coordinators: vec!["coord".into()],
            operators: vec!["op".into()],
        }
    }

    fn site() -> SiteConfig {
        SiteConfig::new(
            roster(),
            vec!["tls/0.0.0.0:7447".into()],
            Path::new("/etc/wildfix/pki"),
        )
    }

    #[test]
    fn router_config_parses_with_one_policy_per_principal() {
        let config = site().to_zenoh().unwrap();
        let get = |key: &str| config.get_json(key).unwrap();
        assert_eq!(get("mode"), "\"router\"");
        assert_eq!(get("transport/link/tls/enable_mtls"), "true");
        assert_eq!(
            get("transport/link/tls/root_ca_certificate"),
            "\"/etc/wildfix/pki/ca.crt\""
        );
        assert_eq!(
            get("transport/link/rx/max_message_size"),
            MAX_MESSAGE_BYTES.to_string()
        );
        assert_eq!(get("access_control/enabled"), "true");
        assert_eq!(get("access_control/default_permission"), "\"deny\"");
        let subjects = get("access_control/subjects");
        for name in ["d1", "d2", "w1", "coord", "op"] {
            assert!(
                subjects.contains(&format!("\"cert_common_names\":[\"{name}\"]")),
                "{name}: {subjects}"
            );
        }
    }

    #[test]
    fn drone_rules_name_only_its_own_keys() {
        let d1 = DroneId::new("d1").unwrap();
        let rules = grants(Principal::Drone(&d1));
        for g in &rules {
            for key in &g.keys {
                // Egress declare_* and edge tokens reveal who serves; all else is d1's own.
                let shared =
                    key.starts_with("wildfix/edge/") || g.messages == ["declare_queryable"];
                assert!(
                    shared || key.starts_with("wildfix/uav/d1/"),
                    "{}: {key}",
                    g.id
                );
            }
        }
        // A drone never gets ingress put/reply/queryable: it cannot publish fixes or answer frames.
        assert!(rules.iter().all(|g| !matches!(g.flow, Flow::Ingress)
            || !g
                .messages
                .iter()
                .any(|m| ["put", "delete", "reply", "declare_queryable"].contains(m))));
    }

    #[test]
    fn committed_example_is_what_site_config_writes() {
        // deploy/zenohd-site.json5 = edge-server site-config --drones d1,d2 --workers w1,w2
        //   --coordinator coord --operators op --pki /etc/wildfix/pki --out ...
        let example = SiteConfig::new(
            Roster {
                drones: vec![DroneId::new("d1").unwrap(), DroneId::new("d2").unwrap()],
                workers: vec![WorkerId::new("w1").unwrap(), WorkerId::new("w2").unwrap()],
                coordinators: vec!["coord".into()],
                operators: vec!["op".into()],
            },
            vec!["tls/0.0.0.0:7447".into()],
            Path::new("/etc/wildfix/pki"),
        );
        assert_eq!(
            example.to_json5().unwrap(),
            include_str!("../../deploy/zenohd-site.json5"),
            "regenerate deploy/zenohd-site.json5 with edge-server site-config"
        );
    }

    #[test]
    fn refuses_bad_rosters_and_plain_endpoints() {
        let mut bad = site();
        bad.roster.operators.push("d1".into());
        assert!(bad.to_json5().unwrap_err().to_string().contains("twice"));
        let mut bad = site();
        bad.roster.coordinators = vec!["co ord".into()];
        assert!(bad
            .to_json5()
            .unwrap_err()
            .to_string()
            .contains("coordinator name"));
        let mut bad = site();
        bad.roster.operators = vec!["router".into()];
        assert!(bad.to_json5().unwrap_err().to_string().contains("reserved"));
        let mut bad = site();
        bad.roster.operators.push("D1".into());
        assert!(bad.to_json5().unwrap_err().to_string().contains("twice"));
        let mut bad = site();
        bad.listen = vec!["tcp/0.0.0.0:7447".into()];
        assert!(bad.to_json5().unwrap_err().to_string().contains("not tls/"));
    }

    #[test]
    fn refuses_names_a_client_could_pass_off_as_the_router() {
        let refused = |drone: &str, hosts: &[&str]| {
            let mut bad = site();
            bad.roster.drones.push(DroneId::new(drone).unwrap());
            bad.router_hosts = hosts.iter().map(|h| h.to_string()).collect();
            bad.to_json5().unwrap_err().to_string()
        };
        let err = refused("localhost", &[DEFAULT_ROUTER_HOST]);
        assert!(
            err.contains("drone name \"localhost\" is reserved"),
            "{err}"
        );
        assert!(refused("LocalHost", &[]).contains("reserved"));
        assert!(refused("CA", &[]).contains("PKI's own files"));
        let err = refused("wildfix-router", &[DEFAULT_ROUTER_HOST]);
        assert!(err.contains("is a name of the router"), "{err}");
        // The first label of a router's DNS name; IPs have none.
        assert!(refused("edge-site", &["edge-site.example", "10.8.0.1"]).contains("router"));
        for ip_like in ["1234", "0x7f000001", "0X1"] {
            assert!(refused(ip_like, &[]).contains("IPv4"), "{ip_like}");
        }
        // Dotted names and IPs are refused by the id rule already.
        let mut bad = site();
        bad.roster.operators = vec!["10.0.0.1".into()];
        assert!(bad
            .to_json5()
            .unwrap_err()
            .to_string()
            .contains("invalid operator name"));
        // Names merely containing digits, or a router host's name elsewhere, are fine.
        let mut fine = site();
        fine.roster.drones.push(DroneId::new("router2").unwrap());
        fine.roster.drones.push(DroneId::new("0xg").unwrap());
        fine.router_hosts = vec!["edge-site.example".into(), "10.8.0.1".into()];
        fine.to_json5().unwrap();
    }

    #[test]
    fn run_router_names_a_missing_certificate() {
        let mut s = site();
        s.tls.root_ca = "/nonexistent/wildfix/ca.crt".into();
        let err = run_router(s.to_zenoh().unwrap()).unwrap_err().to_string();
        assert!(
            err.contains("root_ca_certificate") && err.contains("/nonexistent/wildfix/ca.crt"),
            "{err}"
        );
    }

    #[test]
    fn site_client_options_carry_tls() {
        let options = client_options("tls/127.0.0.1:7447", Path::new("/pki"), "d1");
        assert_eq!(options.mode, Mode::Client);
        assert_eq!(
            options.tls,
            Some(TlsFiles::in_pki_dir(Path::new("/pki"), "d1"))
        );
        // A worker's JSON5 service config can carry the same certificates.
        let config: crate::config::ServiceConfig = json5::from_str(
            "{ zenoh: { mode: 'client', connect: ['tls/10.0.0.1:7447'], tls: { root_ca: '/pki/ca.crt', cert: '/pki/w1.crt', key: '/pki/w1.key' } } }",
        )
        .unwrap();
        assert_eq!(
            config.zenoh.tls,
            Some(TlsFiles::in_pki_dir(Path::new("/pki"), "w1"))
        );
    }
}
