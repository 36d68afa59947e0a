//! The one codec entry point for Zenoh messages.
//!
//! Every message is an 8-byte envelope followed by a body:
//!
//! ```text
//! offset  size  field
//! 0       4     magic, ASCII "WMWT" (0x57 0x4D 0x57 0x54)
//! 4       1     wire version, currently 1 (WIRE_VERSION)
//! 5       1     message kind (MessageKind as u8: 1 = Frame, 2 = StreamStatus, ...)
//! 6       2     reserved, must be 0
//! 8       ..    body: the message's fields in declaration order, encoded as below
//! ```
//!
//! Body encoding (bincode 2, `standard()` with fixed-width little-endian integers):
//! `u8/u16/u32/u64/i*` little-endian at their width; `f32`/`f64` IEEE-754 little-endian;
//! `bool` one byte 0 or 1; `String` and byte strings a `u64` length then the bytes (UTF-8 for
//! strings); `Vec<T>` a `u64` count then the elements; `Option<T>` one byte 0 (None) or 1 then
//! the value; enums a `u32` variant index then the variant's fields; structs their fields in
//! order, with no padding. Ids are strings.
//!
//! Decoding is strict: a wrong magic, an unknown version, another kind than asked for, a
//! non-zero reserved field, a body that does not parse, bytes left over after the body, and a
//! message whose sizes break its limits ([`WireMessage::validate`]) are all errors.
//!
//! This file is the only one that names bincode: moving to another serde format changes it alone.

use serde::Serialize;
use serde::de::DeserializeOwned;

use crate::messages::{MessageKind, ValidationError, WireMessage};

/// Current wire version written into every envelope.
pub const WIRE_VERSION: u8 = 1;
/// Envelope magic.
pub const MAGIC: [u8; 4] = *b"WMWT";
/// Envelope length in bytes.
pub const ENVELOPE_LEN: usize = 8;
/// Largest body the decoder will allocate for (64 MiB: 8 full-HD views fit).
pub const MAX_BODY_LEN: usize = 64 << 20;

fn config() -> impl bincode::config::Config {
    bincode::config::standard().with_little_endian().with_fixed_int_encoding().with_limit::<MAX_BODY_LEN>()
}

/// Why a message could not be encoded.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EncodeError {
    /// The message breaks its own limits; it would be refused by every decoder.
    #[error("refusing to encode an invalid {kind:?} message: {source}")]
    Invalid {
        /// The message kind.
        kind: MessageKind,
        /// What is wrong.
        source: ValidationError,
    },
    /// The serializer failed (e.g. the body exceeds [`MAX_BODY_LEN`]).
    #[error("encoding a {kind:?} message failed: {source}")]
    Body {
        /// The message kind.
        kind: MessageKind,
        /// The serializer's error.
        source: bincode::error::EncodeError,
    },
}

/// Why bytes could not be decoded into a message.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DecodeError {
    /// Fewer bytes than the envelope.
    #[error("message is {len} bytes, shorter than the {ENVELOPE_LEN}-byte envelope")]
    TooShort {
        /// Bytes received.
        len: usize,
    },
    /// The first four bytes are not `WMWT`.
    #[error("bad magic {found:02x?}, expected \"WMWT\"")]
    BadMagic {
        /// The bytes found.
        found: [u8; 4],
    },
    /// A wire version this build does not read.
    #[error("unsupported wire version {found}, this build reads {WIRE_VERSION}")]
    UnsupportedVersion {
        /// The version found.
        found: u8,
    },
    /// Another message kind than the one asked for.
    #[error("expected a {expected:?} message, found kind byte {found}")]
    WrongKind {
        /// The kind asked for.
        expected: MessageKind,
        /// The kind byte found.
        found: u8,
    },
    /// The reserved envelope bytes are not zero.
    #[error("reserved envelope bytes are {found:02x?}, must be zero")]
    Reserved {
        /// The bytes found.
        found: [u8; 2],
    },
    /// The body does not parse as the message.
    #[error("malformed {kind:?} body: {source}")]
    Body {
        /// The kind being decoded.
        kind: MessageKind,
        /// The deserializer's error.
        source: bincode::error::DecodeError,
    },
    /// Bytes remain after the body.
    #[error("{count} trailing bytes after the {kind:?} body")]
    TrailingBytes {
        /// The kind decoded.
        kind: MessageKind,
        /// Bytes left over.
        count: usize,
    },
    /// The body parsed but breaks the message's limits.
    #[error("invalid {kind:?} message: {source}")]
    Invalid {
        /// The kind decoded.
        kind: MessageKind,
        /// What is wrong.
        source: ValidationError,
    },
}

impl DecodeError {
    /// A short label for the `reason` of dropped-message counters.
    pub fn reason(&self) -> &'static str {
        match self {
            DecodeError::TooShort { .. } => "too_short",
            DecodeError::BadMagic { .. } => "bad_magic",
            DecodeError::UnsupportedVersion { .. } => "unsupported_version",
            DecodeError::WrongKind { .. } => "wrong_kind",
            DecodeError::Reserved { .. } => "reserved",
            DecodeError::Body { .. } => "malformed_body",
            DecodeError::TrailingBytes { .. } => "trailing_bytes",
            DecodeError::Invalid { .. } => "invalid",
        }
    }
}

/// Encodes a message: envelope, then body.
pub fn encode<M: WireMessage + Serialize>(msg: &M) -> Result<Vec<u8>, EncodeError> {
    msg.validate().map_err(|source| EncodeError::Invalid { kind: M::KIND, source })?;
    let mut out = Vec::with_capacity(ENVELOPE_LEN + msg.size_hint());
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&[WIRE_VERSION, M::KIND as u8, 0, 0]);
    bincode::serde::encode_into_std_write(msg, &mut out, config())
        .map_err(|source| EncodeError::Body { kind: M::KIND, source })?;
    Ok(out)
}

/// Decodes a message of type `M`, strictly (see the module documentation).
pub fn decode<M: WireMessage + DeserializeOwned>(bytes: &[u8]) -> Result<M, DecodeError> {
    let kind = M::KIND;
    if bytes.len() < ENVELOPE_LEN {
        return Err(DecodeError::TooShort { len: bytes.len() });
    }
    let magic: [u8; 4] = bytes[0..4].try_into().expect("4 bytes");
    if magic != MAGIC {
        return Err(DecodeError::BadMagic { found: magic });
    }
    if bytes[4] != WIRE_VERSION {
        return Err(DecodeError::UnsupportedVersion { found: bytes[4] });
    }
    if bytes[5] != kind as u8 {
        return Err(DecodeError::WrongKind { expected: kind, found: bytes[5] });
    }
    if bytes[6..8] != [0, 0] {
        return Err(DecodeError::Reserved { found: [bytes[6], bytes[7]] });
    }
    let body = &bytes[ENVELOPE_LEN..];
    let (msg, read): (M, usize) =
        bincode::serde::decode_from_slice(body, config()).map_err(|source| DecodeError::Body { kind, source })?;
    if read != body.len() {
        return Err(DecodeError::TrailingBytes { kind, count: body.len() - read });
    }
    msg.validate().map_err(|source| DecodeError::Invalid { kind, source })?;
    Ok(msg)
}

/// Reads the kind byte of an envelope without decoding the body (for routing).
pub fn peek_kind(bytes: &[u8]) -> Option<u8> {
    (bytes.len() >= ENVELOPE_LEN && bytes[0..4] == MAGIC).then(|| bytes[5])
}
