//! The MAVLink link to the flight controller: the I/O shell around the pure modules. A receive
//! thread keeps the latest [`Telemetry`]; a heartbeat thread announces the agent at 1 Hz;
//! `send` may be called from any thread (the crate locks reader and writer separately).

use std::fmt;
use std::str::FromStr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use mavlink::error::MessageReadError;
use mavlink::{Connectable, MavConnection, MavHeader, SerialConfig, UdpConfig, UdpMode};
use parking_lot::Mutex;

use super::dialect::MavMessage;
use super::modes::{companion_heartbeat, Target};
use super::telemetry::{from_autopilot, CameraPose, Heartbeat, History, Telemetry};
use super::AutopilotError;
use wildfix_geo::UnixMicros;

/// Our MAVLink identity: the vehicle's system id with the onboard-computer component id, as
/// a companion computer on the drone is addressed.
pub const AGENT_HEADER: MavHeader = MavHeader {
    system_id: 1,
    component_id: 191,
    sequence: 0,
};
/// How often the receive thread looks at the stop flag when nothing arrives.
const POLL: Duration = Duration::from_millis(100);

/// Where the flight controller is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum MavAddress {
    /// `udpout:HOST:PORT`: we send to it (mavproxy `--out`, a PX4 SITL's onboard port).
    UdpOut(String),
    /// `udpin:HOST:PORT`: we listen and answer whoever sent last (ArduPilot `--out` to us).
    UdpIn(String),
    /// `serial:DEVICE:BAUD`: a telemetry UART.
    Serial {
        /// The device, e.g. `/dev/ttyAMA0`.
        device: String,
        /// Baud rate.
        baud: u32,
    },
}

impl FromStr for MavAddress {
    type Err = AutopilotError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let bad = |why| AutopilotError::Address {
            address: s.to_owned(),
            why,
        };
        let (scheme, rest) = s.split_once(':').ok_or(bad("no scheme"))?;
        let host_port = |rest: &str| {
            let (host, port) = rest.rsplit_once(':').ok_or(bad("want HOST:PORT"))?;
            port.parse::<u16>().map_err(|_| bad("bad port"))?;
            if host.is_empty() {
                return Err(bad("empty host"));
            }
            Ok(rest.to_owned())
        };
        match scheme {
            "udpout" => Ok(MavAddress::UdpOut(host_port(rest)?)),
            "udpin" => Ok(MavAddress::UdpIn(host_port(rest)?)),
            "serial" => {
                let (device, baud) = rest.rsplit_once(':').ok_or(bad("want DEVICE:BAUD"))?;
                Ok(MavAddress::Serial {
                    device: device.to_owned(),
                    baud: baud.parse().map_err(|_| bad("bad baud rate"))?,
                })
            }
            _ => Err(bad("scheme must be udpout, udpin or serial")),
        }
    }
}

impl fmt::Display for MavAddress {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            MavAddress::UdpOut(a) => write!(f, "udpout:{a}"),
            MavAddress::UdpIn(a) => write!(f, "udpin:{a}"),
            MavAddress::Serial { device, baud } => write!(f, "serial:{device}:{baud}"),
        }
    }
}

type Connection = mavlink::Connection<MavMessage>;

/// An open link to the flight controller.
pub struct FcLink {
    connection: Arc<Connection>,
    telemetry: Arc<Mutex<Telemetry>>,
    /// The recent attitude, altitude and gimbal samples, for photos' capture times.
    history: Arc<Mutex<History>>,
    /// When the last `LOCAL_POSITION_NED` came: the offboard loop must not steer by an old one.
    position_at: Arc<Mutex<Option<Instant>>>,
    /// The autopilot's system id, learnt from its heartbeat (1 until then).
    target: Arc<Mutex<Target>>,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

impl FcLink {
    /// Opens the link and starts the receive and heartbeat threads.
    ///
    /// # Errors
    /// [`AutopilotError::Io`] when the socket or port cannot be opened.
    pub fn open(address: &MavAddress) -> Result<Self, AutopilotError> {
        let opened = match address {
            MavAddress::UdpOut(a) => UdpConfig::new(a.clone(), UdpMode::Udpout)
                .read_timeout(POLL)
                .connect::<MavMessage>(),
            MavAddress::UdpIn(a) => UdpConfig::new(a.clone(), UdpMode::Udpin)
                .read_timeout(POLL)
                .connect::<MavMessage>(),
            MavAddress::Serial { device, baud } => SerialConfig::new(device.clone(), *baud)
                .timeout(POLL)
                .connect::<MavMessage>(),
        };
        let connection = Arc::new(opened.map_err(|source| AutopilotError::Io {
            what: format!("open {address}"),
            source,
        })?);
        let telemetry = Arc::new(Mutex::new(Telemetry::default()));
        let history = Arc::new(Mutex::new(History::default()));
        let position_at = Arc::new(Mutex::new(None));
        let target = Arc::new(Mutex::new(Target {
            system: 1,
            component: 1,
        }));
        let stop = Arc::new(AtomicBool::new(false));
        let receiver = {
            let shared = Received {
                telemetry: telemetry.clone(),
                history: history.clone(),
                position_at: position_at.clone(),
                target: target.clone(),
            };
            let (connection, stop) = (connection.clone(), stop.clone());
            std::thread::spawn(move || receive(&connection, &shared, &stop))
        };
        let heartbeat = {
            let (connection, stop) = (connection.clone(), stop.clone());
            std::thread::spawn(move || {
                let beat = MavMessage::HEARTBEAT(companion_heartbeat());
                while !stop.load(Ordering::Relaxed) {
                    // Nobody to send to yet (udpin before the first packet) is not an error.
                    if let Err(e) = connection.send(&AGENT_HEADER, &beat) {
                        tracing::trace!("heartbeat not sent: {e}");
                    }
                    sleep_unless(&stop, Duration::from_secs(1));
                }
            })
        };
        Ok(Self {
            connection,
            telemetry,
            history,
            position_at,
            target,
            stop,
            threads: vec![receiver, heartbeat],
        })
    }

