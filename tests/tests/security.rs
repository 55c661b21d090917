//! A secured site end to end: an in-process router with the generated mutual-TLS + access
//! control configuration (`wildfix_edge::site`), a real edge worker and real drone sessions,
//! each with its own certificate from `deploy/make-test-pki.sh`. They prove that a drone gets
//! its own fixes, cannot query, spoof or read another drone's keys, that a client without
//! a valid certificate gets no link, that a client's certificate cannot pass for the router's,
//! and that a 100 MB query is dropped before it is reassembled. The committed
//! `deploy/zenohd-site.json5` runs on the in-process router and, opt-in
//! (`deploy/zenohd-test.sh`), on a real `zenohd`. One test at a time (two shared CPU cores).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, OnceLock};
use std::time::{Duration, Instant};

use tempfile::TempDir;
use wildfix_agent::prepare::{build_frame, DEFAULT_MAX_BYTES};
use wildfix_agent::replay::{replay, Pacing, ReplayConfig};
use wildfix_agent::source::Capture;
use wildfix_edge::config::ServiceConfig;
use wildfix_edge::service::EdgeServer;
use wildfix_edge::site::{self, Roster, SiteConfig};
use wildfix_engine::localizer::Localizer;
use wildfix_net::{free_loopback_tls_endpoint, Mode, TlsFiles, ZenohOptions};
use wildfix_protocol::{decode_fix, decode_status, encode, keys, DroneId, Frame, WorkerId};
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

use tests::{repo_root, sample_flight, sample_localizer, serial, wait_tokens};

const DRONES: [&str; 2] = ["d1", "d2"];
const WORKER: &str = "w1";
const COORDINATOR: &str = "coord";
const OPERATOR: &str = "op";
/// Has a certificate from the site CA but is in no roster.
const STRANGER: &str = "stranger";

struct Fixture {
    /// The site PKI; a second, rogue PKI in its `rogue/` folder.
    pki: TempDir,
    _flight: TempDir,
    captures: Vec<Capture>,
    localizer: Arc<Localizer>,
}

fn make_pki(dir: &Path, names: &[&str]) {
    let status = Command::new(repo_root().join("deploy/make-test-pki.sh"))
        .arg(dir)
        .args(names)
        .status()
        .expect("run deploy/make-test-pki.sh");
    assert!(status.success(), "make-test-pki.sh failed: {status}");
}

/// Certificates, the engine and a short flight, made once for all tests.
fn fixture() -> &'static Fixture {
    static FIXTURE: OnceLock<Fixture> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        let pki = tempfile::tempdir().expect("temp dir");
        let mut names = DRONES.to_vec();
        names.extend([WORKER, COORDINATOR, OPERATOR, STRANGER]);
        make_pki(pki.path(), &names);
        // Same names, another CA: what a thief of the CN scheme, not of a key, could make.
        make_pki(&pki.path().join("rogue"), &["d1"]);
        let flight = tempfile::tempdir().expect("temp dir");
        let (_, captures) = sample_flight(flight.path(), 4, 5).expect("render the flight");
        let localizer = sample_localizer()
            .expect("ONNX Runtime and the models must be installed (scripts/setup-onnxruntime.sh)");
        Fixture {
            pki,
            _flight: flight,
            captures,
            localizer: Arc::new(localizer),
        }
    })
}

fn drone(name: &str) -> DroneId {
    DroneId::new(name).expect("drone id")
}

/// The site's router: in-process (fast) or a real `zenohd`.
enum Router {
    InProcess(Session),
    Zenohd(Child),
}

/// A running site: the router, and the worker when asked for.
struct Site {
    endpoint: String,
    pki: PathBuf,
    worker: Option<EdgeServer>,
    router: Router,
}

impl Site {
    /// The generated configuration, run in-process.
    fn start(with_worker: bool) -> Self {
        Self::start_as(site::ROUTER_CERT_NAME, with_worker)
    }

