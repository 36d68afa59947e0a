//! A ROS 2 stream's config: which topics, how they map to Zenoh keys, how they are aligned.

use serde::{Deserialize, Serialize};
use wmwatch_proto::CameraId;
use wmwatch_proto::shm::FrameShape;
use wmwatch_ros::msg::MsgType;
use wmwatch_ros::topic::TopicDecoder;
use wmwatch_ros::vector::VectorSpec;
use wmwatch_runtime::zenoh_session::ZenohConfig;

use super::keys::{self, KeyLayout};

/// Which time a message is placed at on the step clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StampSource {
    /// The message's `header.stamp` (the robot's clock; what a rosbag import uses). A
    /// `Float64MultiArray` has no header and takes its receive time.
    #[default]
    Header,
    /// When this process received it (this host's clock).
    Receive,
    /// rmw_zenoh's source timestamp, from the attachment of each sample: when the publisher
    /// sent it (rmw-zenoh layout only).
    Attachment,
}

/// How each step takes a stream's value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AlignPolicy {
    /// The latest message at or before the step's time (causal: what the robot knew then).
    #[default]
    Last,
    /// The message nearest the step's time, before or after (waits for the next message).
    Nearest,
}

impl From<AlignPolicy> for wmwatch_ros::align::AlignPolicy {
    fn from(p: AlignPolicy) -> Self {
        match p {
            AlignPolicy::Last => Self::Last,
            AlignPolicy::Nearest => Self::Nearest,
        }
    }
}

/// One camera topic: one view of every frame, in the order of the list.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraTopic {
    /// Fully qualified ROS topic, e.g. `/camera/front/image_raw`.
    pub topic: String,
    /// `sensor_msgs/msg/Image` or `sensor_msgs/msg/CompressedImage`. Absent: rmw-zenoh reads
    /// the type from each sample's key (either works); bridge takes `Image`.
    #[serde(default, rename = "type")]
    pub msg_type: Option<String>,
    /// The view's name in logs (absent: from the topic).
    #[serde(default)]
    pub id: Option<CameraId>,
}

fn default_max_gap_ms() -> f64 {
    250.0
}

fn default_queue() -> usize {
    1024
}

/// A ROS 2 stream's config (`source = { kind = "ros2", ... }`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ros2SourceConfig {
    /// How topics map to Zenoh keys: `rmw-zenoh` (default) or `bridge` (zenoh-bridge-ros2dds).
    #[serde(default)]
    pub layout: KeyLayout,
    /// rmw-zenoh: the graph's `ROS_DOMAIN_ID`, the first chunk of every key (default 0).
    #[serde(default)]
    pub domain_id: u32,
    /// bridge: the bridge's `namespace` setting (e.g. `/bot1`), the first chunks of every key
    /// (default none). rmw-zenoh keys carry namespaces in the topic name itself.
    #[serde(default)]
    pub namespace: String,
    /// The ROS graph's Zenoh, which is not the fleet's: `connect` to the rmw_zenoh router
    /// (`rmw_zenohd`, `tcp/127.0.0.1:7447` by default) or to zenoh-bridge-ros2dds, `mode`,
    /// `listen`, or a `config_file`. This source opens a session of its own with it.
    #[serde(default)]
    pub zenoh: ZenohConfig,
    /// Camera topics, one view each, in this order.
    pub cameras: Vec<CameraTopic>,
    /// Image width after resizing (area average).
    pub width: u32,
    /// Image height after resizing.
    pub height: u32,
    /// The state vector: `TOPIC[:FIELD[ITEMS],...]` as the rosbag import takes it, e.g.
    /// `/joint_states:position[shoulder,elbow,wrist]` (joints picked by name, in this order).
    pub state: String,
    /// The state topic's type (default `sensor_msgs/msg/JointState`).
    #[serde(default)]
    pub state_type: Option<String>,
    /// The action vector, same syntax, e.g. `/arm/command:data[0..6]` (absent: no action,
    /// `action_dim` 0).
    #[serde(default)]
    pub action: Option<String>,
    /// The action topic's type (default `std_msgs/msg/Float64MultiArray`).
    #[serde(default)]
    pub action_type: Option<String>,
    /// State length; needed when the spec does not list every element (e.g. `:position`
    /// alone), else it must equal the spec's.
    #[serde(default)]
    pub state_dim: Option<u32>,
    /// Action length, likewise.
    #[serde(default)]
    pub action_dim: Option<u32>,
    /// Which message each step takes: `last` (default) or `nearest`.
    #[serde(default)]
    pub align: AlignPolicy,
    /// A stream whose chosen message is further than this from the step's time leaves the
    /// step without a frame (counted as a `gap` drop), in milliseconds.
    #[serde(default = "default_max_gap_ms")]
    pub max_gap_ms: f64,
    /// Which time places a message on the clock: `header` (default), `receive` or `attachment`.
    #[serde(default)]
    pub stamp: StampSource,
    /// Start a new episode after this many seconds without a frame (0: never).
    #[serde(default)]
    pub episode_gap_s: f64,
    /// Start a new episode every this many steps (0: never).
    #[serde(default)]
    pub episode_steps: u64,
    /// Messages held between Zenoh and the stream thread; beyond it, one is dropped and
    /// counted (`ros_queue_full`).
    #[serde(default = "default_queue")]
    pub queue: usize,
}

