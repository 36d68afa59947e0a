//! Shared-memory payloads for iceoryx2.
//!
//! A multi-view frame travels as one iceoryx2 sample: a fixed-size [`FrameHeader`] in the
//! sample's *user header* and a byte slice payload (`[u8]`) that holds the pixels, the
//! proprioceptive state and the action. The publisher writes all of it in place, into memory
//! loaned from the shared segment ([`FrameWriter`]); the subscriber reads it in place
//! ([`FrameView`]). Nothing is serialized.
//!
//! Payload layout for a [`FrameShape`] of V views, H x W pixels, P state and A action floats:
//!
//! ```text
//! offset                       size            content
//! 0                            V*H*W*3         views, view-major; each H rows of W RGB u8 (HWC)
//! V*H*W*3                      pad to 4        zero bytes
//! state_offset = align4(..)    4*P             state, f32 little-endian
//! state_offset + 4*P           4*A             action, f32 little-endian
//! ```
//!
//! The payload length is exactly [`FrameShape::payload_len`]; a header whose shape declares
//! another length than the slot holds is rejected ([`FrameError::SizeMismatch`]).

use core::mem::MaybeUninit;

#[cfg(feature = "shm")]
use iceoryx2::prelude::ZeroCopySend;

use crate::ids::{EpisodeId, IdError, MAX_ID_LEN, RobotId, RobotKey};

/// Version of the in-memory layout; bump on any change to [`FrameHeader`] or the payload.
pub const FRAME_LAYOUT_VERSION: u32 = 1;

/// Most camera views in one frame (the WR1 robot has 8).
pub const MAX_VIEWS: u32 = 8;
/// Largest image side in pixels (covers 1280x720, 1920x1080 and portrait mounts).
pub const MAX_SIDE: u32 = 2048;
/// Most pixels per view (1920x1080).
pub const MAX_VIEW_PIXELS: u64 = 1920 * 1080;
/// Longest proprioceptive state vector (WR1: 52).
pub const MAX_STATE_DIM: u32 = 256;
/// Longest action vector (WR1: 41).
pub const MAX_ACTION_DIM: u32 = 256;

/// Bit in [`FrameHeader::flags`]: this frame starts a new episode.
pub const FLAG_EPISODE_START: u32 = 1;

/// A shape field outside its limit.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("frame {field} = {value} is out of range {min}..={max}")]
pub struct ShapeError {
    /// The field (`views`, `height`, `width`, `view pixels`, `state_dim`, `action_dim`).
    pub field: &'static str,
    /// Its value.
    pub value: u64,
    /// Smallest allowed.
    pub min: u64,
    /// Largest allowed.
    pub max: u64,
}

/// Dimensions of one multi-view frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameShape {
    /// Camera views V.
    pub views: u32,
    /// Image height H in pixels.
    pub height: u32,
    /// Image width W in pixels.
    pub width: u32,
    /// Proprioceptive state dimension P.
    pub state_dim: u32,
    /// Action dimension A.
    pub action_dim: u32,
}

impl FrameShape {
    /// The paper's WR1 robot: 8 views of 1280x720, P = 52, A = 41.
    pub const WR1: FrameShape = FrameShape { views: 8, height: 720, width: 1280, state_dim: 52, action_dim: 41 };

    /// Push-T as in the paper: one 128x128 view, the agent's (x, y), the target (x, y).
    pub const PUSH_T: FrameShape = FrameShape { views: 1, height: 128, width: 128, state_dim: 2, action_dim: 2 };

    /// Checks every dimension against the limits above.
    pub fn validate(&self) -> Result<(), ShapeError> {
        let check = |field, value: u64, min, max| {
            if (min..=max).contains(&value) { Ok(()) } else { Err(ShapeError { field, value, min, max }) }
        };
        check("views", self.views.into(), 1, MAX_VIEWS.into())?;
        check("height", self.height.into(), 1, MAX_SIDE.into())?;
        check("width", self.width.into(), 1, MAX_SIDE.into())?;
        check("view pixels", self.height as u64 * self.width as u64, 1, MAX_VIEW_PIXELS)?;
        check("state_dim", self.state_dim.into(), 0, MAX_STATE_DIM.into())?;
        check("action_dim", self.action_dim.into(), 0, MAX_ACTION_DIM.into())?;
        Ok(())
    }

