//! Encoding and decoding: a 5-byte envelope, then the postcard body.
//!
//! ```text
//! offset 0  magic     2 bytes  b"WF"
//! offset 2  version   u16 BE   PROTOCOL_VERSION
//! offset 4  kind      u8       MessageKind
//! offset 5  body      postcard encoding of the message, nothing after it
//! ```
//!
//! The first four bytes stay the same in every future version, so any two
//! versions can tell each other apart before touching the body.
//!
//! Decoding checks, in order: total size, envelope, postcard body (no trailing
//! bytes), then the message's own `validate()`.

use std::fmt;

use serde::de::DeserializeOwned;
use serde::Serialize;

use crate::{Assignment, EdgeStatus, Fix, FleetReport, Frame, ProtocolError};

/// Version of this wire format; bump on any incompatible change to a message.
/// v3: `Frame::age_at_send_us`, `EdgeStatus::clocks`, `DropReason::OverRate`.
/// v4: `Attitude::yaw` optional (no sigma sentinel); positions decode range-checked.
/// v5: `NoFixCode::Deadline`.
/// v6: `Fix::worker_id`.
/// v7: `Frame::timeout_ms`, `DropReason::Cancelled`.
pub const PROTOCOL_VERSION: u16 = 7;
/// First two bytes of every message.
pub const MAGIC: [u8; 2] = *b"WF";
/// Length of the envelope before the postcard body.
pub const HEADER_LEN: usize = 5;
/// Largest encoded [`Frame`]: room for a high-quality 12 MP JPEG.
pub const MAX_FRAME_BYTES: usize = 4 * 1024 * 1024;
/// Largest encoded message of any other kind but the fleet report; they are all tiny.
pub const MAX_SMALL_MESSAGE_BYTES: usize = 64 * 1024;
/// Largest encoded [`FleetReport`]: a full drone and worker list, each drone ~100 bytes.
pub const MAX_FLEET_BYTES: usize = 512 * 1024;

/// What an envelope says its body is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum MessageKind {
    /// [`Frame`].
    Frame = 1,
    /// [`Fix`].
    Fix = 2,
    /// [`EdgeStatus`].
    Status = 3,
    /// [`Assignment`].
    Assignment = 4,
    /// [`FleetReport`].
    Fleet = 5,
}

impl MessageKind {
    /// The kind for an envelope byte, if it is one this version knows.
    pub fn from_byte(byte: u8) -> Option<Self> {
        match byte {
            1 => Some(Self::Frame),
            2 => Some(Self::Fix),
            3 => Some(Self::Status),
            4 => Some(Self::Assignment),
            5 => Some(Self::Fleet),
            _ => None,
        }
    }

    /// The largest encoded message of this kind that will be decoded.
    pub fn max_bytes(self) -> usize {
        match self {
            Self::Frame => MAX_FRAME_BYTES,
            Self::Fix | Self::Status | Self::Assignment => MAX_SMALL_MESSAGE_BYTES,
            Self::Fleet => MAX_FLEET_BYTES,
        }
    }
}

impl fmt::Display for MessageKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Frame => "frame",
            Self::Fix => "fix",
            Self::Status => "status",
            Self::Assignment => "assignment",
            Self::Fleet => "fleet",
        })
    }
}

mod sealed {
    /// Only this crate's messages go on the wire.
    pub trait Sealed {}
    impl Sealed for crate::Frame {}
    impl Sealed for crate::Fix {}
    impl Sealed for crate::EdgeStatus {}
    impl Sealed for crate::Assignment {}
    impl Sealed for crate::FleetReport {}
}

/// A top-level wire message: [`Frame`], [`Fix`], [`EdgeStatus`], [`Assignment`] or
/// [`FleetReport`].
pub trait Message: Serialize + DeserializeOwned + sealed::Sealed {
    /// The envelope's kind byte for this message.
    const KIND: MessageKind;