/// A field of the config that cannot work.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{field}: {problem}")]
pub struct Ros2ConfigError {
    /// The field, e.g. `cameras[1].topic`.
    pub field: String,
    /// What is wrong with it.
    pub problem: String,
}

fn invalid(field: impl Into<String>, problem: impl ToString) -> Ros2ConfigError {
    Ros2ConfigError { field: field.into(), problem: problem.to_string() }
}

/// The role of one input topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Role {
    /// View `v` of the frame.
    Camera(usize),
    /// The state vector.
    State,
    /// The action vector.
    Action,
}

/// One topic to subscribe to, checked.
#[derive(Debug, Clone)]
pub(crate) struct InputTopic {
    /// What it gives.
    pub role: Role,
    /// The ROS topic.
    pub topic: String,
    /// The stream's name on the step clock (`camera/<id>`, `state`, `action`).
    pub name: String,
    /// Its type, when configured (rmw-zenoh learns it from the key otherwise).
    pub msg_type: Option<MsgType>,
    /// The vector spec (state and action).
    pub spec: Option<VectorSpec>,
    /// The key expression subscribed to.
    pub key: zenoh::key_expr::OwnedKeyExpr,
}

impl Ros2SourceConfig {
    /// The frame shape: one view per camera; state and action lengths from `state_dim` and
    /// `action_dim`, or from their specs when those list every element (0 when neither says:
    /// [`Ros2SourceConfig::validate`] refuses that).
    pub fn shape(&self) -> FrameShape {
        let dim = |spec: &str, ty: Option<&str>, default: MsgType, given: Option<u32>| {
            given.or_else(|| {
                let spec: VectorSpec = spec.parse().ok()?;
                let ty = ty.map_or(Some(default), MsgType::from_ros_name)?;
                TopicDecoder::vector(&spec, ty.ros_name()).ok()?.dim().map(|d| d as u32)
            })
        };
        FrameShape {
            views: self.cameras.len() as u32,
            height: self.height,
            width: self.width,
            state_dim: dim(&self.state, self.state_type.as_deref(), MsgType::JointState, self.state_dim).unwrap_or(0),
            action_dim: match &self.action {
                None => self.action_dim.unwrap_or(0),
                Some(a) => {
                    dim(a, self.action_type.as_deref(), MsgType::Float64MultiArray, self.action_dim).unwrap_or(0)
                }
            },
        }
    }

