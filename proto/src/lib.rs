//! The wmwatch wire contract.
//!
//! Everything that crosses a process boundary is defined here and nowhere else:
//!
//! - [`shm`]: `#[repr(C)]` payloads for iceoryx2 shared memory (frames today; latents and
//!   scores in later stages), written in place by the publisher and read in place by the
//!   subscriber.
//! - [`messages`] and [`codec`]: the messages that travel over Zenoh, encoded by one
//!   [`codec::encode`] / [`codec::decode`] pair, with a versioned envelope.
//! - [`keys`]: the Zenoh key expressions and iceoryx2 service names, built by functions.
//! - [`ids`]: validated identifiers (robot, episode, camera, fleet).
//!
//! This crate does no I/O. The `shm` feature (off by default) adds the payloads'
//! `iceoryx2::ZeroCopySend` impls, which only the processes on the shared-memory path need.

pub mod codec;
pub mod finite;
pub mod ids;
pub mod keys;
pub mod latent;
pub mod messages;
pub mod shm;

pub use codec::{DecodeError, EncodeError, WIRE_VERSION, decode, encode};
pub use ids::{CameraId, EpisodeId, FleetId, IdError, RobotId, RobotKey};
