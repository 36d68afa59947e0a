//! ROS 2 messages as serde structs, and their CDR decoding.
//!
//! The structs follow the `.msg` definitions field by field and in order (CDR has no field
//! names: the order *is* the format). `uint8[]` fields use `serde_bytes`, so an image's data is
//! read as one block rather than byte by byte.
//!
//! A serialized ROS 2 message (a rosbag2 MCAP message with encoding `cdr`, an `rmw_zenoh` or
//! `zenoh-bridge-ros2dds` sample) is a 4-byte encapsulation header followed by the CDR body:
//!
//! ```text
//! byte 0   1   2   3   4 ...
//!      00  01  00  00  body, little-endian (CDR_LE; what ROS 2 writes)
//!      00  00  00  00  body, big-endian (CDR_BE)
//! ```
//!
//! Bytes 2–3 are options; the body is aligned relative to byte 4. [`decode_cdr`] checks the
//! header, decodes with the `cdr` crate and refuses trailing bytes beyond the up-to-3 bytes of
//! end padding some writers add.

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

/// `builtin_interfaces/msg/Time`: seconds and nanoseconds since the epoch of the clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Time {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds, `0..1_000_000_000`.
    pub nanosec: u32,
}

impl Time {
    /// Nanoseconds since the epoch, or `None` for a negative time or `nanosec >= 1e9`.
    pub fn to_ns(self) -> Option<u64> {
        if self.sec < 0 || self.nanosec >= 1_000_000_000 {
            return None;
        }
        Some(self.sec as u64 * 1_000_000_000 + u64::from(self.nanosec))
    }

    /// The time `ns` nanoseconds after the epoch (seconds saturate at `i32::MAX`).
    pub fn from_ns(ns: u64) -> Self {
        let sec = (ns / 1_000_000_000).min(i32::MAX as u64) as i32;
        Self { sec, nanosec: (ns % 1_000_000_000) as u32 }
    }
}

/// `builtin_interfaces/msg/Duration`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Duration {
    /// Seconds (may be negative).
    pub sec: i32,
    /// Nanoseconds, `0..1_000_000_000`.
    pub nanosec: u32,
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Header {
    /// Acquisition time.
    pub stamp: Time,
    /// Coordinate frame.
    pub frame_id: String,
}

/// `sensor_msgs/msg/Image`: an uncompressed image, row by row.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Image {
    /// Stamp and frame.
    pub header: Header,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// Pixel encoding, e.g. `rgb8`, `bgr8`, `mono8` (`sensor_msgs/image_encodings.hpp`).
    pub encoding: String,
    /// Whether multi-byte pixel values are big-endian.
    pub is_bigendian: u8,
    /// Bytes per row (at least width × bytes per pixel; rows may be padded).
    pub step: u32,
    /// `step × height` bytes.
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

/// `sensor_msgs/msg/CompressedImage`.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct CompressedImage {
    /// Stamp and frame.
    pub header: Header,
    /// `jpeg`, `png`, or image_transport's `"<enc>; jpeg compressed <enc>"` form.
    pub format: String,
    /// The compressed file's bytes.
    #[serde(with = "serde_bytes")]
    pub data: Vec<u8>,
}

/// `sensor_msgs/msg/JointState`: per joint (by name) position, velocity and effort; any of
/// the three arrays may be empty.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct JointState {
    /// Stamp and frame.
    pub header: Header,
    /// Joint names.
    pub name: Vec<String>,
    /// Positions (rad or m).
    pub position: Vec<f64>,
    /// Velocities (rad/s or m/s).
    pub velocity: Vec<f64>,
    /// Efforts (N·m or N).
    pub effort: Vec<f64>,
}

/// `std_msgs/msg/MultiArrayDimension`.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct MultiArrayDimension {
    /// Label of the dimension.
    pub label: String,
    /// Size of the dimension.
    pub size: u32,
    /// Stride of the dimension.
    pub stride: u32,
}

/// `std_msgs/msg/MultiArrayLayout`.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct MultiArrayLayout {
    /// Dimensions.
    pub dim: Vec<MultiArrayDimension>,
    /// Padding elements at the front of `data`.
    pub data_offset: u32,
}

