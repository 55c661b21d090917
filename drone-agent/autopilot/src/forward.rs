//! Fixes to the flight controller: each fix through the [`OutputGate`] (rate, age, order),
//! as `GPS_INPUT` on the MAVLink link and optionally as NMEA GGA/RMC. A fix that must wait for
//! its slot is sent by a small timer thread; no-fixes send nothing.

use std::io::Write;
use std::net::UdpSocket;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use parking_lot::{Condvar, Mutex};

use super::connection::{FcLink, MavAddress};
use super::dialect::MavMessage;
use super::gate::{Discard, GateConfig, OutputGate};
use super::gps_input::{gps_input, GpsInputConfig, TimedFix};
use super::{nmea, AutopilotError};
use wildfix_geo::UnixMicros;

/// How fixes are forwarded.
#[derive(Debug, Clone, PartialEq)]
pub struct ForwardConfig {
    /// Output rate and maximum fix age.
    pub gate: GateConfig,
    /// `GPS_INPUT` conventions.
    pub gps: GpsInputConfig,
    /// Where NMEA sentences go too (`udpout:` or `serial:`), if anywhere.
    pub nmea: Option<MavAddress>,
}

/// Counts of what happened to the fixes offered.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ForwardStats {
    /// `GPS_INPUT` messages sent.
    pub sent: u64,
    /// Fixes not sent because they were too old.
    pub too_old: u64,
    /// Fixes replaced by a newer one before their slot.
    pub superseded: u64,
    /// Fixes older than one already sent.
    pub out_of_order: u64,
    /// Messages the link failed to send.
    pub failed: u64,
}

enum NmeaSink {
    Udp(UdpSocket),
    Serial(Box<dyn serialport::SerialPort>),
}

impl NmeaSink {
    fn open(address: &MavAddress) -> Result<Self, AutopilotError> {
        let io = |source| AutopilotError::Io {
            what: format!("open NMEA output {address}"),
            source,
        };
        match address {
            MavAddress::UdpOut(dest) => {
                let socket = UdpSocket::bind("0.0.0.0:0").map_err(io)?;
                socket.connect(dest).map_err(io)?;
                Ok(NmeaSink::Udp(socket))
            }
            MavAddress::Serial { device, baud } => serialport::new(device, *baud)
                .open()
                .map(NmeaSink::Serial)
                .map_err(|e| io(e.into())),
            MavAddress::UdpIn(_) => Err(AutopilotError::Address {
                address: address.to_string(),
                why: "NMEA goes out: use udpout:HOST:PORT or serial:DEVICE:BAUD",
            }),
        }
    }

    fn write(&mut self, sentence: &str) -> std::io::Result<()> {
        match self {
            NmeaSink::Udp(s) => s.send(sentence.as_bytes()).map(|_| ()),
            NmeaSink::Serial(p) => p.write_all(sentence.as_bytes()),
        }
    }
}

struct State {
    gate: OutputGate,
    /// Capture time of the last fix sent, the baseline of the next one's velocity accuracy.
    previous_us: Option<u64>,
    nmea: Option<NmeaSink>,
    stats: ForwardStats,
    stop: bool,
}

struct Shared {
    link: Arc<FcLink>,
    gps: GpsInputConfig,
    state: Mutex<State>,
    wake: Condvar,
}

/// Forwards fixes to the flight controller; stops its timer thread on drop.
pub struct Forwarder {
    shared: Arc<Shared>,
    timer: Option<JoinHandle<()>>,
}

impl Forwarder {
    /// A forwarder sending on `link`.
    ///
    /// # Errors
    /// [`AutopilotError`] when the NMEA output cannot be opened.
    pub fn new(link: Arc<FcLink>, config: &ForwardConfig) -> Result<Self, AutopilotError> {
        let nmea = config.nmea.as_ref().map(NmeaSink::open).transpose()?;
        let shared = Arc::new(Shared {
            link,
            gps: config.gps,
            state: Mutex::new(State {
                gate: OutputGate::new(config.gate),
                previous_us: None,
                nmea,
                stats: ForwardStats::default(),
                stop: false,
            }),
            wake: Condvar::new(),
        });
        let timer = {
            let shared = shared.clone();
            std::thread::spawn(move || shared.run_timer())
        };
        Ok(Self {
            shared,
            timer: Some(timer),
        })
    }

    /// Offers a fix: sent now when the rate allows, else when its slot comes (if still fresh
    /// and not replaced by a newer one).
    pub fn offer(&self, fix: TimedFix) {
        let mut state = self.shared.state.lock();
        let offered = state.gate.offer(fix, UnixMicros::now().0);
        if let Some((_, why)) = offered.discarded {
            count_discard(&mut state.stats, why);
        }
        if let Some(fix) = offered.send {
            self.shared.send(&mut state, &fix);
        }
        drop(state);
        self.shared.wake.notify_one();
    }

    /// What happened to the fixes so far.
    pub fn stats(&self) -> ForwardStats {
        self.shared.state.lock().stats
    }
}

impl Drop for Forwarder {
    fn drop(&mut self) {
        self.shared.state.lock().stop = true;
        self.shared.wake.notify_all();
        if let Some(t) = self.timer.take() {
            let _ = t.join();
        }
    }
}

impl Shared {
    fn run_timer(&self) {
        let mut state = self.state.lock();
        while !state.stop {
            let now = UnixMicros::now().0;
            let (send, discarded) = state.gate.poll(now);
            if let Some((_, why)) = discarded {
                count_discard(&mut state.stats, why);
            }
            if let Some(fix) = send {
                self.send(&mut state, &fix);
            }
            let wait = state
                .gate
                .next_due_us()
                .map_or(Duration::from_secs(1), |due| {
                    Duration::from_micros(due.saturating_sub(now))
                });
            self.wake.wait_for(&mut state, wait);
        }
    }

    fn send(&self, state: &mut State, fix: &TimedFix) {
        let msg = gps_input(fix, state.previous_us, &self.gps);
        state.previous_us = Some(fix.time_us);
        tracing::debug!(
            "GPS_INPUT time_usec={} lat={} lon={} horiz_accuracy={:.2} vn={:.2} ve={:.2} \
             speed_accuracy={:.2} ignore_flags={:#x} age_ms={:.1}",
            msg.time_usec,
            msg.lat,
            msg.lon,
            msg.horiz_accuracy,
            msg.vn,
            msg.ve,
            msg.speed_accuracy,
            msg.ignore_flags.bits(),
            UnixMicros::now().0.saturating_sub(fix.time_us) as f64 / 1e3
        );
        let hdop = f64::from(msg.hdop);
        match self.link.send(&MavMessage::GPS_INPUT(msg)) {
            Ok(()) => state.stats.sent += 1,
            Err(e) => {
                state.stats.failed += 1;
                tracing::warn!("{e}");
            }
        }
        if let Some(sink) = &mut state.nmea {
            for sentence in nmea::sentences(fix, self.gps.satellites, hdop) {
                if let Err(e) = sink.write(&sentence) {
                    tracing::warn!("NMEA output: {e}");
                }
            }
        }
    }
}

fn count_discard(stats: &mut ForwardStats, why: Discard) {
    tracing::debug!("fix not forwarded: {why:?}");
    match why {
        Discard::TooOld { .. } => stats.too_old += 1,
        Discard::Superseded => stats.superseded += 1,
        Discard::OutOfOrder => stats.out_of_order += 1,
    }
}