    /// The generated configuration, run in-process with the certificate and key of `cert`
    /// from the site PKI (normally the router's).
    fn start_as(cert: &str, with_worker: bool) -> Self {
        let pki = fixture().pki.path().to_path_buf();
        let roster = Roster {
            drones: DRONES.iter().map(|d| drone(d)).collect(),
            workers: vec![WorkerId::new(WORKER).expect("worker id")],
            coordinators: vec![COORDINATOR.into()],
            operators: vec![OPERATOR.into()],
        };
        // The OS picked a free port a moment ago; retry in the rare case it was taken since.
        let deadline = Instant::now() + Duration::from_secs(10);
        let (router, endpoint) = loop {
            let endpoint = free_loopback_tls_endpoint().expect("port");
            let config = SiteConfig {
                tls: TlsFiles::in_pki_dir(&pki, cert),
                ..SiteConfig::new(roster.clone(), vec![endpoint.clone()], &pki)
            }
            .to_zenoh()
            .expect("router config");
            match site::run_router(config) {
                Ok(router) => break (router, endpoint),
                Err(e) if Instant::now() < deadline => eprintln!("router not started: {e}"),
                Err(e) => panic!("router did not start: {e}"),
            }
        };
        Self::around(Router::InProcess(router), endpoint, pki, with_worker)
    }

    /// The committed `deploy/zenohd-site.json5`, moved to a loopback port and the test PKI,
    /// run by a real `zenohd` when one is given, else by the in-process router (the same
    /// Zenoh router code, started as `edge-server router --config` starts it).
    fn start_committed(zenohd: Option<&Path>) -> Self {
        let pki = fixture().pki.path().to_path_buf();
        let endpoint = free_loopback_tls_endpoint().expect("port");
        let committed = std::fs::read_to_string(repo_root().join("deploy/zenohd-site.json5"))
            .expect("read deploy/zenohd-site.json5");
        let config = committed
            .replace("/etc/wildfix/pki", &pki.to_string_lossy())
            .replace("tls/0.0.0.0:7447", &endpoint);
        let file = pki.join("zenohd-site.json5");
        std::fs::write(&file, config).expect("write the router config");
        let router = match zenohd {
            Some(zenohd) => Router::Zenohd(
                Command::new(zenohd)
                    .arg("-c")
                    .arg(&file)
                    .env("RUST_LOG", "warn")
                    .stdout(Stdio::null())
                    .spawn()
                    .expect("start zenohd"),
            ),
            None => Router::InProcess(
                site::run_router(site::load_router_config(&file).expect("committed config"))
                    .expect("router"),
            ),
        };
        let site = Self::around(router, endpoint, pki, false);
        // Ready when a client gets a link (a client session fails to open until then).
        let deadline = Instant::now() + Duration::from_secs(10);
        while site.options("d1").open().is_err() {
            assert!(Instant::now() < deadline, "the router did not come up");
            std::thread::sleep(Duration::from_millis(100));
        }
        site.with_worker()
    }

    fn around(router: Router, endpoint: String, pki: PathBuf, with_worker: bool) -> Self {
        let site = Self {
            endpoint,
            pki,
            worker: None,
            router,
        };
        if with_worker {
            site.with_worker()
        } else {
            site
        }
    }

    /// Starts the edge worker, a client of the router with its own certificate.
    fn with_worker(mut self) -> Self {
        let config = ServiceConfig {
            zenoh: self.options(WORKER),
            worker_id: WorkerId::new(WORKER).expect("worker id"),
            workers: 1,
            ..ServiceConfig::default()
        };
        let worker = EdgeServer::start(&config, fixture().localizer.clone()).expect("worker");
        self.worker = Some(worker);
        self.wait_for_worker();
        self
    }

    fn options(&self, name: &str) -> ZenohOptions {
        site::client_options(&self.endpoint, &self.pki, name)
    }

    fn open(&self, name: &str) -> Session {
        self.options(name)
            .open()
            .unwrap_or_else(|e| panic!("{name} cannot open a session: {e}"))
    }

    /// Until d1 can see the worker's token (the worker reached the router).
    fn wait_for_worker(&self) {
        let probe = self.open("d1");
        assert!(
            wait_tokens(&probe, keys::ALL_EDGES, 1, Duration::from_secs(10)),
            "the worker never became visible through the router"
        );
    }
}

