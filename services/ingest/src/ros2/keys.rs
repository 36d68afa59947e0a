//! Where ROS 2 topics live in Zenoh: the two key layouts, and rmw_zenoh's attachment.
//!
//! - **rmw_zenoh** (ROS 2 nodes built with `RMW_IMPLEMENTATION=rmw_zenoh_cpp`):
//!   `<domain_id>/<fully qualified topic name, leading and trailing '/' stripped>/<DDS type
//!   name>/<type hash>`, e.g. `0/camera/front/image_raw/sensor_msgs::msg::dds_::Image_/RIHS01_…`
//!   (rmw_zenoh `docs/design.md`, "Topic and Service name mapping to Zenoh key expressions";
//!   `TopicInfo::TopicInfo` in `rmw_zenoh_cpp/src/detail/liveliness_utils.cpp`). The hash is
//!   `TypeHashNotSupported` on Humble and a `RIHS01_` hash from Iron on: the subscription
//!   takes any (`*`). With no configured type the type chunk is `*` too and the type is read
//!   from the key of each sample.
//! - **bridge** (`zenoh-bridge-ros2dds` in front of a DDS system): `[<namespace without leading
//!   '/'>/]<topic name without leading '/'>`, e.g. `bot1/camera/front/image_raw`
//!   (`ros2_name_to_key_expr` in `zenoh-plugin-ros2dds/src/ros2_utils.rs`). The type is not in
//!   the key: it is configured.
//!
//! Both carry the DDS sample as it is: CDR with its 4-byte encapsulation header.

use zenoh::key_expr::OwnedKeyExpr;

/// How ROS 2 topics are mapped to Zenoh key expressions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum KeyLayout {
    /// rmw_zenoh_cpp: `<domain_id>/<topic>/<type>/<hash>`.
    #[default]
    RmwZenoh,
    /// zenoh-bridge-ros2dds: `[<namespace>/]<topic>`.
    Bridge,
}

/// Why a topic name or namespace cannot be mapped to a key.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum TopicNameError {
    /// The name is not a fully qualified ROS 2 name.
    #[error("{name:?} is not a fully qualified ROS 2 name ({why})")]
    Invalid {
        /// The name as given.
        name: String,
        /// What is wrong with it.
        why: &'static str,
    },
}

/// Checks a fully qualified ROS 2 topic name (or a namespace, `allow_root` for `/`): a leading
/// `/`, tokens of `[A-Za-z0-9_]` not starting with a digit, no empty token, no trailing `/`
/// (the rules of the ROS 2 design article "Topic and Service name mapping to DDS"; `~` and
/// substitutions are expanded by ROS before a name reaches the wire, so they are refused here).
pub fn check_name(name: &str, allow_root: bool) -> Result<(), TopicNameError> {
    let bad = |why| Err(TopicNameError::Invalid { name: name.to_string(), why });
    let Some(rest) = name.strip_prefix('/') else { return bad("it must start with '/'") };
    if rest.is_empty() {
        return if allow_root { Ok(()) } else { bad("it is only '/'") };
    }
    for token in rest.split('/') {
        if token.is_empty() {
            return bad("empty token: '//' or a trailing '/'");
        }
        if token.starts_with(|c: char| c.is_ascii_digit()) {
            return bad("a token starts with a digit");
        }
        if !token.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
            return bad("only A-Z a-z 0-9 _ and '/' are allowed");
        }
    }
    Ok(())
}

/// The key expression a subscription to `topic` uses.
///
/// `dds_type` is the DDS form of the type (`sensor_msgs::msg::dds_::Image_`); `None` subscribes
/// to every type on the topic (rmw_zenoh only; the bridge's keys carry no type). `namespace`
/// is the bridge's `namespace` setting (`/` or empty: none) and is ignored by rmw_zenoh, whose
/// namespaces are part of the topic name.
pub fn subscription_key(
    layout: KeyLayout,
    domain_id: u32,
    namespace: &str,
    topic: &str,
    dds_type: Option<&str>,
) -> Result<OwnedKeyExpr, TopicNameError> {
    check_name(topic, false)?;
    let topic = topic.trim_matches('/');
    let key = match layout {
        KeyLayout::RmwZenoh => format!("{domain_id}/{topic}/{}/*", dds_type.unwrap_or("*")),
        KeyLayout::Bridge => match namespace.trim_matches('/') {
            "" => topic.to_string(),
            ns => format!("{ns}/{topic}"),
        },
    };
    OwnedKeyExpr::autocanonize(key.clone())
        .map_err(|_| TopicNameError::Invalid { name: key, why: "not a valid Zenoh key expression" })
}

/// The DDS type name in an rmw_zenoh key (`0/a/b/sensor_msgs::msg::dds_::Image_/RIHS01_…` gives
/// `sensor_msgs::msg::dds_::Image_`): the second-to-last chunk.
pub fn rmw_type_of(key: &str) -> Option<&str> {
    let mut chunks = key.rsplit('/');
    let _hash = chunks.next()?;
    chunks.next()
}

/// The attachment rmw_zenoh puts on every published sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RmwAttachment {
    /// The publisher's sequence number.
    pub sequence: i64,
    /// When the publisher sent it, ns since the UNIX epoch.
    pub source_timestamp_ns: i64,
}

