//! Names and schemas of the episode format (version [`FORMAT_VERSION`]).
//!
//! See `docs/episode-format.md` for the full text a non-Rust writer follows.

/// Value of the `format_version` metadata key.
pub const FORMAT_VERSION: &str = "1";
/// Name of the MCAP metadata record holding [`crate::EpisodeMeta`].
pub const METADATA_NAME: &str = "wmwatch.episode";
/// MCAP profile written (readers accept any).
pub const PROFILE: &str = "wmwatch";
/// Topic prefix of camera channels: `/camera/<camera id>`.
pub const CAMERA_PREFIX: &str = "/camera/";
/// Topic of the proprioceptive state.
pub const STATE_TOPIC: &str = "/proprio";
/// Topic of the action.
pub const ACTION_TOPIC: &str = "/action";
/// Message encoding of every channel.
pub const MESSAGE_ENCODING: &str = "json";
/// Schema encoding of every channel.
pub const SCHEMA_ENCODING: &str = "jsonschema";
/// Schema name of compressed (PNG) camera images.
pub const COMPRESSED_IMAGE: &str = "foxglove.CompressedImage";
/// Schema name of raw (rgb8) camera images.
pub const RAW_IMAGE: &str = "foxglove.RawImage";
/// Schema name of the state messages.
pub const STATE_SCHEMA: &str = "wmwatch.Proprioception";
/// Schema name of the action messages.
pub const ACTION_SCHEMA: &str = "wmwatch.Action";

/// JSON schema of a Foxglove `time` (`{"sec", "nsec"}`), for the `timestamp` field of a schema.
pub const TIME: &str = r#"{"type":"object","properties":{"sec":{"type":"integer","minimum":0},"nsec":{"type":"integer","minimum":0,"maximum":999999999}}}"#;

/// JSON schema of `foxglove.CompressedImage` (as Foxglove defines it).
pub fn compressed_image_schema() -> String {
    format!(
        r#"{{"title":"foxglove.CompressedImage","description":"A compressed image","type":"object","properties":{{"timestamp":{TIME},"frame_id":{{"type":"string"}},"data":{{"type":"string","contentEncoding":"base64"}},"format":{{"type":"string"}}}}}}"#
    )
}

/// JSON schema of `foxglove.RawImage`.
pub fn raw_image_schema() -> String {
    format!(
        r#"{{"title":"foxglove.RawImage","description":"A raw image","type":"object","properties":{{"timestamp":{TIME},"frame_id":{{"type":"string"}},"width":{{"type":"integer","minimum":0}},"height":{{"type":"integer","minimum":0}},"encoding":{{"type":"string"}},"step":{{"type":"integer","minimum":0}},"data":{{"type":"string","contentEncoding":"base64"}}}}}}"#
    )
}

/// JSON schema of the state and action messages: a timestamp and a vector of numbers.
pub fn vector_schema(title: &str) -> String {
    format!(
        r#"{{"title":"{title}","type":"object","properties":{{"timestamp":{TIME},"values":{{"type":"array","items":{{"type":"number"}}}}}},"required":["values"]}}"#
    )
}

/// A Foxglove `time` (`{"sec", "nsec"}`) of `time_ns`, ns since the Unix epoch.
pub fn stamp(time_ns: u64) -> serde_json::Value {
    serde_json::json!({ "sec": time_ns / 1_000_000_000, "nsec": time_ns % 1_000_000_000 })
}