impl Drop for Site {
    fn drop(&mut self) {
        if let Some(worker) = self.worker.take() {
            worker.shutdown();
        }
        match &mut self.router {
            Router::InProcess(session) => {
                let _ = session.close().wait();
            }
            // Our own child, by its handle.
            Router::Zenohd(child) => {
                let _ = child.kill();
                let _ = child.wait();
            }
        }
    }
}

/// A valid frame of `drone_name`, an hour old when sent: the worker answers it at once as
/// stale (and publishes that answer), which is all these tests need to see who reaches it.
fn frame_of(drone_name: &str) -> Vec<u8> {
    let capture = &fixture().captures[0];
    let mut frame: Frame =
        build_frame(capture, &drone(drone_name), 0, 0, DEFAULT_MAX_BYTES).expect("frame");
    frame.age_at_send_us = wildfix_protocol::MAX_AGE_AT_SEND_US;
    encode(&frame).expect("encode")
}

/// Sends `payload` as a query on `key`: whether any reply (fix or refusal) came back. The
/// "Timeout" error the querier's own session delivers when nobody answers in time does not
/// count (a denied query usually ends sooner, with no reply at all).
fn answered(session: &Session, key: &str, payload: Vec<u8>) -> bool {
    let replies = session
        .get(key)
        .payload(payload)
        .timeout(Duration::from_secs(5))
        .wait()
        .expect("get");
    std::iter::from_fn(|| replies.recv().ok()).any(|reply| match reply.result() {
        Ok(_) => true,
        Err(err) => err.payload().try_to_string().ok().as_deref() != Some("Timeout"),
    })
}

/// What came back to a query on `key`, described (for assertion messages).
fn replies_to(session: &Session, key: &str) -> Vec<String> {
    let replies = session
        .get(key)
        .timeout(Duration::from_secs(2))
        .wait()
        .expect("get");
    std::iter::from_fn(|| replies.recv().ok())
        .map(|reply| match reply.result() {
            Ok(sample) => format!(
                "{}: {:?}",
                sample.key_expr(),
                sample.payload().try_to_string()
            ),
            Err(err) => format!("error: {:?}", err.payload().try_to_string()),
        })
        .collect()
}

type Sub = Subscriber<FifoChannelHandler<Sample>>;

fn subscribe(session: &Session, key: &str) -> Sub {
    session
        .declare_subscriber(key)
        .wait()
        .expect("declare subscriber")
}

/// Puts `spoof` from `attacker` and `legit` from `sender` until `sub` has the legitimate
/// sample (declarations travel asynchronously), then a little longer; every payload `sub`
/// received.
fn race(
    sub: &Sub,
    attacker: (&Session, &str, &[u8]),
    legit: (&Session, &str, &[u8]),
) -> Vec<Vec<u8>> {
    let mut got = Vec::new();
    let mut legit_seen: Option<Instant> = None;
    let deadline = Instant::now() + Duration::from_secs(10);
    while legit_seen.is_none_or(|t| t.elapsed() < Duration::from_millis(500)) {
        assert!(
            Instant::now() < deadline,
            "the legitimate sample never arrived"
        );
        attacker
            .0
            .put(attacker.1, attacker.2)
            .wait()
            .expect("spoof put");
        if legit_seen.is_none() {
            legit.0.put(legit.1, legit.2).wait().expect("legit put");
        }
        std::thread::sleep(Duration::from_millis(50));
        while let Ok(Some(sample)) = sub.try_recv() {
            let bytes = sample.payload().to_bytes().to_vec();
            if bytes == legit.2 && legit_seen.is_none() {
                legit_seen = Some(Instant::now());
            }
            got.push(bytes);
        }
    }
    got
}