    /// Bytes of one view (H*W*3).
    pub fn view_len(&self) -> usize {
        self.height as usize * self.width as usize * 3
    }

    /// Bytes of all views.
    pub fn images_len(&self) -> usize {
        self.views as usize * self.view_len()
    }

    /// Offset of the state vector in the payload.
    pub fn state_offset(&self) -> usize {
        self.images_len().next_multiple_of(4)
    }

    /// Offset of the action vector in the payload.
    pub fn action_offset(&self) -> usize {
        self.state_offset() + 4 * self.state_dim as usize
    }

    /// Exact payload length in bytes.
    pub fn payload_len(&self) -> usize {
        self.action_offset() + 4 * self.action_dim as usize
    }
}

/// A fixed-size, length-prefixed id for shared memory.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[cfg_attr(feature = "shm", derive(ZeroCopySend))]
#[repr(C)]
pub struct ShmId {
    len: u8,
    bytes: [u8; MAX_ID_LEN],
}

impl Default for ShmId {
    fn default() -> Self {
        Self { len: 0, bytes: [0; MAX_ID_LEN] }
    }
}

impl ShmId {
    /// Packs a validated id.
    pub fn new(id: &str) -> Self {
        let mut bytes = [0u8; MAX_ID_LEN];
        let n = id.len().min(MAX_ID_LEN);
        bytes[..n].copy_from_slice(&id.as_bytes()[..n]);
        Self { len: n as u8, bytes }
    }

    /// The raw bytes, as written (may be invalid if the writer was not wmwatch).
    pub fn as_bytes(&self) -> &[u8] {
        &self.bytes[..(self.len as usize).min(MAX_ID_LEN)]
    }

    /// The id as text, if its bytes are UTF-8 (always, once its sample passed its check).
    pub fn as_str(&self) -> Option<&str> {
        core::str::from_utf8(self.as_bytes()).ok()
    }

    /// The id's text, validated as a `kind` id by `check` (e.g. [`RobotId::check`]), without
    /// allocating: for the checks every received sample goes through.
    pub fn checked(&self, kind: &'static str, check: fn(&str) -> Result<(), IdError>) -> Result<&str, IdError> {
        let s = self.as_str().ok_or(IdError::Empty { kind })?;
        check(s)?;
        Ok(s)
    }

    /// The robot key of this id, if it is a valid robot id; allocates nothing, so the
    /// per-sample paths key their per-robot state by it.
    pub fn robot_key(&self) -> Result<RobotKey, IdError> {
        self.checked("robot", RobotId::check).map(|s| RobotKey::pack(s.as_bytes()))
    }

    fn parse<T>(&self, field: &'static str, f: impl FnOnce(String) -> Result<T, IdError>) -> Result<T, FrameError> {
        let s = core::str::from_utf8(self.as_bytes())
            .map_err(|_| FrameError::BadId { field, source: IdError::Empty { kind: field } })?;
        f(s.to_owned()).map_err(|source| FrameError::BadId { field, source })
    }
}

impl From<RobotKey> for ShmId {
    fn from(key: RobotKey) -> Self {
        ShmId::new(&key.to_string())
    }
}

/// The iceoryx2 user header of a frame sample. Fixed size, `#[repr(C)]`.
#[derive(Debug, Clone, Copy, Default)]
#[cfg_attr(feature = "shm", derive(ZeroCopySend))]
#[cfg_attr(feature = "shm", type_name("wmwatch.FrameHeader.v1"))]
#[repr(C)]
pub struct FrameHeader {
    /// Sequence number within the robot's stream, starting at 0, +1 per published frame.
    pub sequence: u64,
    /// Step index within the episode (0 at the first frame of an episode).
    pub step: u64,
    /// Capture time, nanoseconds since the Unix epoch (CLOCK_REALTIME).
    pub capture_time_ns: u64,
    /// Publish time, nanoseconds of CLOCK_MONOTONIC; for latency between processes of one host.
    pub publish_mono_ns: u64,
    /// Must be [`FRAME_LAYOUT_VERSION`].
    pub layout_version: u32,
    /// Bit set of `FLAG_*`.
    pub flags: u32,
    /// Number of views V.
    pub views: u32,
    /// Image height H.
    pub height: u32,
    /// Image width W.
    pub width: u32,
    /// State dimension P.
    pub state_dim: u32,
    /// Action dimension A.
    pub action_dim: u32,
    /// Robot id.
    pub robot: ShmId,
    /// Episode id.
    pub episode: ShmId,
}