    /// Check every field; decoding and encoding both call it.
    fn validate(&self) -> Result<(), ProtocolError>;

    /// Expected encoded size, to allocate once when encoding.
    fn size_hint(&self) -> usize {
        128
    }
}

impl Message for Frame {
    const KIND: MessageKind = MessageKind::Frame;
    fn validate(&self) -> Result<(), ProtocolError> {
        Frame::validate(self)
    }
    fn size_hint(&self) -> usize {
        self.jpeg.len() + 128
    }
}

impl Message for Fix {
    const KIND: MessageKind = MessageKind::Fix;
    fn validate(&self) -> Result<(), ProtocolError> {
        Fix::validate(self)
    }
}

impl Message for EdgeStatus {
    const KIND: MessageKind = MessageKind::Status;
    fn validate(&self) -> Result<(), ProtocolError> {
        EdgeStatus::validate(self)
    }
}

impl Message for Assignment {
    const KIND: MessageKind = MessageKind::Assignment;
    fn validate(&self) -> Result<(), ProtocolError> {
        Assignment::validate(self)
    }
}

impl Message for FleetReport {
    const KIND: MessageKind = MessageKind::Fleet;
    fn validate(&self) -> Result<(), ProtocolError> {
        FleetReport::validate(self)
    }
    fn size_hint(&self) -> usize {
        256 * (self.workers.len() + self.drones.len()) + 64
    }
}

/// Validate and encode a message, envelope included.
///
/// Fails if the message would be refused by the receiver: a field out of
/// range, or the encoding over its size limit.
pub fn encode<M: Message>(msg: &M) -> Result<Vec<u8>, ProtocolError> {
    msg.validate()?;
    let out = encode_unvalidated(msg)?;
    let max = M::KIND.max_bytes();
    if out.len() > max {
        return Err(ProtocolError::TooLarge {
            kind: M::KIND,
            len: out.len(),
            max,
        });
    }
    Ok(out)
}

/// Envelope + postcard body, with no checks on the content.
fn encode_unvalidated<M: Message>(msg: &M) -> Result<Vec<u8>, ProtocolError> {
    let mut out = Vec::with_capacity(HEADER_LEN + msg.size_hint());
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&PROTOCOL_VERSION.to_be_bytes());
    out.push(M::KIND as u8);
    postcard::to_extend(msg, out).map_err(ProtocolError::Malformed)
}

/// Decode and validate a message of type `M`. Never panics, whatever the input.
pub fn decode<M: Message>(bytes: &[u8]) -> Result<M, ProtocolError> {
    // Size first: a hostile 50 MB payload costs one comparison.
    let max = M::KIND.max_bytes();
    if bytes.len() > max {
        return Err(ProtocolError::TooLarge {
            kind: M::KIND,
            len: bytes.len(),
            max,
        });
    }
    let body = open_envelope(bytes, M::KIND)?;
    let (msg, rest) = postcard::take_from_bytes::<M>(body).map_err(|e| match e {
        postcard::Error::DeserializeUnexpectedEnd => ProtocolError::Truncated {
            what: "message body",
        },
        postcard::Error::SerdeDeCustom => ProtocolError::InvalidValue,
        e => ProtocolError::Malformed(e),
    })?;
    if !rest.is_empty() {
        return Err(ProtocolError::TrailingBytes { count: rest.len() });
    }
    msg.validate()?;
    Ok(msg)
}

/// Check the envelope and return the body.
fn open_envelope(bytes: &[u8], expected: MessageKind) -> Result<&[u8], ProtocolError> {
    let Some((&[m0, m1, v0, v1, kind], body)) = bytes.split_first_chunk::<HEADER_LEN>() else {
        return Err(ProtocolError::Truncated { what: "envelope" });
    };
    if [m0, m1] != MAGIC {
        return Err(ProtocolError::BadMagic {
            got: [m0, m1],
            expected: MAGIC,
        });
    }
    let version = u16::from_be_bytes([v0, v1]);
    if version != PROTOCOL_VERSION {
        return Err(ProtocolError::VersionMismatch {
            got: version,
            expected: PROTOCOL_VERSION,
        });
    }
    let got = MessageKind::from_byte(kind).ok_or(ProtocolError::UnknownKind(kind))?;
    if got != expected {
        return Err(ProtocolError::WrongKind { expected, got });
    }
    Ok(body)
}