    /// Sends one message.
    ///
    /// # Errors
    /// [`AutopilotError::Io`] when it cannot be written (for `udpin`: nobody has spoken yet).
    pub fn send(&self, msg: &MavMessage) -> Result<(), AutopilotError> {
        self.connection
            .send(&AGENT_HEADER, msg)
            .map(|_| ())
            .map_err(|e| AutopilotError::Io {
                what: format!("send {}", message_name(msg)),
                source: std::io::Error::other(e.to_string()),
            })
    }

    /// The latest telemetry.
    pub fn telemetry(&self) -> Telemetry {
        *self.telemetry.lock()
    }

    /// The camera's pose at `at` (a photo's capture time), from the telemetry around it;
    /// the fields with no sample within [`crate::telemetry::NEAR`] of it are `None`.
    pub fn camera_at(&self, at: UnixMicros) -> CameraPose {
        self.history.lock().at(at.0).camera()
    }

    /// How long ago the last `LOCAL_POSITION_NED` arrived, if one did.
    pub fn position_age(&self) -> Option<Duration> {
        self.position_at.lock().map(|t| t.elapsed())
    }

    /// Where commands go: the autopilot's system and component.
    pub fn target(&self) -> Target {
        *self.target.lock()
    }

    /// Waits up to `patience` for the autopilot's first heartbeat.
    ///
    /// # Errors
    /// [`AutopilotError::NoHeartbeat`] when none came.
    pub fn wait_for_heartbeat(&self, patience: Duration) -> Result<Heartbeat, AutopilotError> {
        let deadline = Instant::now() + patience;
        loop {
            if let Some(h) = self.telemetry().heartbeat {
                return Ok(h);
            }
            if Instant::now() >= deadline {
                return Err(AutopilotError::NoHeartbeat(patience));
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

impl Drop for FcLink {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// What the receive thread updates.
struct Received {
    telemetry: Arc<Mutex<Telemetry>>,
    history: Arc<Mutex<History>>,
    position_at: Arc<Mutex<Option<Instant>>>,
    target: Arc<Mutex<Target>>,
}

fn receive(connection: &Connection, shared: &Received, stop: &AtomicBool) {
    while !stop.load(Ordering::Relaxed) {
        match connection.recv() {
            Ok((header, msg)) => {
                match &msg {
                    MavMessage::HEARTBEAT(h) => {
                        if let (true, Ok(system)) =
                            (from_autopilot(h), u8::try_from(header.system_id))
                        {
                            *shared.target.lock() = Target {
                                system,
                                component: header.component_id,
                            };
                        }
                    }
                    MavMessage::LOCAL_POSITION_NED(_) => {
                        *shared.position_at.lock() = Some(Instant::now());
                    }
                    _ => {}
                }
                let at = UnixMicros::now();
                let mut telemetry = shared.telemetry.lock();
                if let Some(stream) = telemetry.apply(&msg) {
                    shared.history.lock().record(at.0, stream, &telemetry);
                }
            }
            Err(MessageReadError::Io(e))
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(MessageReadError::Io(e)) => {
                tracing::warn!("mavlink receive: {e}");
                sleep_unless(stop, POLL);
            }
            // Unknown or corrupt messages are skipped.
            Err(e) => tracing::trace!("mavlink receive: {e}"),
        }
    }
}

fn sleep_unless(stop: &AtomicBool, total: Duration) {
    let deadline = Instant::now() + total;
    while !stop.load(Ordering::Relaxed) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20).min(total));
    }
}

/// The message's MAVLink name, for logs.
pub fn message_name(msg: &MavMessage) -> &'static str {
    use mavlink::Message;
    msg.message_name()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_addresses() {
        assert_eq!(
            "udpout:127.0.0.1:14550".parse::<MavAddress>().unwrap(),
            MavAddress::UdpOut("127.0.0.1:14550".into())
        );
        assert_eq!(
            "serial:/dev/ttyUSB0:57600".parse::<MavAddress>().unwrap(),
            MavAddress::Serial {
                device: "/dev/ttyUSB0".into(),
                baud: 57600
            }
        );
        for bad in [
            "tcp:1.2.3.4:5",
            "udpin:1.2.3.4",
            "udpout::5",
            "serial:/dev/x:fast",
        ] {
            assert!(bad.parse::<MavAddress>().is_err(), "{bad}");
        }
        let a: MavAddress = "udpin:0.0.0.0:14540".parse().unwrap();
        assert_eq!(a.to_string(), "udpin:0.0.0.0:14540");
    }
}