#[test]
fn drone_gets_its_fixes_through_the_secured_router() {
    let _serial = serial();
    let fx = fixture();
    let site = Site::start(true);
    let watcher = site.open("d1");
    let fixes = subscribe(&watcher, &keys::fix(&drone("d1")));
    let coord = site.open(COORDINATOR);
    let statuses = subscribe(&coord, keys::ALL_EDGE_STATUS);
    let config = ReplayConfig {
        pacing: Pacing::Lockstep,
        timeout: Duration::from_secs(15),
        ..ReplayConfig::new(drone("d1"), site.options("d1"))
    };
    let rows =
        replay(&fx.captures, &config, |row| eprintln!("{}", row.describe())).expect("replay");
    assert_eq!(rows.len(), fx.captures.len());
    assert!(
        rows.iter().filter(|r| r.is_fix()).count() >= 3,
        "fixes over mTLS + ACL: {:?}",
        rows.iter().map(|r| r.reason()).collect::<Vec<_>>()
    );
    let sample = fixes
        .recv_timeout(Duration::from_secs(3))
        .expect("channel")
        .expect("d1 receives its own published fix");
    let fix = decode_fix(&sample.payload().to_bytes()).expect("published fix decodes");
    assert_eq!(fix.drone_id.as_str(), "d1");
    // The heartbeat goes through a declared publisher, which Zenoh sends only to subscribers
    // it has been told of: this needs the worker's egress declare_subscriber rule.
    let status = statuses
        .recv_timeout(Duration::from_secs(3))
        .expect("channel")
        .expect("the coordinator receives the worker's heartbeat");
    let status = decode_status(&status.payload().to_bytes()).expect("status decodes");
    assert_eq!(status.worker_id.as_str(), WORKER);
}

#[test]
fn a_drone_cannot_query_another_drones_frame_key() {
    let _serial = serial();
    let site = Site::start(true);
    let (d1, d2) = (site.open("d1"), site.open("d2"));
    assert!(
        answered(&d2, &keys::frame(&drone("d2")), frame_of("d2")),
        "d2 is answered on its own key"
    );
    assert!(
        answered(&d1, &keys::frame(&drone("d1")), frame_of("d1")),
        "d1 is answered on its own key"
    );
    let to_worker = keys::frame_to(&drone("d1"), &WorkerId::new(WORKER).expect("id"));
    assert!(
        answered(&d1, &to_worker, frame_of("d1")),
        "and on its worker's"
    );
    // The worker would refuse a d2 frame from d1 as a mismatch, but it never even sees it.
    assert!(!answered(&d1, &keys::frame(&drone("d2")), frame_of("d2")));
    assert!(!answered(&d1, &keys::frame(&drone("d2")), frame_of("d1")));
    assert!(!answered(&d1, keys::ALL_FRAMES, frame_of("d1")));
}