/// `std_msgs/msg/Float64MultiArray`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Float64MultiArray {
    /// Layout (wmwatch reads `data` flat).
    pub layout: MultiArrayLayout,
    /// The values.
    pub data: Vec<f64>,
}

/// `std_msgs/msg/Float32MultiArray`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Float32MultiArray {
    /// Layout (wmwatch reads `data` flat).
    pub layout: MultiArrayLayout,
    /// The values.
    pub data: Vec<f32>,
}

/// `trajectory_msgs/msg/JointTrajectoryPoint`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct JointTrajectoryPoint {
    /// Positions, one per joint name.
    pub positions: Vec<f64>,
    /// Velocities (may be empty).
    pub velocities: Vec<f64>,
    /// Accelerations (may be empty).
    pub accelerations: Vec<f64>,
    /// Efforts (may be empty).
    pub effort: Vec<f64>,
    /// When the point is to be reached, from the trajectory's start.
    pub time_from_start: Duration,
}

/// `trajectory_msgs/msg/JointTrajectory`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct JointTrajectory {
    /// Stamp and frame.
    pub header: Header,
    /// Joint names.
    pub joint_names: Vec<String>,
    /// The points; wmwatch reads the first as the commanded action.
    pub points: Vec<JointTrajectoryPoint>,
}

/// The message types wmwatch reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum MsgType {
    /// `sensor_msgs/msg/Image`.
    Image,
    /// `sensor_msgs/msg/CompressedImage`.
    CompressedImage,
    /// `sensor_msgs/msg/JointState`.
    JointState,
    /// `std_msgs/msg/Float64MultiArray`.
    Float64MultiArray,
    /// `std_msgs/msg/Float32MultiArray`.
    Float32MultiArray,
    /// `trajectory_msgs/msg/JointTrajectory`.
    JointTrajectory,
}

impl MsgType {
    /// Every type, in the order of the enum.
    pub const ALL: [MsgType; 6] = [
        MsgType::Image,
        MsgType::CompressedImage,
        MsgType::JointState,
        MsgType::Float64MultiArray,
        MsgType::Float32MultiArray,
        MsgType::JointTrajectory,
    ];

    /// The ROS 2 name, e.g. `sensor_msgs/msg/Image`.
    pub fn ros_name(self) -> &'static str {
        match self {
            MsgType::Image => "sensor_msgs/msg/Image",
            MsgType::CompressedImage => "sensor_msgs/msg/CompressedImage",
            MsgType::JointState => "sensor_msgs/msg/JointState",
            MsgType::Float64MultiArray => "std_msgs/msg/Float64MultiArray",
            MsgType::Float32MultiArray => "std_msgs/msg/Float32MultiArray",
            MsgType::JointTrajectory => "trajectory_msgs/msg/JointTrajectory",
        }
    }

    /// The DDS name, e.g. `sensor_msgs::msg::dds_::Image_` (what `rmw_zenoh` and
    /// `zenoh-bridge-ros2dds` carry).
    pub fn dds_name(self) -> String {
        let (pkg, name) = self.parts();
        format!("{pkg}::msg::dds_::{name}_")
    }

    fn parts(self) -> (&'static str, &'static str) {
        let n = self.ros_name();
        let (pkg, rest) = n.split_once("/msg/").expect("ROS names have /msg/");
        (pkg, rest)
    }

    /// Parses a type name in the ROS 2 form (`sensor_msgs/msg/Image`), the short form
    /// (`sensor_msgs/Image`) or the DDS form (`sensor_msgs::msg::dds_::Image_`); `None` for a
    /// type wmwatch does not read.
    pub fn from_ros_name(name: &str) -> Option<Self> {
        let name = name.trim();
        let (pkg, ty) = if let Some((pkg, rest)) = name.split_once("::msg::dds_::") {
            (pkg, rest.strip_suffix('_')?)
        } else if let Some((pkg, rest)) = name.split_once("/msg/") {
            (pkg, rest)
        } else {
            name.split_once('/')?
        };
        MsgType::ALL.into_iter().find(|t| t.parts() == (pkg, ty))
    }

    /// Whether the type is an image (`Image` or `CompressedImage`).
    pub fn is_image(self) -> bool {
        matches!(self, MsgType::Image | MsgType::CompressedImage)
    }
}