    /// Checks every field and returns the topics to subscribe to, in the order cameras
    /// (views), state, action. Errors name the field.
    pub(crate) fn validate(&self) -> Result<Vec<InputTopic>, Ros2ConfigError> {
        self.zenoh.validate().map_err(|e| invalid("zenoh", format!("{e:#}")))?;
        if self.cameras.is_empty() {
            return Err(invalid("cameras", "at least one camera topic is needed"));
        }
        for (field, v) in [("width", self.width), ("height", self.height)] {
            if !(8..=4096).contains(&v) {
                return Err(invalid(field, format!("{v} is out of range 8..=4096")));
            }
        }
        if !(self.max_gap_ms.is_finite() && self.max_gap_ms > 0.0 && self.max_gap_ms <= 60_000.0) {
            return Err(invalid("max_gap_ms", format!("{} is out of range (0, 60000]", self.max_gap_ms)));
        }
        if !(self.episode_gap_s.is_finite() && self.episode_gap_s >= 0.0) {
            return Err(invalid("episode_gap_s", format!("{} must be a number of seconds >= 0", self.episode_gap_s)));
        }
        if !(1..=1 << 20).contains(&self.queue) {
            return Err(invalid("queue", format!("{} is out of range 1..=1048576", self.queue)));
        }
        match self.layout {
            KeyLayout::RmwZenoh if !self.namespace.is_empty() => {
                return Err(invalid(
                    "namespace",
                    "is the bridge's setting; with layout = \"rmw-zenoh\" put the namespace in the topic names",
                ));
            }
            KeyLayout::Bridge if self.stamp == StampSource::Attachment => {
                return Err(invalid("stamp", "\"attachment\" needs layout = \"rmw-zenoh\" (the bridge sends none)"));
            }
            KeyLayout::Bridge if self.domain_id != 0 => {
                return Err(invalid("domain_id", "is not in the bridge's keys (the bridge has its own ROS_DOMAIN_ID)"));
            }
            _ => {}
        }
        if !self.namespace.is_empty() {
            keys::check_name(&self.namespace, true).map_err(|e| invalid("namespace", e))?;
        }
        let parse_type = |field: String, ty: Option<&str>, default: Option<MsgType>| -> Result<_, Ros2ConfigError> {
            match ty {
                Some(t) => MsgType::from_ros_name(t)
                    .map(Some)
                    .ok_or_else(|| invalid(field, format!("{t:?} is not a type wmwatch reads"))),
                // rmw_zenoh's keys say the type; the bridge's do not.
                None if self.layout == KeyLayout::RmwZenoh => Ok(None),
                None => Ok(default),
            }
        };
        let key = |field: &str, topic: &str, ty: Option<MsgType>| {
            let dds = ty.map(MsgType::dds_name);
            keys::subscription_key(self.layout, self.domain_id, &self.namespace, topic, dds.as_deref())
                .map_err(|e| invalid(field, e))
        };
        let mut inputs = Vec::new();
        let mut ids = std::collections::HashSet::new();
        for (i, c) in self.cameras.iter().enumerate() {
            let ty = parse_type(format!("cameras[{i}].type"), c.msg_type.as_deref(), Some(MsgType::Image))?;
            if let Some(t) = ty
                && !t.is_image()
            {
                return Err(invalid(format!("cameras[{i}].type"), format!("{t} is not an image type")));
            }
            let key = key(&format!("cameras[{i}].topic"), &c.topic, ty)?;
            let id = c.id.as_ref().map_or_else(|| c.topic.trim_matches('/').replace('/', "."), |id| id.to_string());
            if !ids.insert(id.clone()) {
                return Err(invalid(format!("cameras[{i}].id"), format!("{id:?} names two cameras")));
            }
            inputs.push(InputTopic {
                role: Role::Camera(i),
                topic: c.topic.clone(),
                name: format!("camera/{id}"),
                msg_type: ty,
                spec: None,
                key,
            });
        }
        let shape = self.shape();
        let mut vector = |field: &str,
                          spec_text: &str,
                          ty: Option<&str>,
                          default: MsgType,
                          role: Role,
                          given: Option<u32>,
                          dim: u32|
         -> Result<(), Ros2ConfigError> {
            let spec: VectorSpec = spec_text.parse().map_err(|e| invalid(field, e))?;
            let type_field = format!("{field}_type");
            let ty = parse_type(type_field.clone(), ty, Some(default))?;
            // The spec must fit the type (or the default one, until the key says otherwise).
            let checked = ty.unwrap_or(default);
            let decoder = TopicDecoder::vector(&spec, checked.ros_name())
                .map_err(|e| invalid(if ty.is_some() { type_field.as_str() } else { field }, e))?;
            let dim_field = format!("{field}_dim");
            match (decoder.dim(), given) {
                (None, None) => {
                    return Err(invalid(
                        dim_field,
                        format!(
                            "needed: {spec_text:?} does not list its elements, so its length is only known from the first message"
                        ),
                    ));
                }
                (Some(d), Some(g)) if d != g as usize => {
                    return Err(invalid(dim_field, format!("{g}, but {spec_text:?} lists {d} elements")));
                }
                _ => {}
            }
            if dim == 0 {
                return Err(invalid(dim_field, "must be at least 1"));
            }
            let key = key(field, &spec.topic, ty)?;
            inputs.push(InputTopic {
                role,
                topic: spec.topic.clone(),
                name: field.to_string(),
                msg_type: ty,
                spec: Some(spec),
                key,
            });
            Ok(())
        };
        vector(
            "state",
            &self.state,
            self.state_type.as_deref(),
            MsgType::JointState,
            Role::State,
            self.state_dim,
            shape.state_dim,
        )?;
        match &self.action {
            Some(a) => vector(
                "action",
                a,
                self.action_type.as_deref(),
                MsgType::Float64MultiArray,
                Role::Action,
                self.action_dim,
                shape.action_dim,
            )?,
            None if self.action_dim.unwrap_or(0) != 0 => {
                return Err(invalid("action_dim", "is set but there is no action topic"));
            }
            None => {}
        }
        let mut topics = std::collections::HashSet::new();
        for t in &inputs {
            if !topics.insert(t.key.clone()) {
                return Err(invalid("cameras/state/action", format!("topic {} is given twice", t.topic)));
            }
        }
        Ok(inputs)
    }
}