#[test]
fn a_drone_cannot_spoof_or_read_fixes_and_assignments() {
    let _serial = serial();
    let site = Site::start(true);
    let (d1, d2) = (site.open("d1"), site.open("d2"));
    let d1_watcher = site.open("d1");
    let coord = site.open(COORDINATOR);
    let (key_d1, key_d2) = (keys::fix(&drone("d1")), keys::fix(&drone("d2")));
    let spoof: &[u8] = b"spoofed fix";

    // d2's fixes: the worker's real ones arrive, d1's fake ones do not.
    let d2_fixes = subscribe(&d2, &key_d2);
    // Another session of d1's: its own session would deliver its own spoof locally.
    let d1_reads_d2 = subscribe(&d1_watcher, &key_d2);
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut real = None;
    while real.is_none() {
        assert!(
            Instant::now() < deadline,
            "no real fix reached d2's subscriber"
        );
        d1.put(&key_d2, spoof).wait().expect("put");
        assert!(answered(&d2, &keys::frame(&drone("d2")), frame_of("d2")));
        while let Ok(Some(sample)) = d2_fixes.try_recv() {
            let bytes = sample.payload().to_bytes().to_vec();
            assert_ne!(bytes, spoof, "d1's spoofed fix reached d2");
            real = Some(decode_fix(&bytes).expect("only real fixes arrive"));
        }
    }
    assert_eq!(real.expect("a fix").drone_id.as_str(), "d2");
    assert!(
        d1_reads_d2.try_recv().expect("channel").is_none(),
        "d1 cannot subscribe to d2's fixes"
    );

    // d1 cannot publish its own fix either: only workers publish fixes.
    let own = subscribe(&d1_watcher, &key_d1);
    let coord_fixes = subscribe(&coord, keys::ALL_FIXES);
    for _ in 0..10 {
        d1.put(&key_d1, spoof).wait().expect("put");
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(
        own.try_recv().expect("channel").is_none(),
        "d1 published a fix"
    );
    while let Ok(Some(sample)) = coord_fixes.try_recv() {
        assert_ne!(
            sample.payload().to_bytes().as_ref(),
            spoof,
            "coordinator got d1's fix"
        );
    }

    // Assignments are the coordinator's: d1 cannot put one, for itself or for d2.
    let d1_assignment = keys::assignment(&drone("d1"));
    let d2_assignment = keys::assignment(&drone("d2"));
    let assigned = subscribe(&d2, &d2_assignment);
    let got = race(
        &assigned,
        (&d1, &d2_assignment, b"spoofed assignment"),
        (&coord, &d2_assignment, b"real assignment"),
    );
    assert!(got.iter().all(|p| p == b"real assignment"), "{got:?}");
    let own_assignment = subscribe(&d1_watcher, &d1_assignment);
    let got = race(
        &own_assignment,
        (&d1, &d1_assignment, b"spoofed assignment"),
        (&coord, &d1_assignment, b"real assignment"),
    );
    assert!(got.iter().all(|p| p == b"real assignment"), "{got:?}");
}

#[test]
fn a_worker_cannot_assign_or_speak_for_another_worker() {
    let _serial = serial();
    let site = Site::start(false);
    let worker = site.open(WORKER);
    let (coord, op, d1) = (site.open(COORDINATOR), site.open(OPERATOR), site.open("d1"));

    // The fleet report: the coordinator serves it to operators, not to drones or workers.
    let fleet = coord
        .declare_queryable(keys::FLEET)
        .callback(|query| {
            let _ = query.reply(keys::FLEET, "fleet report").wait();
        })
        .wait()
        .expect("fleet queryable");
    let deadline = Instant::now() + Duration::from_secs(10);
    while !answered(&op, keys::FLEET, Vec::new()) {
        assert!(
            Instant::now() < deadline,
            "the operator never got the fleet report"
        );
    }
    assert!(
        !answered(&d1, keys::FLEET, Vec::new()),
        "a drone read the fleet"
    );
    assert!(
        !answered(&worker, keys::FLEET, Vec::new()),
        "a worker read the fleet"
    );
    drop(fleet);

    let assignment = keys::assignment(&drone("d1"));
    let assigned = subscribe(&d1, &assignment);
    let got = race(
        &assigned,
        (&worker, &assignment, b"worker's assignment"),
        (&coord, &assignment, b"real assignment"),
    );
    assert!(got.iter().all(|p| p == b"real assignment"), "{got:?}");

    let statuses = subscribe(&coord, keys::ALL_EDGE_STATUS);
    // The operator's web view follows worker status too.
    let watched = subscribe(&op, keys::ALL_EDGE_STATUS);
    let other = keys::edge_status(&WorkerId::new("w2").expect("id"));
    let own = keys::edge_status(&WorkerId::new(WORKER).expect("id"));
    for sub in [&statuses, &watched] {
        let got = race(
            sub,
            (&worker, &other, b"status as w2"),
            (&worker, &own, b"own status"),
        );
        assert!(got.iter().all(|p| p == b"own status"), "{got:?}");
    }
}

#[test]
fn clients_without_a_valid_certificate_are_refused() {
    let _serial = serial();
    let site = Site::start(true);
    let pki = &site.pki;
    let client = |tls: Option<TlsFiles>, endpoint: &str| ZenohOptions {
        mode: Mode::Client,
        connect: vec![endpoint.to_owned()],
        tls,
        ..ZenohOptions::default()
    };

    // Plain TCP to the TLS port.
    let tcp = site.endpoint.replacen("tls/", "tcp/", 1);
    assert!(client(None, &tcp).open().is_err(), "plain TCP was accepted");

    // TLS that trusts the site CA but shows no certificate.
    let mut config = client(None, &site.endpoint).to_config().expect("config");
    let ca = format!("{:?}", pki.join("ca.crt").to_string_lossy());
    config
        .insert_json5("transport/link/tls/root_ca_certificate", &ca)
        .expect("root CA");
    assert!(
        zenoh::open(config).wait().is_err(),
        "a client without a certificate was accepted"
    );

    // A certificate for the right name from another CA.
    let rogue = TlsFiles {
        root_ca: pki.join("ca.crt"),
        ..TlsFiles::in_pki_dir(&pki.join("rogue"), "d1")
    };
    assert!(
        client(Some(rogue), &site.endpoint).open().is_err(),
        "a certificate from another CA was accepted"
    );

    // The router's own certificate (serverAuth only) is no client certificate.
    assert!(
        client(
            Some(TlsFiles::in_pki_dir(pki, site::ROUTER_CERT_NAME)),
            &site.endpoint
        )
        .open()
        .is_err(),
        "the router's certificate was accepted as a client's"
    );

    // A genuine certificate of a name the site does not know: linked, but allowed nothing.
    let stranger = site.open(STRANGER);
    let replies = stranger
        .liveliness()
        .get(keys::ALL_EDGES)
        .timeout(Duration::from_millis(500))
        .wait()
        .expect("get");
    assert!(replies.recv().is_err(), "the stranger sees the workers");
    assert!(!answered(
        &stranger,
        &keys::frame(&drone("d1")),
        frame_of("d1")
    ));
    // The same query with d1's certificate is answered: the refusal was the stranger's.
    assert!(answered(
        &site.open("d1"),
        &keys::frame(&drone("d1")),
        frame_of("d1")
    ));
}

/// `name`'s client options with the router's name left unchecked
/// (`verify_name_on_connect: false`): only the certificate's chain and usage are verified.
fn open_without_name_check(site: &Site, name: &str) -> zenoh::Result<Session> {
    let mut config = site.options(name).to_config().expect("config");
    config
        .insert_json5("transport/link/tls/verify_name_on_connect", "false")
        .expect("verify_name_on_connect");
    zenoh::open(config).wait()
}

#[test]
fn a_drone_certificate_cannot_stand_in_for_the_router() {
    let _serial = serial();
    // A listener showing d1's certificate: signed by the site CA, but clientAuth only.
    let impostor = Site::start_as("d1", false);
    assert!(
        impostor.options("d2").open().is_err(),
        "d2 linked to a router showing d1's certificate"
    );
    // Even without the name check, rustls refuses a server certificate without serverAuth.
    assert!(
        open_without_name_check(&impostor, "d2").is_err(),
        "a drone's certificate passed for the router's"
    );
    drop(impostor);
    // The same client links to the router's real certificate.
    let genuine = Site::start(false);
    open_without_name_check(&genuine, "d2").expect("d2 links to the real router");
}

#[test]
fn names_of_the_router_or_this_host_are_refused_for_clients() {
    let dir = tempfile::tempdir().expect("temp dir");
    for name in ["localhost", site::DEFAULT_ROUTER_HOST, "LOCALHOST", "1234"] {
        let out = Command::new(repo_root().join("deploy/make-test-pki.sh"))
            .arg(dir.path())
            .arg(name)
            .output()
            .expect("run deploy/make-test-pki.sh");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && stderr.contains(&format!("'{name}' is reserved")),
            "make-test-pki.sh issued {name}: {stderr}"
        );
        let roster = Roster {
            drones: vec![drone(name)],
            workers: vec![WorkerId::new(WORKER).expect("worker id")],
            ..Roster::default()
        };
        let err = SiteConfig::new(roster, vec!["tls/127.0.0.1:7447".into()], dir.path())
            .to_json5()
            .expect_err("site-config accepted the name")
            .to_string();
        assert!(
            err.contains(&format!("drone name {name:?} is reserved")),
            "{err}"
        );
    }
}

