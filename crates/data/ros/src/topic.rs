//! One topic's messages into wmwatch samples: a camera topic into RGB frames at the target
//! size, a numeric topic into an `f32` vector.
//!
//! A [`TopicDecoder`] is built once per topic from what the user asked (a camera size or a
//! [`VectorSpec`]) and the topic's ROS type name, and then decodes each CDR payload. It counts
//! the messages it is given, so every error names the topic and the message's index on it.

use crate::image::{ImageError, ImageSize, compressed_to_rgb, raw_to_rgb, resize_area};
use crate::msg::{
    CdrError, CompressedImage, Float32MultiArray, Float64MultiArray, Image, JointState, JointTrajectory, MsgType, Time,
    decode_cdr,
};
use crate::vector::{Numeric, SpecError, VectorError, VectorPicker, VectorSpec};

/// What one message gave.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// The header stamp in ns since the epoch, for types with a header (all but the
    /// `*MultiArray` types).
    pub stamp_ns: Option<u64>,
    /// The frame or the vector.
    pub value: SampleValue,
}

/// A sample's content.
#[derive(Debug, Clone, PartialEq)]
pub enum SampleValue {
    /// RGB8, HWC, at the decoder's target size.
    Rgb(Vec<u8>),
    /// The vector the spec asks for.
    Vector(Vec<f32>),
}

/// A camera topic whose images are not all the size of its first.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ResolutionChange {
    /// (width, height) of the topic's first image.
    pub first: (u32, u32),
    /// Index of the first message at another size.
    pub index: u64,
    /// Its (width, height).
    pub to: (u32, u32),
    /// Messages at another size than the first.
    pub messages: u64,
}

/// Why a decoder cannot be built for a topic.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum TopicError {
    /// The topic's type is not one wmwatch reads.
    #[error("topic {topic}: message type {ros_type:?} is not one wmwatch reads ({expected})")]
    UnknownType {
        /// The topic.
        topic: String,
        /// Its type name.
        ros_type: String,
        /// What would do.
        expected: &'static str,
    },
    /// A camera topic whose type is not an image, or a vector topic whose type is.
    #[error("topic {topic}: {msg_type} cannot be used as {role}")]
    WrongRole {
        /// The topic.
        topic: String,
        /// Its type.
        msg_type: MsgType,
        /// `a camera` or `a numeric vector`.
        role: &'static str,
    },
    /// The vector spec does not fit the type.
    #[error("topic {topic}: {source}")]
    Spec {
        /// The topic.
        topic: String,
        /// The spec problem.
        source: SpecError,
    },
}

/// What is wrong with one message.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DecodeErrorKind {
    /// The CDR payload did not decode as the topic's type (malformed CDR).
    #[error("malformed CDR for {msg_type}: {source}")]
    Cdr {
        /// The type it was decoded as.
        msg_type: MsgType,
        /// Why.
        source: CdrError,
    },
    /// The image could not be converted (unknown encoding, bad geometry, bad JPEG/PNG).
    #[error(transparent)]
    Image(#[from] ImageError),
    /// The vector could not be read (missing joint, short array, NaN).
    #[error(transparent)]
    Vector(#[from] VectorError),
    /// The header stamp is negative or its nanoseconds are out of range.
    #[error("header stamp {sec} s {nanosec} ns is not a time after the epoch")]
    Stamp {
        /// Seconds.
        sec: i32,
        /// Nanoseconds.
        nanosec: u32,
    },
}

impl DecodeErrorKind {
    /// A short label for counting skips: `malformed_cdr`, `unknown_encoding`, `bad_image`,
    /// `bad_vector`, `bad_stamp`.
    pub fn reason(&self) -> &'static str {
        match self {
            DecodeErrorKind::Cdr { .. } => "malformed_cdr",
            DecodeErrorKind::Image(ImageError::UnknownEncoding { .. } | ImageError::UnknownFormat { .. }) => {
                "unknown_encoding"
            }
            DecodeErrorKind::Image(_) => "bad_image",
            DecodeErrorKind::Vector(_) => "bad_vector",
            DecodeErrorKind::Stamp { .. } => "bad_stamp",
        }
    }
}

