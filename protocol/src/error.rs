//! The one error type of the crate: every way a message can be refused.

use crate::wire::MessageKind;

/// Why a message could not be encoded or decoded, or a value was refused.
///
/// Decoding is the trust boundary between the drones and the edge, so each
/// rejection names what was wrong rather than collapsing into "bad input".
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ProtocolError {
    /// The message is larger than its kind allows; checked before anything else
    /// so an oversized payload costs nothing to refuse.
    #[error("{kind} message is {len} bytes, over the {max}-byte limit")]
    TooLarge {
        /// The kind of message that was being decoded.
        kind: MessageKind,
        /// Its length in bytes.
        len: usize,
        /// The limit for that kind.
        max: usize,
    },
    /// The input ended before a complete envelope or body was read.
    #[error("message truncated: {what}")]
    Truncated {
        /// Which part was cut short.
        what: &'static str,
    },
    /// The first two bytes are not the wildfix magic, so this is not one of our messages.
    #[error("not a wildfix message: magic {got:02x?}, expected {expected:02x?}")]
    BadMagic {
        /// The two bytes found.
        got: [u8; 2],
        /// The magic this crate writes.
        expected: [u8; 2],
    },
    /// The sender speaks another protocol version; detected before the body is parsed.
    #[error("protocol version mismatch: got v{got}, this side speaks v{expected}")]
    VersionMismatch {
        /// The version in the envelope.
        got: u16,
        /// [`crate::PROTOCOL_VERSION`].
        expected: u16,
    },
    /// The envelope's message-kind byte is not one this version knows.
    #[error("unknown message kind byte {0}")]
    UnknownKind(u8),
    /// A valid message of another kind was handed to the wrong decoder.
    #[error("expected a {expected} message, got a {got} message")]
    WrongKind {
        /// The kind the caller asked for.
        expected: MessageKind,
        /// The kind in the envelope.
        got: MessageKind,
    },
    /// The postcard body does not parse as the expected message.
    #[error("malformed message body: {0}")]
    Malformed(postcard::Error),
    /// A value inside the body was refused by its own type while parsing: an
    /// invalid drone/worker id, a position out of range or an unknown enum variant.
    /// (postcard drops the detail, so this cannot say which.)
    #[error("invalid value in message body (bad drone/worker id, position out of range or unknown enum variant)")]
    InvalidValue,
    /// Bytes were left over after the body; a well-formed sender never does this.
    #[error("{count} trailing bytes after the message body")]
    TrailingBytes {
        /// How many bytes were left.
        count: usize,
    },
    /// A drone or worker id is not 1..=32 characters of `[A-Za-z0-9_-]`.
    #[error("invalid {what} {id:?}: {reason}")]
    InvalidId {
        /// "drone id" or "worker id".
        what: &'static str,
        /// The refused id (truncated to a sane length for logging).
        id: String,
        /// What rule it broke.
        reason: &'static str,
    },
    /// A number is NaN or infinite.
    #[error("{field} is not finite")]
    NotFinite {
        /// The field, e.g. `attitude.pitch`.
        field: &'static str,
    },
    /// A number is finite but outside its allowed range.
    #[error("{field} = {value} is out of range (expected {expected})")]
    OutOfRange {
        /// The field, e.g. `prior.radius`.
        field: &'static str,
        /// The value found.
        value: f64,
        /// The allowed range, in words.
        expected: &'static str,
    },
    /// A free-text field is longer than allowed.
    #[error("{field} is {len} bytes, over the {max}-byte limit")]
    TextTooLong {
        /// The field.
        field: &'static str,
        /// Its length in bytes.
        len: usize,
        /// The limit.
        max: usize,
    },
    /// A list holds more entries than allowed.
    #[error("{field} has {len} entries, over the limit of {max}")]
    TooMany {
        /// The field.
        field: &'static str,
        /// How many entries it has.
        len: usize,
        /// The limit.
        max: usize,
    },
    /// The frame's image payload is not an acceptable JPEG header.
    #[error("bad JPEG: {0}")]
    Jpeg(#[from] crate::jpeg::JpegError),
    /// The image (by the JPEG header or the frame's fields) is too large to decode safely.
    #[error(
        "image {width}x{height} exceeds the limit of {max_side}x{max_side} and {max_pixels} pixels"
    )]
    ImageTooLarge {
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
        /// [`crate::MAX_IMAGE_SIDE`].
        max_side: u32,
        /// [`crate::MAX_IMAGE_PIXELS`].
        max_pixels: u64,
    },
    /// The JPEG header's dimensions differ from the frame's `width`/`height`.
    #[error("JPEG is {jpeg_width}x{jpeg_height} but the frame says {frame_width}x{frame_height}")]
    DimensionMismatch {
        /// Width from the JPEG SOF header.
        jpeg_width: u32,
        /// Height from the JPEG SOF header.
        jpeg_height: u32,
        /// The frame's `width`.
        frame_width: u32,
        /// The frame's `height`.
        frame_height: u32,
    },
    /// A Zenoh key expression is not one of ours or is malformed.
    #[error("invalid key expression {key:?}: {reason}")]
    InvalidKey {
        /// The refused key (truncated to a sane length for logging).
        key: String,
        /// What was wrong.
        reason: &'static str,
    },
}

/// Longest untrusted string copied into an error, so a hostile key or id can't bloat logs.
const MAX_ECHO: usize = 64;

/// Copy at most [`MAX_ECHO`] characters of untrusted text into an error.
pub(crate) fn echo(s: &str) -> String {
    s.chars().take(MAX_ECHO).collect()
}

/// Refuse NaN/infinity, then anything for which `ok` is false.
pub(crate) fn check_f64(
    field: &'static str,
    value: f64,
    ok: impl FnOnce(f64) -> bool,
    expected: &'static str,
) -> Result<(), ProtocolError> {
    if !value.is_finite() {
        return Err(ProtocolError::NotFinite { field });
    }
    if !ok(value) {
        return Err(ProtocolError::OutOfRange {
            field,
            value,
            expected,
        });
    }
    Ok(())
}

/// [`check_f64`] for `f32` fields.
pub(crate) fn check_f32(
    field: &'static str,
    value: f32,
    ok: impl FnOnce(f32) -> bool,
    expected: &'static str,
) -> Result<(), ProtocolError> {
    let v = value;
    check_f64(field, f64::from(value), |_| ok(v), expected)
}

/// Refuse lists longer than `max` entries.
pub(crate) fn check_len<T>(
    field: &'static str,
    items: &[T],
    max: usize,
) -> Result<(), ProtocolError> {
    if items.len() > max {
        return Err(ProtocolError::TooMany {
            field,
            len: items.len(),
            max,
        });
    }
    Ok(())
}

/// Refuse free text longer than `max` bytes.
pub(crate) fn check_text(field: &'static str, s: &str, max: usize) -> Result<(), ProtocolError> {
    if s.len() > max {
        return Err(ProtocolError::TextTooLong {
            field,
            len: s.len(),
            max,
        });
    }
    Ok(())
}