impl FrameHeader {
    /// A header for the given stream position and shape.
    pub fn new(robot: &RobotId, episode: &EpisodeId, sequence: u64, step: u64, shape: FrameShape) -> Self {
        Self {
            sequence,
            step,
            capture_time_ns: 0,
            publish_mono_ns: 0,
            layout_version: FRAME_LAYOUT_VERSION,
            flags: if step == 0 { FLAG_EPISODE_START } else { 0 },
            views: shape.views,
            height: shape.height,
            width: shape.width,
            state_dim: shape.state_dim,
            action_dim: shape.action_dim,
            robot: ShmId::new(robot.as_str()),
            episode: ShmId::new(episode.as_str()),
        }
    }

    /// The shape the header declares.
    pub fn shape(&self) -> FrameShape {
        FrameShape {
            views: self.views,
            height: self.height,
            width: self.width,
            state_dim: self.state_dim,
            action_dim: self.action_dim,
        }
    }

    /// The robot id, validated.
    pub fn robot(&self) -> Result<RobotId, FrameError> {
        self.robot.parse("robot", RobotId::new)
    }

    /// The episode id, validated.
    pub fn episode(&self) -> Result<EpisodeId, FrameError> {
        self.episode.parse("episode", EpisodeId::new)
    }
}

/// Why a received frame was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum FrameError {
    /// The header's layout version is not [`FRAME_LAYOUT_VERSION`].
    #[error("frame layout version {found}, expected {FRAME_LAYOUT_VERSION}")]
    LayoutVersion {
        /// The version found.
        found: u32,
    },
    /// A declared dimension is out of range.
    #[error(transparent)]
    Shape(#[from] ShapeError),
    /// The declared shape needs another number of bytes than the slot holds.
    #[error("frame declares {declared} payload bytes but its slot holds {slot}")]
    SizeMismatch {
        /// Bytes the header's shape needs.
        declared: usize,
        /// Bytes in the sample.
        slot: usize,
    },
    /// An id field is not a valid id.
    #[error("frame {field} id is invalid: {source}")]
    BadId {
        /// `robot` or `episode`.
        field: &'static str,
        /// What is wrong with it.
        source: IdError,
    },
    /// A state or action element is NaN or infinite.
    #[error("frame {field}[{index}] is {value} (not finite)")]
    NonFinite {
        /// `state` or `action`.
        field: &'static str,
        /// Element index.
        index: usize,
        /// The value.
        value: f32,
    },
}

impl FrameError {
    /// A short label for metrics (`reason` label of dropped-frame counters).
    pub fn reason(&self) -> &'static str {
        match self {
            FrameError::LayoutVersion { .. } => "layout_version",
            FrameError::Shape(_) => "bad_shape",
            FrameError::SizeMismatch { .. } => "size_mismatch",
            FrameError::BadId { .. } => "bad_id",
            FrameError::NonFinite { .. } => "non_finite",
        }
    }
}

/// Proof that a frame sample passed [`FrameView::parse`], which alone makes one ([`FrameView::checked`]).
/// A received sample keeps it (it cannot hold a view of itself) and rebuilds its view with
/// [`FrameView::from_checked`] without checking the sample again.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CheckedFrame {
    shape: FrameShape,
}

/// A validated, borrowed view of a received frame.
#[derive(Debug, Clone, Copy)]
pub struct FrameView<'a> {
    header: &'a FrameHeader,
    shape: FrameShape,
    payload: &'a [u8],
}

fn read_f32s(bytes: &[u8]) -> impl ExactSizeIterator<Item = f32> + '_ {
    bytes.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
}

