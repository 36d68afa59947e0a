//! `wmwatch-ros`: ROS 2 data into wmwatch.
//!
//! CDR-encoded ROS 2 messages (`sensor_msgs/msg/Image`, `CompressedImage`, `JointState`, and a
//! numeric action topic), resampled onto one step clock; the rosbag2 MCAP importer and the live
//! ingest source (`wmwatch_ingest::ros2`) share both.
