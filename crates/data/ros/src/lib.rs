//! `wmwatch-ros`: ROS 2 data into wmwatch.
//!
//! - [`msg`]: the ROS 2 messages wmwatch reads, as serde structs, decoded from CDR
//!   ([`msg::decode_cdr`]); [`msg::MsgType`] maps type names (`sensor_msgs/msg/Image` and the
//!   DDS form `sensor_msgs::msg::dds_::Image_`).
//! - [`topic`]: a [`TopicDecoder`] per topic turns each CDR payload into a [`Sample`]: an RGB
//!   frame at the target size ([`image`]) or an `f32` vector picked by a [`VectorSpec`]
//!   ([`vector`], e.g. `/joint_states:position[j1,j2]`).
//! - [`align`]: the [`StepClock`] resamples the topics onto one clock of `fps` steps per
//!   second (`Nearest` or `Last`, with a max gap that skips and reports steps).
//! - [`bag`] and [`import`]: rosbag2 MCAP bags read message by message, imported as wmwatch
//!   episodes (`wmwatch dataset import-rosbag`; `docs/rosbag.md`); [`batch`]: several bags into
//!   one data set, their ids and labels (flags or a labels CSV).
//!
//! The importer and the live ingest source (`wmwatch_ingest::ros2`) share the decoders and the
//! clock. The intended use, live or offline:
//!
//! ```
//! use std::time::Duration;
//! use wmwatch_ros::{AlignPolicy, ImageSize, SampleValue, StepClock, TopicDecoder, VectorSpec};
//! use wmwatch_ros::msg::{encode_cdr, Header, Image, JointState, Time};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! // One decoder per topic, from what the user asked and the topic's ROS type.
//! let size: ImageSize = "2x2".parse()?;
//! let mut camera = TopicDecoder::camera("/cam", "sensor_msgs/msg/Image", size)?;
//! let spec: VectorSpec = "/joint_states:position[elbow,shoulder]".parse()?;
//! let mut joints = TopicDecoder::vector(&spec, "sensor_msgs::msg::dds_::JointState_")?;
//!
//! // One clock over the topics (stream i = topic i).
//! let mut clock: StepClock<SampleValue> = StepClock::new(
//!     vec!["/cam".into(), "/joint_states".into()],
//!     10.0,
//!     AlignPolicy::Nearest,
//!     Duration::from_millis(250),
//! )?;
//!
//! // As payloads arrive: decode, push at the header stamp, pop the steps that are ready.
//! for k in 0..3u64 {
//!     let t = k * 100_000_000;
//!     let header = Header { stamp: Time::from_ns(t), frame_id: String::new() };
//!     let img = Image { header: header.clone(), width: 4, height: 4, encoding: "rgb8".into(),
//!                       step: 12, data: vec![200; 48], ..Default::default() };
//!     let js = JointState { header, name: vec!["shoulder".into(), "elbow".into()],
//!                           position: vec![0.1, 0.2], ..Default::default() };
//!     for (stream, decoder, payload) in [(0, &mut camera, encode_cdr(&img)), (1, &mut joints, encode_cdr(&js))] {
//!         match decoder.decode(&payload) {
//!             Ok(sample) => clock.push(stream, sample.stamp_ns.unwrap_or(t), sample.value)?,
//!             Err(e) => eprintln!("skipped: {e}"), // names the topic and the message index
//!         }
//!     }
//!     while let Some(step) = clock.pop() {
//!         match step {
//!             Ok(step) => assert_eq!(step.values[1], SampleValue::Vector(vec![0.2, 0.1])),
//!             Err(gap) => eprintln!("gap: {gap}"),
//!         }
//!     }
//! }
//! clock.finish(); // end of a recording: the steps still pending come out
//! while let Some(step) = clock.pop() { let _ = step; }
//! # Ok(()) }
//! ```

pub mod align;
pub mod bag;
pub mod batch;
pub mod image;
pub mod import;
pub mod msg;
pub mod topic;
pub mod vector;

pub use align::{AlignPolicy, Gap, Step, StepClock};
pub use image::ImageSize;
pub use msg::MsgType;
pub use topic::{DecodeError, Sample, SampleValue, TopicDecoder, TopicError};
pub use vector::VectorSpec;