/// Reads rmw_zenoh's attachment, in either of the encodings its releases used (both are
/// `zenoh-ext` serializations, so integers are little-endian and lengths LEB128):
///
/// ```text
/// current (rmw_zenoh docs/design.md, "Publishers"):
///   i64 sequence | i64 source_timestamp_ns | u8 gid length (16) | gid
/// earlier (attachment_helpers.cpp of the first Jazzy releases):
///   str "sequence_number" | i64 | str "source_timestamp" | i64 | str "source_gid" | len | gid
/// ```
///
/// `None` for anything else (the bridge sends no attachment).
pub fn parse_attachment(b: &[u8]) -> Option<RmwAttachment> {
    let i64_at = |at: usize| Some(i64::from_le_bytes(b.get(at..at + 8)?.try_into().ok()?));
    // The earlier form starts with the length of "sequence_number", 15.
    const KEYS: [&[u8]; 3] = [b"sequence_number", b"source_timestamp", b"source_gid"];
    if b.first() == Some(&(KEYS[0].len() as u8)) && b.get(1..16) == Some(KEYS[0]) {
        let mut at = 0;
        let field = |key: &[u8], at: &mut usize| -> Option<usize> {
            (b.get(*at)? == &(key.len() as u8) && b.get(*at + 1..*at + 1 + key.len())? == key).then_some(())?;
            *at += 1 + key.len();
            Some(*at)
        };
        let seq_at = field(KEYS[0], &mut at)?;
        at += 8;
        let ts_at = field(KEYS[1], &mut at)?;
        at += 8;
        field(KEYS[2], &mut at)?;
        let gid_len = *b.get(at)? as usize;
        (b.len() == at + 1 + gid_len).then_some(())?;
        return Some(RmwAttachment { sequence: i64_at(seq_at)?, source_timestamp_ns: i64_at(ts_at)? });
    }
    let gid_len = *b.get(16)? as usize;
    (b.len() == 17 + gid_len && gid_len > 0).then_some(())?;
    Some(RmwAttachment { sequence: i64_at(0)?, source_timestamp_ns: i64_at(8)? })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_of_both_layouts_follow_the_documented_examples() {
        // rmw_zenoh docs/design.md: `/chatter` in namespace `/robot1`, domain 0.
        let k = subscription_key(KeyLayout::RmwZenoh, 0, "", "/robot1/chatter", Some("std_msgs::msg::dds_::String_"))
            .unwrap();
        assert_eq!(k.as_str(), "0/robot1/chatter/std_msgs::msg::dds_::String_/*");
        let doc = "0/robot1/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18";
        assert!(k.intersects(zenoh::key_expr::keyexpr::new(doc).unwrap()));
        assert!(
            k.intersects(
                zenoh::key_expr::keyexpr::new("0/robot1/chatter/std_msgs::msg::dds_::String_/TypeHashNotSupported")
                    .unwrap()
            )
        );
        assert_eq!(rmw_type_of(doc), Some("std_msgs::msg::dds_::String_"));
        let any = subscription_key(KeyLayout::RmwZenoh, 2, "/ignored", "/cam/image", None).unwrap();
        assert_eq!(any.as_str(), "2/cam/image/*/*");
        assert!(
            !any.intersects(zenoh::key_expr::keyexpr::new("0/cam/image/sensor_msgs::msg::dds_::Image_/h").unwrap())
        );

        // zenoh-plugin-ros2dds ros2_name_to_key_expr: namespace "/" is none.
        let b = |ns| subscription_key(KeyLayout::Bridge, 0, ns, "/cam/image", None).unwrap().to_string();
        assert_eq!(b("/"), "cam/image");
        assert_eq!(b(""), "cam/image");
        assert_eq!(b("/bot1"), "bot1/cam/image");
    }

    #[test]
    fn names_that_are_not_fully_qualified_are_refused_with_the_reason() {
        for (name, why) in [
            ("cam/image", "start with '/'"),
            ("/cam//image", "empty token"),
            ("/cam/", "empty token"),
            ("/cam/1st", "digit"),
            ("/cam/im*ge", "only A-Z"),
            ("/", "only '/'"),
        ] {
            let e = check_name(name, false).unwrap_err().to_string();
            assert!(e.contains(why) && e.contains(name), "{name}: {e}");
        }
        assert!(check_name("/", true).is_ok());
        assert!(check_name("/robot_1/joint_states", false).is_ok());
    }

    #[test]
    fn both_attachment_encodings_are_read() {
        // Current: 8 + 8 + 1 + 16 bytes.
        let mut cur = Vec::new();
        cur.extend_from_slice(&7i64.to_le_bytes());
        cur.extend_from_slice(&1_700_000_000_123_456_789i64.to_le_bytes());
        cur.push(16);
        cur.extend_from_slice(&[0xab; 16]);
        assert_eq!(
            parse_attachment(&cur),
            Some(RmwAttachment { sequence: 7, source_timestamp_ns: 1_700_000_000_123_456_789 })
        );
        assert_eq!(parse_attachment(&cur[..32]), None, "a cut attachment is not read");

        // Earlier: named fields, here with Humble's 24-byte gid.
        let mut old = Vec::new();
        for (key, v) in [(&b"sequence_number"[..], 9i64), (&b"source_timestamp"[..], 42i64)] {
            old.push(key.len() as u8);
            old.extend_from_slice(key);
            old.extend_from_slice(&v.to_le_bytes());
        }
        old.push(10);
        old.extend_from_slice(b"source_gid");
        old.push(24);
        old.extend_from_slice(&[1; 24]);
        assert_eq!(parse_attachment(&old), Some(RmwAttachment { sequence: 9, source_timestamp_ns: 42 }));
        old.push(0);
        assert_eq!(parse_attachment(&old), None, "trailing bytes");
        assert_eq!(parse_attachment(b""), None);
    }
}