impl std::fmt::Display for MsgType {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.ros_name())
    }
}

/// Why a CDR payload did not decode.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CdrError {
    /// Shorter than the 4-byte encapsulation header.
    #[error("{len} bytes, shorter than the 4-byte CDR encapsulation header")]
    TooShort {
        /// Payload length.
        len: usize,
    },
    /// The encapsulation is not plain CDR (`00 00` big-endian or `00 01` little-endian).
    #[error("encapsulation {:02x} {:02x} is not CDR_BE (00 00) or CDR_LE (00 01)", id[0], id[1])]
    Encapsulation {
        /// The first two header bytes.
        id: [u8; 2],
    },
    /// The body ends early or holds an invalid value (e.g. a string that is not UTF-8).
    #[error("malformed CDR body: {source}")]
    Body {
        /// What the `cdr` crate reported.
        #[source]
        source: cdr::Error,
    },
    /// Bytes are left after the message (more than the up-to-3 bytes of end padding).
    #[error("{count} bytes left after the message")]
    TrailingBytes {
        /// How many.
        count: usize,
    },
}

/// Decodes one CDR-encapsulated message (header + body) as `T`.
pub fn decode_cdr<T: DeserializeOwned>(payload: &[u8]) -> Result<T, CdrError> {
    if payload.len() < 4 {
        return Err(CdrError::TooShort { len: payload.len() });
    }
    let id = [payload[0], payload[1]];
    if id != [0, 0] && id != [0, 1] {
        return Err(CdrError::Encapsulation { id });
    }
    let mut rest: &[u8] = payload;
    let value =
        cdr::deserialize_from::<_, T, _>(&mut rest, cdr::Infinite).map_err(|source| CdrError::Body { source })?;
    if rest.len() > 3 {
        return Err(CdrError::TrailingBytes { count: rest.len() });
    }
    Ok(value)
}