/// Set (to `<endpoint>\n<pki dir or nothing>`) in the child process of
/// `a_100_mb_query_is_dropped_before_reassembly`.
const OVERSIZED_QUERY_TO: &str = "WILDFIX_OVERSIZED_QUERY_TO";

/// Resident memory of this process, current (`VmRSS`) or peak (`VmHWM`), kB.
fn memory_kb(field: &str) -> u64 {
    let status = std::fs::read_to_string("/proc/self/status").expect("read /proc/self/status");
    status
        .lines()
        .find_map(|l| l.strip_prefix(field)?.strip_prefix(':'))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap_or_else(|| panic!("no {field} in /proc/self/status"))
}

/// Checks that the largest frame the protocol allows still goes through `session` to the
/// worker behind `endpoint`, then has a child process send a 100 MB query there (as d1 of
/// `pki`, or as a plain peer); how much this process's peak resident memory (router and
/// worker, not the client) grew meanwhile, kB.
fn peak_growth_during_oversized_query(
    session: &Session,
    endpoint: &str,
    pki: Option<&Path>,
) -> u64 {
    let key = keys::frame(&drone("d1"));
    // Reassembled and answered (as malformed): the limit leaves room for Zenoh's headers.
    assert!(
        answered(session, &key, vec![0; wildfix_protocol::MAX_FRAME_BYTES]),
        "a query of the largest frame size was not answered"
    );
    let before = memory_kb("VmRSS");
    // Resets VmHWM to the current RSS (Linux): the peak below is this step's.
    std::fs::write("/proc/self/clear_refs", "5").expect("reset the peak RSS");
    let pki = pki
        .map(|p| p.to_string_lossy().into_owned())
        .unwrap_or_default();
    let out = Command::new(std::env::current_exe().expect("test binary"))
        .args([
            "oversized_query_client",
            "--exact",
            "--ignored",
            "--nocapture",
        ])
        .env(OVERSIZED_QUERY_TO, format!("{endpoint}\n{pki}"))
        .output()
        .expect("run the client");
    assert!(
        out.status.success(),
        "client: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    memory_kb("VmHWM").saturating_sub(before)
}

#[test]
fn a_100_mb_query_is_dropped_before_reassembly() {
    let _serial = serial();
    const MAX_GROWTH_KB: u64 = 16 * 1024;
    // Through the site router to its worker.
    let site = Site::start(true);
    let growth =
        peak_growth_during_oversized_query(&site.open("d1"), &site.endpoint, Some(&site.pki));
    eprintln!("100 MB query through the router: peak RSS of router + worker +{growth} kB");
    assert!(
        growth < MAX_GROWTH_KB,
        "router + worker grew by {growth} kB"
    );
    // Others are still served.
    assert!(answered(
        &site.open("d2"),
        &keys::frame(&drone("d2")),
        frame_of("d2")
    ));
    drop(site);

    // Straight to a worker listening on its own (edge-server serve's default topology).
    let endpoint = wildfix_net::free_loopback_endpoint().expect("port");
    let worker = EdgeServer::start(
        &tests::edge_config(&endpoint, WORKER),
        fixture().localizer.clone(),
    )
    .expect("worker");
    let d2 = tests::client_options(&endpoint).open().expect("d2 session");
    assert!(
        wait_tokens(&d2, keys::ALL_EDGES, 1, Duration::from_secs(10)),
        "no worker"
    );
    let growth = peak_growth_during_oversized_query(&d2, &endpoint, None);
    eprintln!("100 MB query to a listening worker: peak RSS of the worker +{growth} kB");
    assert!(growth < MAX_GROWTH_KB, "the worker grew by {growth} kB");
    assert!(answered(&d2, &keys::frame(&drone("d2")), frame_of("d2")));
    worker.shutdown();
}

/// The client of `a_100_mb_query_is_dropped_before_reassembly`, in a child process so that
/// its own 100 MB are not counted; does nothing when run on its own.
#[test]
#[ignore = "a child process of a_100_mb_query_is_dropped_before_reassembly"]
fn oversized_query_client() {
    let Ok(to) = std::env::var(OVERSIZED_QUERY_TO) else {
        return;
    };
    let (endpoint, pki) = to.split_once('\n').expect("endpoint and PKI");
    let options = if pki.is_empty() {
        tests::client_options(endpoint)
    } else {
        site::client_options(endpoint, Path::new(pki), "d1")
    };
    let session = options.open().expect("client session");
    let key = keys::frame(&drone("d1"));
    // Answered first: the worker's queryable is known here, so the big one is sent to it.
    let deadline = Instant::now() + Duration::from_secs(10);
    while !answered(&session, &key, b"not a frame".to_vec()) {
        assert!(Instant::now() < deadline, "the worker never answered");
    }
    // Queries block on congestion by default: all 100 MB go out, none is dropped here.
    assert!(
        !answered(&session, &key, vec![0; 100 * 1024 * 1024]),
        "a 100 MB query was answered: it was reassembled"
    );
    // Sent after it on the same link, so answered only once the 100 MB have gone through.
    assert!(
        answered(&session, &key, b"not a frame".to_vec()),
        "the link no longer carries queries after the oversized one"
    );
}

/// `zenohd`: `$ZENOHD`, else what `deploy/install-zenohd.sh` installs into `.cache/zenohd`
/// (`deploy/zenohd-test.sh` runs it first).
fn zenohd() -> PathBuf {
    let path = std::env::var_os("ZENOHD")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo_root().join(".cache/zenohd/bin/zenohd"));
    assert!(
        path.is_file(),
        "no zenohd at {}: run deploy/zenohd-test.sh (it installs one) or set ZENOHD",
        path.display()
    );
    path
}