/// One message could not be decoded: names the topic and the message's index on it.
#[derive(Debug, thiserror::Error)]
#[error("topic {topic}, message {index}: {kind}")]
pub struct DecodeError {
    /// The topic.
    pub topic: String,
    /// 0-based index of the message among the ones this decoder was given (for a bag: the
    /// message's index on its topic, in file order).
    pub index: u64,
    /// What is wrong.
    pub kind: DecodeErrorKind,
}

fn stamp_ns(t: Time) -> Result<u64, DecodeErrorKind> {
    t.to_ns().ok_or(DecodeErrorKind::Stamp { sec: t.sec, nanosec: t.nanosec })
}

#[derive(Debug, Clone)]
enum Role {
    Camera(ImageSize),
    Vector(VectorPicker),
}

/// Decodes one topic's CDR payloads into [`Sample`]s.
#[derive(Debug, Clone)]
pub struct TopicDecoder {
    topic: String,
    msg_type: MsgType,
    role: Role,
    next_index: u64,
    /// (width, height) of the first image decoded (cameras).
    first_size: Option<(u32, u32)>,
    /// Images at another size than the first (cameras).
    resolution_change: Option<ResolutionChange>,
}

fn parse_type(topic: &str, ros_type: &str, expected: &'static str) -> Result<MsgType, TopicError> {
    MsgType::from_ros_name(ros_type).ok_or_else(|| TopicError::UnknownType {
        topic: topic.into(),
        ros_type: ros_type.into(),
        expected,
    })
}

impl TopicDecoder {
    /// A camera topic (`sensor_msgs/msg/Image` or `CompressedImage`, in the ROS or DDS type
    /// name form), resized to `size`.
    pub fn camera(topic: &str, ros_type: &str, size: ImageSize) -> Result<Self, TopicError> {
        let expected = "sensor_msgs/msg/Image or sensor_msgs/msg/CompressedImage";
        let msg_type = parse_type(topic, ros_type, expected)?;
        if !msg_type.is_image() {
            return Err(TopicError::WrongRole { topic: topic.into(), msg_type, role: "a camera" });
        }
        Ok(Self {
            topic: topic.into(),
            msg_type,
            role: Role::Camera(size),
            next_index: 0,
            first_size: None,
            resolution_change: None,
        })
    }

    /// A numeric topic read as `spec` says (`spec.topic` names the topic).
    pub fn vector(spec: &VectorSpec, ros_type: &str) -> Result<Self, TopicError> {
        let expected = "sensor_msgs/msg/JointState, std_msgs/msg/Float64MultiArray, \
                        std_msgs/msg/Float32MultiArray or trajectory_msgs/msg/JointTrajectory";
        let msg_type = parse_type(&spec.topic, ros_type, expected)?;
        if msg_type.is_image() {
            return Err(TopicError::WrongRole { topic: spec.topic.clone(), msg_type, role: "a numeric vector" });
        }
        let picker = VectorPicker::new(spec, msg_type)
            .map_err(|source| TopicError::Spec { topic: spec.topic.clone(), source })?;
        Ok(Self {
            topic: spec.topic.clone(),
            msg_type,
            role: Role::Vector(picker),
            next_index: 0,
            first_size: None,
            resolution_change: None,
        })
    }

    /// The topic.
    pub fn topic(&self) -> &str {
        &self.topic
    }

    /// The message type.
    pub fn msg_type(&self) -> MsgType {
        self.msg_type
    }

    /// Messages given to [`TopicDecoder::decode`] so far.
    pub fn messages(&self) -> u64 {
        self.next_index
    }

    /// For a camera: whether some image decoded so far had another size than the topic's first
    /// (each is still resized to the target size).
    pub fn resolution_change(&self) -> Option<&ResolutionChange> {
        self.resolution_change.as_ref()
    }

    /// The length of a sample's value: `W×H×3` for a camera, the vector length for a vector
    /// topic once known (before the first message when the spec lists every element).
    pub fn dim(&self) -> Option<usize> {
        match &self.role {
            Role::Camera(size) => Some(size.rgb_len()),
            Role::Vector(p) => p.dim(),
        }
    }

