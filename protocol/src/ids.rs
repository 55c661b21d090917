//! Validated identifiers. Both end up as one chunk of a Zenoh key expression,
//! so anything that could change the key's meaning (`/`, `*`, `$`, `?`, `#`, ...)
//! is refused when the id is made, and again when one is deserialized.

use std::fmt;

use serde::{Deserialize, Serialize};

use crate::error::{echo, ProtocolError};

/// Longest allowed id, in characters (all ASCII, so also bytes).
pub const MAX_ID_LEN: usize = 32;

/// Check the id rule: 1..=[`MAX_ID_LEN`] characters of `[A-Za-z0-9_-]`.
fn validate_id(what: &'static str, id: &str) -> Result<(), ProtocolError> {
    let reason = if id.is_empty() {
        "empty"
    } else if id.len() > MAX_ID_LEN {
        "longer than 32 characters"
    } else if !id
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
    {
        "only A-Z, a-z, 0-9, '_' and '-' are allowed"
    } else {
        return Ok(());
    };
    Err(ProtocolError::InvalidId {
        what,
        id: echo(id),
        reason,
    })
}

/// Define a validated string id type; the two ids share rules but must not be swappable.
macro_rules! id_type {
    ($(#[$doc:meta])* $name:ident, $what:literal) => {
        $(#[$doc])*
        #[derive(Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
        #[serde(try_from = "String", into = "String")]
        pub struct $name(String);

        impl $name {
            /// Validate and wrap an id: 1..=32 characters of `[A-Za-z0-9_-]`.
            pub fn new(id: impl Into<String>) -> Result<Self, ProtocolError> {
                let id = id.into();
                validate_id($what, &id)?;
                Ok(Self(id))
            }

            /// The id as a string slice.
            pub fn as_str(&self) -> &str {
                &self.0
            }
        }

        impl TryFrom<String> for $name {
            type Error = ProtocolError;
            fn try_from(id: String) -> Result<Self, ProtocolError> {
                Self::new(id)
            }
        }

        impl std::str::FromStr for $name {
            type Err = ProtocolError;
            fn from_str(id: &str) -> Result<Self, ProtocolError> {
                Self::new(id)
            }
        }

        impl From<$name> for String {
            fn from(id: $name) -> String {
                id.0
            }
        }

        impl AsRef<str> for $name {
            fn as_ref(&self) -> &str {
                &self.0
            }
        }

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(&self.0)
            }
        }

        impl fmt::Debug for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                write!(f, "{}({:?})", stringify!($name), self.0)
            }
        }
    };
}

id_type!(
    /// A drone's id, e.g. `m30t-07`. Part of the keys `wildfix/uav/<id>/...`.
    DroneId,
    "drone id"
);

id_type!(
    /// An edge worker's id, e.g. `edge-a1`. Part of the keys `wildfix/edge/<id>...`.
    WorkerId,
    "worker id"
);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accepts_valid_ids() {
        for id in ["a", "m30t-07", "DRONE_1", &"x".repeat(32)] {
            assert_eq!(DroneId::new(id).unwrap().as_str(), id);
            assert_eq!(WorkerId::new(id).unwrap().to_string(), id);
        }
    }

    #[test]
    fn rejects_invalid_ids() {
        let long = "x".repeat(33);
        for id in [
            "", "a/b", "*", "**", "a$b", "a?b", "a#b", "a b", "ä", "a.b", &long,
        ] {
            let err = DroneId::new(id).unwrap_err();
            assert!(
                matches!(
                    err,
                    ProtocolError::InvalidId {
                        what: "drone id",
                        ..
                    }
                ),
                "{id:?}: {err}"
            );
            assert!(WorkerId::new(id).is_err(), "{id:?}");
        }
    }

    #[test]
    fn deserializing_validates() {
        let bytes = postcard::to_allocvec("a/b").unwrap();
        assert!(postcard::from_bytes::<DroneId>(&bytes).is_err());
        let bytes = postcard::to_allocvec("ok-1").unwrap();
        assert_eq!(
            postcard::from_bytes::<DroneId>(&bytes).unwrap(),
            DroneId::new("ok-1").unwrap()
        );
    }
}