#[test]
fn the_in_process_router_enforces_the_committed_site_config() {
    let _serial = serial();
    committed_site_config_holds(&Site::start_committed(None));
}

/// The same checks on a real `zenohd`: a ~10 min build from crates.io, so opt-in
/// (`deploy/zenohd-test.sh`).
#[test]
#[ignore = "needs a real zenohd: run deploy/zenohd-test.sh"]
fn zenohd_enforces_the_committed_site_config() {
    let _serial = serial();
    committed_site_config_holds(&Site::start_committed(Some(&zenohd())));
}

/// A drone reaches its own frame key only, the router's admin space is closed to it, a fix it
/// spoofs never reaches the drone it names, and a client without a certificate gets no link.
fn committed_site_config_holds(site: &Site) {
    let (d1, d2) = (site.open("d1"), site.open("d2"));
    assert!(answered(&d1, &keys::frame(&drone("d1")), frame_of("d1")));
    assert!(!answered(&d1, &keys::frame(&drone("d2")), frame_of("d2")));
    // The admin space (on in zenohd) is closed to clients like everything not allowed. (A
    // session answers `@/<its own zid>/session/**` itself, so ask the router's by its zid.)
    let router = d1
        .info()
        .routers_zid()
        .wait()
        .next()
        .expect("the router's zid");
    let admin = replies_to(&d1, &format!("@/{router}/**"));
    assert!(
        admin.is_empty(),
        "d1 read the router's admin space: {admin:?}"
    );

    let key_d2 = keys::fix(&drone("d2"));
    let d2_fixes = subscribe(&d2, &key_d2);
    let worker_fix = loop {
        d1.put(&key_d2, b"spoofed fix".as_slice())
            .wait()
            .expect("put");
        assert!(answered(&d2, &keys::frame(&drone("d2")), frame_of("d2")));
        if let Ok(Some(sample)) = d2_fixes.recv_timeout(Duration::from_secs(1)) {
            break sample.payload().to_bytes().to_vec();
        }
    };
    decode_fix(&worker_fix).expect("the worker's fix, not d1's");
    while let Ok(Some(sample)) = d2_fixes.try_recv() {
        decode_fix(&sample.payload().to_bytes()).expect("only the worker's fixes");
    }

    let mut no_cert = ZenohOptions {
        mode: Mode::Client,
        connect: vec![site.endpoint.clone()],
        ..ZenohOptions::default()
    }
    .to_config()
    .expect("config");
    let ca = format!("{:?}", site.pki.join("ca.crt").to_string_lossy());
    no_cert
        .insert_json5("transport/link/tls/root_ca_certificate", &ca)
        .expect("root CA");
    assert!(
        zenoh::open(no_cert).wait().is_err(),
        "the router let in a client without a certificate"
    );
}