    /// Decodes the next message of the topic (a CDR payload with its 4-byte header).
    pub fn decode(&mut self, payload: &[u8]) -> Result<Sample, DecodeError> {
        let index = self.next_index;
        self.next_index += 1;
        self.decode_inner(payload).map_err(|kind| DecodeError { topic: self.topic.clone(), index, kind })
    }

    fn decode_inner(&mut self, payload: &[u8]) -> Result<Sample, DecodeErrorKind> {
        let msg_type = self.msg_type;
        let cdr = |source| DecodeErrorKind::Cdr { msg_type, source };
        match &mut self.role {
            Role::Camera(size) => {
                let (stamp, rgb) = match msg_type {
                    MsgType::Image => {
                        let m: Image = decode_cdr(payload).map_err(cdr)?;
                        (m.header.stamp, raw_to_rgb(&m)?)
                    }
                    _ => {
                        let m: CompressedImage = decode_cdr(payload).map_err(cdr)?;
                        (m.header.stamp, compressed_to_rgb(&m)?)
                    }
                };
                let stamp_ns = stamp_ns(stamp)?;
                let value = SampleValue::Rgb(resize_area(&rgb, *size));
                let now = (rgb.width, rgb.height);
                let first = *self.first_size.get_or_insert(now);
                if now != first {
                    let index = self.next_index - 1;
                    self.resolution_change
                        .get_or_insert(ResolutionChange { first, index, to: now, messages: 0 })
                        .messages += 1;
                }
                Ok(Sample { stamp_ns: Some(stamp_ns), value })
            }
            Role::Vector(picker) => {
                let (stamp_ns, v) = decode_vector(picker, payload)?;
                Ok(Sample { stamp_ns, value: SampleValue::Vector(v) })
            }
        }
    }
}

