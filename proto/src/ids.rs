//! Validated identifiers.
//!
//! Ids appear in Zenoh key expressions and in fixed-size shared-memory headers, so they are
//! restricted to 1..=[`MAX_ID_LEN`] characters from `[A-Za-z0-9_.-]`, never starting with `.`
//! or `-`. That keeps them free of the key-expression specials (`/ * $ # ? @`), safe as file
//! names, and short enough for a fixed slot. `FromStr`, `TryFrom<String>` and `Deserialize`
//! all validate.

use core::fmt;
use core::str::FromStr;

use serde::{Deserialize, Serialize};

/// Longest id, in bytes.
pub const MAX_ID_LEN: usize = 48;

/// Why a string is not a valid id.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum IdError {
    /// The id is empty.
    #[error("{kind} id is empty")]
    Empty {
        /// Which kind of id (robot, episode, ...).
        kind: &'static str,
    },
    /// The id is longer than [`MAX_ID_LEN`].
    #[error("{kind} id is {len} bytes long, the limit is {MAX_ID_LEN}")]
    TooLong {
        /// Which kind of id.
        kind: &'static str,
        /// Its length in bytes.
        len: usize,
    },
    /// The id holds a character outside `[A-Za-z0-9_.-]` or starts with `.`/`-`.
    #[error("{kind} id {id:?} has {ch:?} at byte {at}; allowed: A-Z a-z 0-9 _ . - (not leading . or -)")]
    BadChar {
        /// Which kind of id.
        kind: &'static str,
        /// The offending id (truncated to the limit).
        id: String,
        /// The offending character.
        ch: char,
        /// Its byte offset.
        at: usize,
    },
}

fn validate(kind: &'static str, s: &str) -> Result<(), IdError> {
    if s.is_empty() {
        return Err(IdError::Empty { kind });
    }
    if s.len() > MAX_ID_LEN {
        return Err(IdError::TooLong { kind, len: s.len() });
    }
    for (at, ch) in s.char_indices() {
        let ok = ch.is_ascii_alphanumeric() || ch == '_' || ((ch == '-' || ch == '.') && at > 0);
        if !ok {
            let id: String = s.chars().take(MAX_ID_LEN).collect();
            return Err(IdError::BadChar { kind, id, ch, at });
        }
    }
    Ok(())
}

macro_rules! id_type {
    ($(#[$doc:meta])* $name:ident, $kind:literal) => {
        $(#[$doc])*
        #[derive(Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
        #[serde(try_from = "String", into = "String")]
        pub struct $name(String);

        impl $name {
            /// Validates `s` and wraps it.
            pub fn new(s: impl Into<String>) -> Result<Self, IdError> {
                let s = s.into();
                validate($kind, &s)?;
                Ok(Self(s))
            }

            /// The id as a string slice.
            pub fn as_str(&self) -> &str {
                &self.0
            }
        }

        impl FromStr for $name {
            type Err = IdError;
            fn from_str(s: &str) -> Result<Self, IdError> {
                Self::new(s)
            }
        }

        impl TryFrom<String> for $name {
            type Error = IdError;
            fn try_from(s: String) -> Result<Self, IdError> {
                Self::new(s)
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
    /// One robot of a fleet, e.g. `wr1-07`.
    RobotId,
    "robot"
);
id_type!(
    /// One episode (trajectory) of a robot, e.g. `ep-000123`.
    EpisodeId,
    "episode"
);
id_type!(
    /// One camera view of a robot, e.g. `left-gripper-below`.
    CameraId,
    "camera"
);
id_type!(
    /// A fleet: the second segment of every key expression, e.g. `site-a`.
    FleetId,
    "fleet"
);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accepts_ordinary_ids() {
        for s in ["wr1-07", "a", "Robot_3.left", &"x".repeat(MAX_ID_LEN)] {
            assert!(RobotId::new(s).is_ok(), "{s}");
        }
    }

    #[test]
    fn rejects_key_expression_specials_and_bad_shapes() {
        for s in ["", "a/b", "*", "a*", "$x", "a b", "-lead", ".lead", "é", "a?", "a#", "@x"] {
            assert!(RobotId::new(s).is_err(), "{s:?} should be rejected");
        }
        assert!(matches!(RobotId::new("x".repeat(MAX_ID_LEN + 1)), Err(IdError::TooLong { len: 49, .. })));
    }

    #[test]
    fn deserialize_validates() {
        #[derive(Deserialize)]
        struct W {
            #[allow(dead_code)]
            robot: RobotId,
        }
        assert!(toml::from_str::<W>("robot = \"ok-1\"").is_ok());
        let err = toml::from_str::<W>("robot = \"no/slash\"").err().unwrap().to_string();
        assert!(err.contains("'/'"), "{err}");
    }
}