impl<'a> FrameView<'a> {
    /// Validates a header and payload: version, shape limits, exact size, ids, finite vectors.
    pub fn parse(header: &'a FrameHeader, payload: &'a [u8]) -> Result<Self, FrameError> {
        if header.layout_version != FRAME_LAYOUT_VERSION {
            return Err(FrameError::LayoutVersion { found: header.layout_version });
        }
        let shape = header.shape();
        shape.validate()?;
        if shape.payload_len() != payload.len() {
            return Err(FrameError::SizeMismatch { declared: shape.payload_len(), slot: payload.len() });
        }
        let bad = |field| move |source| FrameError::BadId { field, source };
        header.robot.checked("robot", RobotId::check).map_err(bad("robot"))?;
        header.episode.checked("episode", EpisodeId::check).map_err(bad("episode"))?;
        let view = Self { header, shape, payload };
        for (field, values) in [("state", view.state_bytes()), ("action", view.action_bytes())] {
            if let Some((index, value)) = read_f32s(values).enumerate().find(|(_, v)| !v.is_finite()) {
                return Err(FrameError::NonFinite { field, index, value });
            }
        }
        Ok(view)
    }

    /// The proof that this view was checked.
    pub fn checked(&self) -> CheckedFrame {
        CheckedFrame { shape: self.shape }
    }

    /// The view of a sample that [`Self::parse`] accepted, in O(1). Panics if `header` and
    /// `payload` do not have the shape and size of the checked sample.
    pub fn from_checked(header: &'a FrameHeader, payload: &'a [u8], checked: CheckedFrame) -> Self {
        let shape = checked.shape;
        assert!(header.shape() == shape && payload.len() == shape.payload_len(), "not the sample that was checked");
        Self { header, shape, payload }
    }

    /// The header.
    pub fn header(&self) -> &'a FrameHeader {
        self.header
    }

    /// The shape.
    pub fn shape(&self) -> FrameShape {
        self.shape
    }

    /// The whole payload.
    pub fn payload(&self) -> &'a [u8] {
        self.payload
    }

    /// View `v` as H*W*3 RGB bytes (HWC). Panics if `v >= views`.
    pub fn image(&self, v: usize) -> &'a [u8] {
        let n = self.shape.view_len();
        &self.payload[v * n..(v + 1) * n]
    }

    fn state_bytes(&self) -> &'a [u8] {
        &self.payload[self.shape.state_offset()..self.shape.action_offset()]
    }

    fn action_bytes(&self) -> &'a [u8] {
        &self.payload[self.shape.action_offset()..]
    }

    /// The proprioceptive state.
    pub fn state(&self) -> impl ExactSizeIterator<Item = f32> + 'a {
        read_f32s(self.state_bytes())
    }

    /// The action.
    pub fn action(&self) -> impl ExactSizeIterator<Item = f32> + 'a {
        read_f32s(self.action_bytes())
    }
}

/// Copies `src` into uninitialised `dst` of the same length: a memcpy in every build (a
/// per-byte loop costs milliseconds per 720p view in a debug build; sources call this per
/// frame).
pub fn write_bytes(dst: &mut [MaybeUninit<u8>], src: &[u8]) {
    assert_eq!(dst.len(), src.len(), "write_bytes: length mismatch");
    // SAFETY: both slices are valid for `len` bytes and do not overlap (`dst` is borrowed
    // mutably); MaybeUninit<u8> has the size and alignment of u8.
    unsafe { std::ptr::copy_nonoverlapping(src.as_ptr(), dst.as_mut_ptr().cast::<u8>(), src.len()) };
}

/// Zeroes uninitialised bytes and returns them as an ordinary slice, for sources that draw
/// with APIs that take `&mut [u8]` (a memset: cheap next to drawing).
pub fn zeroed(dst: &mut [MaybeUninit<u8>]) -> &mut [u8] {
    dst.fill(MaybeUninit::new(0));
    // SAFETY: every element was just initialised; MaybeUninit<u8> has the layout of u8.
    unsafe { &mut *(dst as *mut [MaybeUninit<u8>] as *mut [u8]) }
}

/// Writes a frame payload in place, into memory loaned from the shared segment.
///
/// The source writes every byte of every view through [`FrameWriter::view_mut`];
/// [`FrameWriter::write_vectors`] writes the padding, state and action.
#[derive(Debug)]
pub struct FrameWriter<'a> {
    shape: FrameShape,
    buf: &'a mut [MaybeUninit<u8>],
}