/// Decodes a numeric CDR payload as `picker`'s type and reads the vector it asks for.
fn decode_vector(picker: &mut VectorPicker, payload: &[u8]) -> Result<(Option<u64>, Vec<f32>), DecodeErrorKind> {
    let msg_type = picker.msg_type();
    let cdr = |source| DecodeErrorKind::Cdr { msg_type, source };
    let (stamp, values) = match msg_type {
        MsgType::JointState => {
            let m: JointState = decode_cdr(payload).map_err(cdr)?;
            let stamp = stamp_ns(m.header.stamp)?;
            let v = picker.pick(&Numeric::Joints {
                names: &m.name,
                arrays: &|f: &str| match f {
                    "position" => &m.position,
                    "velocity" => &m.velocity,
                    _ => &m.effort,
                },
            })?;
            (Some(stamp), v)
        }
        MsgType::JointTrajectory => {
            let m: JointTrajectory = decode_cdr(payload).map_err(cdr)?;
            let stamp = stamp_ns(m.header.stamp)?;
            let p = m.points.first().ok_or(VectorError::NoPoints)?;
            let v = picker.pick(&Numeric::Joints {
                names: &m.joint_names,
                arrays: &|f: &str| match f {
                    "positions" => &p.positions,
                    "velocities" => &p.velocities,
                    "accelerations" => &p.accelerations,
                    _ => &p.effort,
                },
            })?;
            (Some(stamp), v)
        }
        MsgType::Float64MultiArray => {
            let m: Float64MultiArray = decode_cdr(payload).map_err(cdr)?;
            (None, picker.pick(&Numeric::Array(&m.data))?)
        }
        MsgType::Float32MultiArray => {
            let m: Float32MultiArray = decode_cdr(payload).map_err(cdr)?;
            let data: Vec<f64> = m.data.iter().map(|&x| f64::from(x)).collect();
            (None, picker.pick(&Numeric::Array(&data))?)
        }
        MsgType::Image | MsgType::CompressedImage => unreachable!("refused in VectorPicker::new"),
    };
    Ok((stamp, values))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)] // tests fail loudly
    use super::*;
    use crate::msg::{Header, JointTrajectoryPoint, encode_cdr};

    fn spec(s: &str) -> VectorSpec {
        s.parse().unwrap()
    }

    fn rgb8(stamp_ns: u64, w: u32, h: u32, px: [u8; 3]) -> Vec<u8> {
        encode_cdr(&Image {
            header: Header { stamp: Time::from_ns(stamp_ns), frame_id: "cam".into() },
            width: w,
            height: h,
            encoding: "rgb8".into(),
            is_bigendian: 0,
            step: w * 3,
            data: px.repeat((w * h) as usize),
        })
    }

    #[test]
    fn camera_topics_decode_and_resize() {
        let size = ImageSize { width: 2, height: 2 };
        let mut d = TopicDecoder::camera("/cam", "sensor_msgs::msg::dds_::Image_", size).unwrap();
        let s = d.decode(&rgb8(1_500_000_000, 8, 6, [10, 20, 30])).unwrap();
        assert_eq!(s.stamp_ns, Some(1_500_000_000));
        assert_eq!(s.value, SampleValue::Rgb([10, 20, 30].repeat(4)));
        assert_eq!(d.dim(), Some(12));
    }

    #[test]
    fn camera_size_changes_are_counted_from_the_first_image() {
        let size = ImageSize { width: 2, height: 2 };
        let mut d = TopicDecoder::camera("/cam", "sensor_msgs/msg/Image", size).unwrap();
        for (w, h) in [(8, 6), (8, 6), (4, 4), (8, 6), (2, 2)] {
            let s = d.decode(&rgb8(1, w, h, [10, 20, 30])).unwrap();
            assert_eq!(s.value, SampleValue::Rgb([10, 20, 30].repeat(4)), "resized all the same");
        }
        let c = d.resolution_change().unwrap();
        assert_eq!((c.first, c.index, c.to, c.messages), ((8, 6), 2, (4, 4), 2));
    }

    #[test]
    fn errors_name_topic_and_index() {
        let size = ImageSize { width: 2, height: 2 };
        let mut d = TopicDecoder::camera("/cam", "sensor_msgs/msg/Image", size).unwrap();
        d.decode(&rgb8(0, 2, 2, [0; 3])).unwrap();
        let good = rgb8(0, 2, 2, [0; 3]);
        let e = d.decode(&good[..good.len() - 5]).unwrap_err();
        assert_eq!((e.topic.as_str(), e.index, e.kind.reason()), ("/cam", 1, "malformed_cdr"));
        assert!(e.to_string().starts_with("topic /cam, message 1: malformed CDR for sensor_msgs/msg/Image"), "{e}");
        let mut img: Image = decode_cdr(&good).unwrap();
        img.encoding = "16UC1".into();
        let e = d.decode(&encode_cdr(&img)).unwrap_err();
        assert_eq!((e.index, e.kind.reason()), (2, "unknown_encoding"));
        assert!(e.to_string().contains("unknown image encoding \"16UC1\""), "{e}");
    }

    #[test]
    fn roles_and_types_are_checked() {
        let size = ImageSize { width: 2, height: 2 };
        let e = TopicDecoder::camera("/j", "sensor_msgs/msg/JointState", size).unwrap_err();
        assert!(matches!(e, TopicError::WrongRole { .. }), "{e}");
        let e = TopicDecoder::camera("/c", "sensor_msgs/msg/PointCloud2", size).unwrap_err();
        assert!(e.to_string().contains("\"sensor_msgs/msg/PointCloud2\" is not one wmwatch reads"), "{e}");
        let spec: VectorSpec = "/a:data".parse().unwrap();
        let e = TopicDecoder::vector(&spec, "geometry_msgs/msg/Twist").unwrap_err();
        assert!(matches!(e, TopicError::UnknownType { .. }), "{e}");
        let spec: VectorSpec = "/j:position[b]".parse().unwrap();
        let mut d = TopicDecoder::vector(&spec, "sensor_msgs/msg/JointState").unwrap();
        let js = JointState {
            header: Header { stamp: Time { sec: 1, nanosec: 0 }, frame_id: String::new() },
            name: vec!["a".into(), "b".into()],
            position: vec![0.5, 0.25],
            ..Default::default()
        };
        let s = d.decode(&encode_cdr(&js)).unwrap();
        assert_eq!(s, Sample { stamp_ns: Some(1_000_000_000), value: SampleValue::Vector(vec![0.25]) });
    }

    fn joints(names: &[&str], position: Vec<f64>, velocity: Vec<f64>) -> Vec<u8> {
        encode_cdr(&JointState {
            header: Header { stamp: Time { sec: 2, nanosec: 5 }, frame_id: String::new() },
            name: names.iter().map(|s| s.to_string()).collect(),
            position,
            velocity,
            effort: vec![],
        })
    }

    #[test]
    fn joints_are_picked_by_name_in_the_asked_order() {
        let mut p = VectorPicker::new(&spec("/j:position[c,a],velocity[a]"), MsgType::JointState).unwrap();
        let (stamp, v) =
            decode_vector(&mut p, &joints(&["a", "b", "c"], vec![1.0, 2.0, 3.0], vec![10.0, 20.0, 30.0])).unwrap();
        assert_eq!(stamp, Some(2_000_000_005));
        assert_eq!(v, [3.0, 1.0, 10.0]);
        // Another order in the next message: still by name.
        let (_, v) =
            decode_vector(&mut p, &joints(&["c", "a", "b"], vec![3.5, 1.5, 2.5], vec![0.0, 11.0, 0.0])).unwrap();
        assert_eq!(v, [3.5, 1.5, 11.0]);
        let e = decode_vector(&mut p, &joints(&["a", "b"], vec![1.0, 2.0], vec![1.0, 2.0])).unwrap_err();
        assert!(e.to_string().contains("joint \"c\" is not in the message"), "{e}");
        let e = decode_vector(&mut p, &joints(&["a", "b", "c"], vec![1.0, 2.0, 3.0], vec![])).unwrap_err();
        assert!(e.to_string().contains("velocity has 0 elements, 3 needed"), "{e}");
        let e = decode_vector(&mut p, &joints(&["a", "b", "c"], vec![1.0, 2.0, f64::NAN], vec![1.0; 3])).unwrap_err();
        assert!(e.to_string().contains("position[2] is NaN"), "{e}");
    }

    #[test]
    fn all_joints_follow_the_first_message() {
        let mut p = VectorPicker::new(&spec("/j"), MsgType::JointState).unwrap();
        let (_, v) = decode_vector(&mut p, &joints(&["b", "a"], vec![2.0, 1.0], vec![])).unwrap();
        assert_eq!(v, [2.0, 1.0]);
        assert_eq!(p.dim(), Some(2));
        let (_, v) = decode_vector(&mut p, &joints(&["a", "b"], vec![1.0, 2.0], vec![])).unwrap();
        assert_eq!(v, [2.0, 1.0]);
    }

    #[test]
    fn arrays_and_trajectories() {
        let mut p = VectorPicker::new(&spec("/c:data[2,0..2]"), MsgType::Float32MultiArray).unwrap();
        let m = Float32MultiArray { data: vec![1.0, 2.0, 3.0], ..Default::default() };
        assert_eq!(decode_vector(&mut p, &encode_cdr(&m)).unwrap(), (None, vec![3.0, 1.0, 2.0]));
        let short = Float32MultiArray { data: vec![1.0, 2.0], ..Default::default() };
        assert!(
            decode_vector(&mut p, &encode_cdr(&short))
                .unwrap_err()
                .to_string()
                .contains("data has 2 elements, 3 needed")
        );
        let mut p = VectorPicker::new(&spec("/t:positions[y],velocities"), MsgType::JointTrajectory).unwrap();
        let t = JointTrajectory {
            joint_names: vec!["x".into(), "y".into()],
            points: vec![
                JointTrajectoryPoint { positions: vec![1.0, 2.0], velocities: vec![3.0, 4.0], ..Default::default() },
                JointTrajectoryPoint { positions: vec![9.0, 9.0], ..Default::default() },
            ],
            ..Default::default()
        };
        assert_eq!(decode_vector(&mut p, &encode_cdr(&t)).unwrap().1, [2.0, 3.0, 4.0]);
        let empty = JointTrajectory { joint_names: vec!["x".into()], ..Default::default() };
        assert!(decode_vector(&mut p, &encode_cdr(&empty)).unwrap_err().to_string().contains("no points"));
        // f64 too large for f32 is not finite in wmwatch's f32 vectors.
        let mut p = VectorPicker::new(&spec("/c"), MsgType::Float64MultiArray).unwrap();
        let big = Float64MultiArray { data: vec![1e300], ..Default::default() };
        assert!(decode_vector(&mut p, &encode_cdr(&big)).is_err());
    }
}