/// Decode a [`Frame`] (drone -> edge), checking it fully, JPEG header included.
pub fn decode_frame(bytes: &[u8]) -> Result<Frame, ProtocolError> {
    decode(bytes)
}

/// Decode a [`Fix`] (edge -> drone).
pub fn decode_fix(bytes: &[u8]) -> Result<Fix, ProtocolError> {
    decode(bytes)
}

/// Decode an [`EdgeStatus`] heartbeat.
pub fn decode_status(bytes: &[u8]) -> Result<EdgeStatus, ProtocolError> {
    decode(bytes)
}

/// Decode an [`Assignment`].
pub fn decode_assignment(bytes: &[u8]) -> Result<Assignment, ProtocolError> {
    decode(bytes)
}

/// Decode a [`FleetReport`].
pub fn decode_fleet(bytes: &[u8]) -> Result<FleetReport, ProtocolError> {
    decode(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fix::tests::sample_fix;
    use crate::frame::tests::sample_frame;
    use crate::jpeg::{testing::jpeg, JpegError};
    use crate::status::tests::{sample_assignment, sample_status};
    use crate::{DropReason, FixStatus, NoFixCode};

    #[test]
    fn round_trips_every_message() {
        let frame = sample_frame();
        assert_eq!(decode_frame(&encode(&frame).unwrap()).unwrap(), frame);
        let mut fix = sample_fix();
        assert_eq!(decode_fix(&encode(&fix).unwrap()).unwrap(), fix);
        fix.status = FixStatus::NoFix {
            code: NoFixCode::OutsideMap,
            reason: "prior outside loaded tiles".into(),
        };
        assert_eq!(decode_fix(&encode(&fix).unwrap()).unwrap(), fix);
        for reason in [
            DropReason::Stale,
            DropReason::OverRate,
            DropReason::Cancelled,
        ] {
            fix.status = FixStatus::Dropped { reason };
            assert_eq!(decode_fix(&encode(&fix).unwrap()).unwrap(), fix);
        }
        let status = sample_status();
        assert_eq!(decode_status(&encode(&status).unwrap()).unwrap(), status);
        let a = sample_assignment();
        assert_eq!(decode_assignment(&encode(&a).unwrap()).unwrap(), a);
        let fleet = crate::fleet::tests::sample_fleet();
        assert_eq!(decode_fleet(&encode(&fleet).unwrap()).unwrap(), fleet);
    }

    #[test]
    fn envelope_layout() {
        let bytes = encode(&sample_status()).unwrap();
        assert_eq!(&bytes[..HEADER_LEN], &[b'W', b'F', 0, 7, 3]);
        let frame = sample_frame();
        let bytes = encode(&frame).unwrap();
        assert_eq!(bytes[4], MessageKind::Frame as u8);
        // serde_bytes: the JPEG is one contiguous run, not a per-element sequence.
        assert!(bytes.windows(frame.jpeg.len()).any(|w| w == frame.jpeg));
    }

    #[test]
    fn rejects_garbage_and_truncation() {
        assert_eq!(
            decode_frame(b""),
            Err(ProtocolError::Truncated { what: "envelope" })
        );
        assert_eq!(
            decode_fix(b"WF\0"),
            Err(ProtocolError::Truncated { what: "envelope" })
        );
        assert!(matches!(
            decode_frame(b"GET / HTTP/1.1\r\n"),
            Err(ProtocolError::BadMagic {
                got: [b'G', b'E'],
                ..
            })
        ));
        let bytes = encode(&sample_frame()).unwrap();
        for n in [
            HEADER_LEN,
            HEADER_LEN + 1,
            20,
            bytes.len() / 2,
            bytes.len() - 1,
        ] {
            assert_eq!(
                decode_frame(&bytes[..n]),
                Err(ProtocolError::Truncated {
                    what: "message body"
                }),
                "prefix of {n}"
            );
        }
        let mut long = bytes.clone();
        long.push(0);
        assert_eq!(
            decode_frame(&long),
            Err(ProtocolError::TrailingBytes { count: 1 })
        );
    }

    #[test]
    fn version_mismatch_detected_before_body() {
        let mut bytes = encode(&sample_fix()).unwrap();
        bytes[2..4].copy_from_slice(&1u16.to_be_bytes());
        // Garbage body: must not matter, the version is checked first.
        bytes.truncate(HEADER_LEN);
        bytes.extend_from_slice(&[0xFF; 7]);
        let err = decode_fix(&bytes).unwrap_err();
        assert_eq!(
            err,
            ProtocolError::VersionMismatch {
                got: 1,
                expected: PROTOCOL_VERSION
            }
        );
        assert_eq!(
            err.to_string(),
            "protocol version mismatch: got v1, this side speaks v7"
        );
    }

    #[test]
    fn rejects_wrong_or_unknown_kind() {
        let bytes = encode(&sample_fix()).unwrap();
        assert_eq!(
            decode_frame(&bytes),
            Err(ProtocolError::WrongKind {
                expected: MessageKind::Frame,
                got: MessageKind::Fix
            })
        );
        let mut bytes = bytes;
        bytes[4] = 99;
        assert_eq!(decode_fix(&bytes), Err(ProtocolError::UnknownKind(99)));
    }

    #[test]
    fn rejects_oversized_before_anything_else() {
        // 50 MB of zeros: not even the magic is looked at.
        let huge = vec![0u8; 50 * 1024 * 1024];
        assert_eq!(
            decode_frame(&huge),
            Err(ProtocolError::TooLarge {
                kind: MessageKind::Frame,
                len: huge.len(),
                max: MAX_FRAME_BYTES
            })
        );
        assert!(matches!(
            decode_status(&huge[..MAX_SMALL_MESSAGE_BYTES + 1]),
            Err(ProtocolError::TooLarge { .. })
        ));
        // The encoder refuses to build what the decoder would refuse.
        let mut frame = sample_frame();
        frame.jpeg.resize(MAX_FRAME_BYTES, 0);
        assert!(matches!(
            encode(&frame),
            Err(ProtocolError::TooLarge {
                kind: MessageKind::Frame,
                ..
            })
        ));
    }

    #[test]
    fn rejects_bad_drone_id_on_the_wire() {
        let frame = sample_frame();
        let mut bytes = encode(&frame).unwrap();
        let at = bytes.windows(7).position(|w| w == b"m30t-07").unwrap();
        bytes[at + 4] = b'/';
        assert_eq!(decode_frame(&bytes), Err(ProtocolError::InvalidValue));
    }

    #[test]
    fn decoder_validates_what_encoder_would_refuse() {
        let mut frame = sample_frame();
        frame.attitude.roll.0 = f64::NAN;
        assert!(encode(&frame).is_err());
        let bytes = encode_unvalidated(&frame).unwrap();
        assert_eq!(
            decode_frame(&bytes),
            Err(ProtocolError::NotFinite {
                field: "attitude.roll"
            })
        );

        // A position out of range cannot be built; hostile bytes carrying one are refused.
        let fix = sample_fix();
        let lat = fix.position().unwrap().point.lat_deg().to_le_bytes();
        let mut bytes = encode(&fix).unwrap();
        let at = bytes.windows(8).position(|w| w == lat).unwrap();
        bytes[at..at + 8].copy_from_slice(&95.0f64.to_le_bytes());
        assert_eq!(decode_fix(&bytes), Err(ProtocolError::InvalidValue));

        let mut frame = sample_frame();
        frame.jpeg = jpeg(65_535, 65_535);
        assert!(matches!(
            decode_frame(&encode_unvalidated(&frame).unwrap()),
            Err(ProtocolError::ImageTooLarge { .. })
        ));
        frame.jpeg = jpeg(1280, 720);
        assert!(matches!(
            decode_frame(&encode_unvalidated(&frame).unwrap()),
            Err(ProtocolError::DimensionMismatch { .. })
        ));
        frame.jpeg = b"not a jpeg".to_vec();
        assert_eq!(
            decode_frame(&encode_unvalidated(&frame).unwrap()),
            Err(ProtocolError::Jpeg(JpegError::NotJpeg))
        );
    }

    #[test]
    fn unknown_enum_variant_is_invalid_value() {
        let mut fix = sample_fix();
        fix.status = FixStatus::Dropped {
            reason: DropReason::Timeout,
        };
        let mut bytes = encode(&fix).unwrap();
        // The Dropped reason is the last varint before the latency block; find
        // it by re-encoding with a different reason and diffing.
        fix.status = FixStatus::Dropped {
            reason: DropReason::Stale,
        };
        let other = encode(&fix).unwrap();
        let at = bytes.iter().zip(&other).position(|(a, b)| a != b).unwrap();
        bytes[at] = 100;
        assert_eq!(decode_fix(&bytes), Err(ProtocolError::InvalidValue));
    }
}

#[cfg(test)]
mod proptests {
    use proptest::prelude::*;

    use super::*;
    use crate::frame::tests::sample_frame;
    use crate::jpeg::testing::jpeg_with_sof;
    use crate::{
        Altitude, AltitudeSource, Attitude, Degrees, DroneId, FixStatus, LatLon, LatencyBreakdown,
        Metres, Position, Prior, Velocity,
    };

    /// Every decoder on the same input; none may panic (the fuzz target does the same).
    fn decode_all(bytes: &[u8]) {
        let _ = decode_frame(bytes);
        let _ = decode_fix(bytes);
        let _ = decode_status(bytes);
        let _ = decode_assignment(bytes);
        let _ = decode_fleet(bytes);
        let _ = crate::jpeg::parse_header(bytes);
        if let Ok(key) = std::str::from_utf8(bytes) {
            let _ = crate::keys::parse_uav_key(key);
            let _ = crate::keys::parse_edge_key(key);
            let _ = crate::keys::parse_frame_key(key);
        }
    }

    fn drone_id() -> impl Strategy<Value = DroneId> {
        "[A-Za-z0-9_-]{1,32}".prop_map(|s| DroneId::new(s).unwrap())
    }

    fn geo() -> impl Strategy<Value = LatLon> {
        (-90.0..=90.0f64, -180.0..=180.0f64).prop_map(|(lat, lon)| LatLon::new(lat, lon).unwrap())
    }

    prop_compose! {
        fn valid_frame()(
            drone_id in drone_id(),
            seq in any::<u64>(),
            capture_time_us in any::<u64>(),
            age_at_send_us in 0..=crate::MAX_AGE_AT_SEND_US,
            timeout_ms in 1..=crate::MAX_TIMEOUT_MS,
            (width, height) in (1u16..=6000, 1u16..=6000)
                .prop_filter("within pixel limit", |(w, h)| u64::from(*w) * u64::from(*h) <= 40_000_000),
            sof in prop::sample::select(vec![0xC0u8, 0xC1, 0xC2]),
            tail in prop::collection::vec(any::<u8>(), 0..512),
            hfov in prop::option::of(1.001..178.999f64),
            roll in -180.0..=180.0f64,
            pitch in -120.0..=90.0f64,
            yaw in prop::option::of(-180.0..=360.0f64),
            yaw_sigma in 0.0..=180.0f64,
            agl in 0.001..=10_000.0f64,
            source in prop::sample::select(vec![
                AltitudeSource::Barometric, AltitudeSource::Rangefinder,
                AltitudeSource::Gnss, AltitudeSource::Map, AltitudeSource::Unknown,
            ]),
            prior in prop::option::of((geo(), 0.001..=1_000_000.0f64)),
        ) -> Frame {
            let mut jpeg = jpeg_with_sof(sof, width, height);
            jpeg.extend(tail);
            Frame {
                drone_id,
                seq,
                capture_time_us,
                age_at_send_us,
                timeout_ms,
                width: width.into(),
                height: height.into(),
                hfov: hfov.map(Degrees),
                attitude: Attitude {
                    roll: Degrees(roll),
                    pitch: Degrees(pitch),
                    yaw: yaw.map(Degrees),
                    yaw_sigma: Degrees(yaw_sigma),
                },
                altitude: Altitude { agl: Metres(agl), source },
                prior: prior.map(|(centre, r)| Prior { centre, radius: Metres(r) }),
                jpeg,
            }
        }
    }

    prop_compose! {
        fn valid_fix()(
            drone_id in drone_id(),
            seq in any::<u64>(),
            worker in "[A-Za-z0-9_-]{1,32}",
            point in geo(),
            err in 0.0..1e6f64,
            heading in 0.0..=360.0f64,
            velocity in prop::option::of((-1000.0..=1000.0f64, -1000.0..=1000.0f64)),
            inliers in any::<u32>(),
            confidence in 0.0..=1.0f32,
            lat in any::<[u64; 6]>(),
        ) -> Fix {
            Fix {
                drone_id,
                seq,
                worker_id: crate::WorkerId::new(worker).unwrap(),
                status: FixStatus::Fix(Position {
                    point,
                    horizontal_error: Metres(err),
                    heading: Degrees(heading),
                    velocity: velocity.map(|(east_mps, north_mps)| Velocity { east_mps, north_mps }),
                    inliers,
                    confidence,
                }),
                latency: LatencyBreakdown {
                    queue_us: lat[0],
                    decode_us: lat[1],
                    extract_us: lat[2],
                    match_us: lat[3],
                    ransac_us: lat[4],
                    total_us: lat[5],
                },
            }
        }
    }

    proptest! {
        // Cheap cases (~0.1 ms each); more of them than the default 256.
        #![proptest_config(ProptestConfig::with_cases(2048))]

        #[test]
        fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..2048)) {
            decode_all(&bytes);
        }

        // Random bytes almost never pass the envelope; these reach postcard and validation.
        #[test]
        fn arbitrary_bodies_never_panic(
            kind in 0u8..=6,
            body in prop::collection::vec(any::<u8>(), 0..2048),
        ) {
            let [v0, v1] = PROTOCOL_VERSION.to_be_bytes();
            let mut bytes = vec![MAGIC[0], MAGIC[1], v0, v1, kind];
            bytes.extend(body);
            decode_all(&bytes);
        }

        // Mutations of a valid frame reach the JPEG walker and every range check.
        #[test]
        fn mutated_frames_never_panic(
            edits in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
            cut in any::<prop::sample::Index>(),
        ) {
            let mut bytes = encode(&sample_frame()).unwrap();
            for (at, byte) in edits {
                let i = at.index(bytes.len());
                bytes[i] = byte;
            }
            decode_all(&bytes);
            let n = cut.index(bytes.len());
            decode_all(&bytes[..n]);
        }

        #[test]
        fn valid_frames_round_trip(frame in valid_frame()) {
            let bytes = encode(&frame).unwrap();
            prop_assert_eq!(decode_frame(&bytes).unwrap(), frame);
        }

        #[test]
        fn valid_fixes_round_trip(fix in valid_fix()) {
            let bytes = encode(&fix).unwrap();
            prop_assert_eq!(decode_fix(&bytes).unwrap(), fix);
        }
    }
}