impl<'a> FrameWriter<'a> {
    /// Wraps a loaned buffer; panics unless its length is `shape.payload_len()`.
    pub fn new(shape: FrameShape, buf: &'a mut [MaybeUninit<u8>]) -> Self {
        assert_eq!(buf.len(), shape.payload_len(), "FrameWriter: buffer is not the shape's length");
        Self { shape, buf }
    }

    /// The shape being written.
    pub fn shape(&self) -> FrameShape {
        self.shape
    }

    /// View `v`'s H*W*3 bytes; the source must write all of them.
    pub fn view_mut(&mut self, v: usize) -> &mut [MaybeUninit<u8>] {
        let n = self.shape.view_len();
        &mut self.buf[v * n..(v + 1) * n]
    }

    /// Writes padding, state and action. Panics if the lengths differ from the shape.
    pub fn write_vectors(&mut self, state: &[f32], action: &[f32]) {
        assert_eq!(state.len(), self.shape.state_dim as usize, "state length");
        assert_eq!(action.len(), self.shape.action_dim as usize, "action length");
        let (img, so) = (self.shape.images_len(), self.shape.state_offset());
        for b in &mut self.buf[img..so] {
            b.write(0);
        }
        let tail = &mut self.buf[so..];
        for (chunk, v) in tail.chunks_exact_mut(4).zip(state.iter().chain(action)) {
            write_bytes(chunk, &v.to_le_bytes());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ids() -> (RobotId, EpisodeId) {
        ("r1".parse().unwrap(), "ep-1".parse().unwrap())
    }

    /// Writes a frame into an owned buffer through the same writer the publisher uses.
    fn written(shape: FrameShape, state: &[f32], action: &[f32]) -> Vec<u8> {
        let mut buf = vec![MaybeUninit::<u8>::uninit(); shape.payload_len()];
        let mut w = FrameWriter::new(shape, &mut buf);
        for v in 0..shape.views as usize {
            let view = w.view_mut(v);
            for (i, b) in view.iter_mut().enumerate() {
                b.write((i + v) as u8);
            }
        }
        w.write_vectors(state, action);
        // SAFETY: every byte was written: each view above, then padding, state and action.
        buf.into_iter().map(|b| unsafe { b.assume_init() }).collect()
    }

    #[test]
    fn layout_offsets_by_hand() {
        // 2 views of 3x5: 90 image bytes, padded to 92; P=2 -> action at 100; A=3 -> 112.
        let s = FrameShape { views: 2, height: 3, width: 5, state_dim: 2, action_dim: 3 };
        assert_eq!((s.view_len(), s.images_len()), (45, 90));
        assert_eq!((s.state_offset(), s.action_offset(), s.payload_len()), (92, 100, 112));
        assert_eq!(FrameShape::WR1.payload_len(), 8 * 1280 * 720 * 3 + 4 * 93);
    }

    #[test]
    fn write_then_parse_round_trips() {
        let s = FrameShape { views: 2, height: 3, width: 5, state_dim: 2, action_dim: 3 };
        let bytes = written(s, &[1.5, -2.0], &[0.0, 3.25, 7.0]);
        let (r, e) = ids();
        let h = FrameHeader::new(&r, &e, 9, 0, s);
        let v = FrameView::parse(&h, &bytes).unwrap();
        assert_eq!(v.image(1)[0], 1);
        assert_eq!(v.image(0)[44], 44);
        assert_eq!(&bytes[90..92], &[0, 0]);
        assert_eq!(v.state().collect::<Vec<_>>(), vec![1.5, -2.0]);
        assert_eq!(v.action().collect::<Vec<_>>(), vec![0.0, 3.25, 7.0]);
        assert_eq!(h.robot().unwrap(), r);
        assert_eq!(h.flags & FLAG_EPISODE_START, FLAG_EPISODE_START);
    }

    #[test]
    fn rejects_declared_size_beyond_slot_and_bad_values() {
        let s = FrameShape { views: 1, height: 4, width: 4, state_dim: 2, action_dim: 1 };
        let (r, e) = ids();
        let bytes = written(s, &[0.0, f32::NAN], &[1.0]);
        let mut h = FrameHeader::new(&r, &e, 0, 0, s);
        assert!(matches!(FrameView::parse(&h, &bytes), Err(FrameError::NonFinite { field: "state", index: 1, .. })));
        h.height = 5;
        let err = FrameView::parse(&h, &bytes).unwrap_err();
        assert_eq!(err, FrameError::SizeMismatch { declared: 5 * 4 * 3 + 12, slot: 60 });
        assert_eq!(err.reason(), "size_mismatch");
        h.height = 4;
        h.views = 9;
        assert_eq!(FrameView::parse(&h, &bytes).unwrap_err().reason(), "bad_shape");
        h.views = 1;
        h.layout_version = 7;
        assert_eq!(FrameView::parse(&h, &bytes).unwrap_err(), FrameError::LayoutVersion { found: 7 });
        h.layout_version = FRAME_LAYOUT_VERSION;
        h.robot = ShmId::new("bad/robot");
        assert_eq!(FrameView::parse(&h, &bytes).unwrap_err().reason(), "bad_id");
    }

    #[test]
    fn an_id_of_the_longest_length_round_trips_through_a_header() {
        use crate::ids::MAX_ID_LEN;
        let robot = RobotId::new("r".repeat(MAX_ID_LEN - 2) + "-9").unwrap();
        let episode = EpisodeId::new("e".repeat(MAX_ID_LEN)).unwrap();
        let s = FrameShape { views: 1, height: 2, width: 2, state_dim: 1, action_dim: 1 };
        let bytes = written(s, &[0.5], &[1.5]);
        let h = FrameHeader::new(&robot, &episode, 0, 0, s);
        assert_eq!(h.robot.as_bytes().len(), MAX_ID_LEN);
        FrameView::parse(&h, &bytes).unwrap();
        assert_eq!((h.robot().unwrap(), h.episode().unwrap()), (robot.clone(), episode));
        let key = h.robot.robot_key().unwrap();
        assert_eq!((key, key.to_robot_id()), (RobotKey::new(&robot), robot));
        assert_eq!(ShmId::from(key), h.robot);
    }

    #[test]
    fn robot_keys_of_shm_ids_sharing_a_prefix_stay_apart_and_ignore_stale_bytes() {
        let (a, b) = (ShmId::new("bot"), ShmId::new("bot-1"));
        assert_ne!(a.robot_key().unwrap(), b.robot_key().unwrap());
        // A writer that left bytes past the length: the same id, the same key.
        let mut stale = b;
        stale.len = 3;
        assert_ne!(stale, a, "the raw slots differ");
        assert_eq!(stale.robot_key().unwrap(), a.robot_key().unwrap());
        assert_eq!(
            ShmId::new("bad/robot").robot_key().unwrap_err().to_string(),
            RobotId::check("bad/robot").unwrap_err().to_string()
        );
        let mut not_utf8 = ShmId::new("ab");
        not_utf8.bytes[0] = 0xff;
        assert!(not_utf8.robot_key().is_err());
    }

    /// The offsets documented in docs/protocol.md.
    #[test]
    fn header_layout_matches_the_document() {
        use core::mem::{offset_of, size_of};
        assert_eq!(offset_of!(FrameHeader, sequence), 0);
        assert_eq!(offset_of!(FrameHeader, publish_mono_ns), 24);
        assert_eq!(offset_of!(FrameHeader, layout_version), 32);
        assert_eq!(offset_of!(FrameHeader, views), 40);
        assert_eq!(offset_of!(FrameHeader, action_dim), 56);
        assert_eq!(offset_of!(FrameHeader, robot), 60);
        assert_eq!(offset_of!(FrameHeader, episode), 109);
        assert_eq!(size_of::<FrameHeader>(), 160);
    }

    #[test]
    fn shape_limits() {
        assert!(FrameShape::WR1.validate().is_ok());
        assert!(FrameShape::PUSH_T.validate().is_ok());
        let mut s = FrameShape::WR1;
        s.width = 4096;
        assert_eq!(s.validate().unwrap_err().field, "width");
        s = FrameShape::WR1;
        s.height = 2048;
        s.width = 2048;
        assert_eq!(s.validate().unwrap_err().field, "view pixels");
        s = FrameShape::WR1;
        s.views = 0;
        assert_eq!(s.validate().unwrap_err().field, "views");
    }
}