/// Encodes a message as little-endian CDR with its encapsulation header (`00 01 00 00`), as ROS
/// 2 does. For tests and for writers of CDR (e.g. a live publisher).
pub fn encode_cdr<T: Serialize>(msg: &T) -> Vec<u8> {
    cdr::serialize::<_, _, cdr::CdrLe>(msg, cdr::Infinite).expect("ROS message structs serialize to CDR")
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // tests fail loudly
    use super::*;

    /// A `sensor_msgs/msg/Image` laid out by hand from the CDR rules (little-endian, 4-byte
    /// header; alignment counted from byte 4): a 2×1 rgb8 image stamped 5 s + 7 ns, frame "f".
    fn image_bytes() -> Vec<u8> {
        let mut b = vec![0x00, 0x01, 0x00, 0x00];
        b.extend(5i32.to_le_bytes()); // stamp.sec
        b.extend(7u32.to_le_bytes()); // stamp.nanosec
        b.extend(2u32.to_le_bytes()); // frame_id length incl. NUL
        b.extend(b"f\0");
        b.extend([0, 0]); // pad to 4
        b.extend(1u32.to_le_bytes()); // height
        b.extend(2u32.to_le_bytes()); // width
        b.extend(5u32.to_le_bytes()); // "rgb8" + NUL
        b.extend(b"rgb8\0");
        b.push(0); // is_bigendian (uint8, no padding before)
        b.extend([0, 0]); // pad to 4 for step
        b.extend(6u32.to_le_bytes()); // step
        b.extend(6u32.to_le_bytes()); // data length
        b.extend([1, 2, 3, 4, 5, 6]);
        b
    }

    #[test]
    fn decodes_an_image_laid_out_by_hand() {
        let img: Image = decode_cdr(&image_bytes()).unwrap();
        assert_eq!(img.header.stamp, Time { sec: 5, nanosec: 7 });
        assert_eq!(img.header.stamp.to_ns(), Some(5_000_000_007));
        assert_eq!(img.header.frame_id, "f");
        assert_eq!((img.width, img.height, img.step), (2, 1, 6));
        assert_eq!(img.encoding, "rgb8");
        assert_eq!(img.data, [1, 2, 3, 4, 5, 6]);
        // And our encoder writes the same bytes.
        assert_eq!(encode_cdr(&img), image_bytes());
    }

    #[test]
    fn big_endian_decodes_too() {
        let mut b = vec![0x00, 0x00, 0x00, 0x00];
        b.extend(0u32.to_be_bytes()); // layout.dim: empty (body offset 0)
        b.extend(3u32.to_be_bytes()); // data_offset (4)
        b.extend(2u32.to_be_bytes()); // data length (8)
        b.extend([0, 0, 0, 0]); // pad to 16 for the first f64
        b.extend(1.5f64.to_be_bytes());
        b.extend((-2.0f64).to_be_bytes());
        let m: Float64MultiArray = decode_cdr(&b).unwrap();
        assert_eq!(m.layout.data_offset, 3);
        assert_eq!(m.data, [1.5, -2.0]);
    }

    #[test]
    fn refuses_bad_payloads() {
        let good = image_bytes();
        assert!(matches!(decode_cdr::<Image>(&good[..3]), Err(CdrError::TooShort { len: 3 })));
        let mut pl = good.clone();
        pl[1] = 3;
        assert!(matches!(decode_cdr::<Image>(&pl), Err(CdrError::Encapsulation { id: [0, 3] })));
        let e = decode_cdr::<Image>(&good[..good.len() - 2]).unwrap_err();
        assert!(matches!(e, CdrError::Body { .. }), "{e}");
        let mut long = good.clone();
        long.extend([0; 3]);
        decode_cdr::<Image>(&long).unwrap();
        long.push(0);
        assert!(matches!(decode_cdr::<Image>(&long), Err(CdrError::TrailingBytes { count: 4 })));
    }

    #[test]
    fn round_trips_every_type() {
        let h = Header { stamp: Time { sec: 1, nanosec: 2 }, frame_id: "base".into() };
        let js = JointState {
            header: h.clone(),
            name: vec!["a".into(), "bb".into()],
            position: vec![1.0, 2.0],
            velocity: vec![],
            effort: vec![0.5, 0.25],
        };
        assert_eq!(decode_cdr::<JointState>(&encode_cdr(&js)).unwrap(), js);
        let jt = JointTrajectory {
            header: h.clone(),
            joint_names: vec!["x".into()],
            points: vec![JointTrajectoryPoint {
                positions: vec![0.1],
                velocities: vec![0.2],
                time_from_start: Duration { sec: -1, nanosec: 3 },
                ..Default::default()
            }],
        };
        assert_eq!(decode_cdr::<JointTrajectory>(&encode_cdr(&jt)).unwrap(), jt);
        let fa = Float32MultiArray {
            layout: MultiArrayLayout {
                dim: vec![MultiArrayDimension { label: "x".into(), size: 2, stride: 2 }],
                data_offset: 0,
            },
            data: vec![1.0, f32::MIN_POSITIVE],
        };
        assert_eq!(decode_cdr::<Float32MultiArray>(&encode_cdr(&fa)).unwrap(), fa);
        let ci = CompressedImage { header: h, format: "png".into(), data: vec![9; 5] };
        assert_eq!(decode_cdr::<CompressedImage>(&encode_cdr(&ci)).unwrap(), ci);
    }

    #[test]
    fn type_names_in_every_form() {
        for t in MsgType::ALL {
            assert_eq!(MsgType::from_ros_name(t.ros_name()), Some(t));
            assert_eq!(MsgType::from_ros_name(&t.dds_name()), Some(t));
        }
        assert_eq!(MsgType::from_ros_name("sensor_msgs::msg::dds_::Image_"), Some(MsgType::Image));
        assert_eq!(MsgType::from_ros_name("sensor_msgs/JointState"), Some(MsgType::JointState));
        assert_eq!(MsgType::from_ros_name("sensor_msgs/msg/Imu"), None);
        assert_eq!(MsgType::from_ros_name("sensor_msgs::msg::dds_::Image"), None);
        assert_eq!(MsgType::from_ros_name("Image"), None);
    }

    #[test]
    fn time_conversions() {
        assert_eq!(Time { sec: -1, nanosec: 0 }.to_ns(), None);
        assert_eq!(Time { sec: 0, nanosec: 1_000_000_000 }.to_ns(), None);
        assert_eq!(Time::from_ns(3_000_000_004), Time { sec: 3, nanosec: 4 });
    }
}
