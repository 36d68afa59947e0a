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

            /// Checks that `s` is a valid id of this kind, without allocating.
            pub fn check(s: &str) -> Result<(), IdError> {
                validate($kind, s)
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
impl EpisodeId {
    /// `base` (a valid id, e.g. a robot's) cut short where needed so that `base` + `suffix`
    /// fits in [`MAX_ID_LEN`]: the suffix, which tells episodes apart, is always kept whole.
    pub fn suffixed(base: &str, suffix: &str) -> Result<Self, IdError> {
        let keep = base.len().min(MAX_ID_LEN.saturating_sub(suffix.len()));
        // Ids are ASCII (validated), so any byte index is a character boundary; an invalid
        // `base` is refused by `new` below, so cut on a boundary in any case.
        let cut = (0..=keep).rev().find(|&i| base.is_char_boundary(i)).unwrap_or(0);
        Self::new(format!("{}{suffix}", &base[..cut]))
    }
}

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

/// Words of a [`RobotKey`]: [`MAX_ID_LEN`] bytes as `u64`s.
const KEY_WORDS: usize = MAX_ID_LEN / 8;
const _: () = assert!(MAX_ID_LEN.is_multiple_of(8), "a RobotKey holds MAX_ID_LEN bytes in whole words");

/// A robot's identity as a plain value, for the per-robot state of the per-sample paths
/// (shared-memory receive, tokenizer, scorer, alerter): hashing and comparing it is a few
/// integer operations, and making it allocates nothing.
///
/// It holds the id's bytes zero-padded to [`MAX_ID_LEN`], read as big-endian words. A valid id
/// holds no zero byte, so the padding is unambiguous (`ab` and `ab\0` cannot both be ids), and
/// keys order as their ids' strings do. It is made only from a valid id ([`RobotKey::new`],
/// [`crate::shm::ShmId::robot_key`]); [`RobotKey::to_robot_id`] gives the id back, for the
/// messages and metric labels a service builds once per robot.
#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct RobotKey([u64; KEY_WORDS]);

impl RobotKey {
    /// The key of the robot id `unknown`, under which per-robot counts and metrics file
    /// samples whose robot id is invalid.
    pub const UNKNOWN: RobotKey = RobotKey::pack(b"unknown");

    /// The key of a robot id.
    pub fn new(id: &RobotId) -> Self {
        Self::pack(id.as_str().as_bytes())
    }

    /// Packs the bytes of a valid id (at most [`MAX_ID_LEN`], none zero; longer input is cut).
    pub(crate) const fn pack(bytes: &[u8]) -> Self {
        let mut words = [0u64; KEY_WORDS];
        let mut i = 0;
        while i < bytes.len() && i < MAX_ID_LEN {
            words[i / 8] |= (bytes[i] as u64) << (8 * (7 - i % 8));
            i += 1;
        }
        Self(words)
    }

    /// The id's bytes, zero-padded.
    fn padded(&self) -> [u8; MAX_ID_LEN] {
        let mut out = [0u8; MAX_ID_LEN];
        for (chunk, w) in out.chunks_exact_mut(8).zip(self.0) {
            chunk.copy_from_slice(&w.to_be_bytes());
        }
        out
    }

    /// The id's length in bytes.
    fn id_len(&self) -> usize {
        self.padded().iter().position(|&b| b == 0).unwrap_or(MAX_ID_LEN)
    }

    /// The robot id back (allocates: build it once per robot).
    pub fn to_robot_id(&self) -> RobotId {
        let padded = self.padded();
        // Every byte is ASCII (the key was made from a valid id), so each is one char.
        RobotId(padded[..self.id_len()].iter().map(|&b| char::from(b)).collect())
    }
}

impl From<&RobotId> for RobotKey {
    fn from(id: &RobotId) -> Self {
        Self::new(id)
    }
}

impl fmt::Display for RobotKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let padded = self.padded();
        padded[..self.id_len()].iter().try_for_each(|&b| fmt::Write::write_char(f, char::from(b)))
    }
}

impl fmt::Debug for RobotKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "RobotKey(\"{self}\")")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_suffixed_episode_id_keeps_its_suffix_whole() {
        assert_eq!(EpisodeId::suffixed("arm-0", "-cam0001").unwrap().as_str(), "arm-0-cam0001");
        let long = "r".repeat(MAX_ID_LEN);
        let id = EpisodeId::suffixed(&long, "-ep000007").unwrap();
        assert_eq!((id.as_str().len(), id.as_str().ends_with("-ep000007")), (MAX_ID_LEN, true));
        assert!(EpisodeId::suffixed("arm", "/x").is_err(), "the suffix is checked too");
    }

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
    fn check_is_new_without_the_allocation() {
        for s in ["wr1-07", "", "a/b", "-lead", &"x".repeat(MAX_ID_LEN + 1)] {
            assert_eq!(RobotId::check(s), RobotId::new(s).map(|_| ()), "{s:?}");
        }
    }

    #[test]
    fn robot_keys_of_ids_sharing_a_prefix_stay_apart() {
        let key = |s: &str| RobotKey::new(&RobotId::new(s).unwrap());
        let (a, ab, a0) = (key("bot"), key("bot-1"), key("bot-10"));
        assert!(a != ab && ab != a0 && a != a0);
        // Ids of 8 and 9 bytes: the second word tells them apart.
        assert_ne!(key("abcdefgh"), key("abcdefgh1"));
        let mut set = std::collections::HashSet::new();
        assert!(set.insert(a) && set.insert(ab) && set.insert(a0) && !set.insert(key("bot")));
        assert_eq!((a.id_len(), ab.id_len(), a0.id_len()), (3, 5, 6));
        assert_eq!(ab.to_robot_id().as_str(), "bot-1");
    }

    #[test]
    fn robot_keys_order_as_their_ids() {
        let ids = ["b", "a", "a-1", "a.", "Z", "a_b", "ab", &"z".repeat(MAX_ID_LEN), "a0", "a9z", "abcdefghi"];
        let mut by_string: Vec<RobotId> = ids.iter().map(|s| RobotId::new(*s).unwrap()).collect();
        let mut by_key: Vec<RobotKey> = by_string.iter().map(RobotKey::new).collect();
        by_string.sort();
        by_key.sort();
        let back: Vec<RobotId> = by_key.iter().map(RobotKey::to_robot_id).collect();
        assert_eq!(back, by_string);
    }

    #[test]
    fn a_robot_key_of_the_longest_id_round_trips() {
        let long = "L".repeat(MAX_ID_LEN - 1) + "9";
        let id = RobotId::new(long.as_str()).unwrap();
        let key = RobotKey::new(&id);
        assert_eq!(key.id_len(), MAX_ID_LEN);
        assert_eq!(key.to_robot_id(), id);
        assert_eq!(key.to_string(), long);
        assert_eq!(format!("{:?}", RobotKey::new(&RobotId::new("r1").unwrap())), "RobotKey(\"r1\")");
        assert_eq!(RobotKey::UNKNOWN, RobotKey::new(&RobotId::new("unknown").unwrap()));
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
