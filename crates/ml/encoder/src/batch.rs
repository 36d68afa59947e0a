//! The reusable buffers an encoder reads and writes: [`InputBatch`] and [`Latents`].

use crate::error::EncodeError;
use crate::preprocess::{Resampler, write_rgb8};

/// Input channels of every encoder: RGB.
pub const INPUT_CHANNELS: usize = 3;

/// A batch of encoder inputs, `[capacity, 3, H, W]` float32 in [-1, 1], filled frame by frame.
///
/// Frames are pre-processed straight into the buffer the encoder hands to ONNX Runtime; the
/// buffer, and the resampling weights for the last source size, are kept across
/// [`clear`](Self::clear)s. Make one with [`Encoder::input_batch`](crate::Encoder::input_batch)
/// so its size and capacity match the encoder.
#[derive(Debug, Clone)]
pub struct InputBatch {
    height: usize,
    width: usize,
    capacity: usize,
    len: usize,
    /// Frames from `data[start]` on; `start` puts them on a 64-byte (cache line) boundary,
    /// which ONNX Runtime's vectorised kernels read faster.
    data: Vec<f32>,
    start: usize,
    resampler: Resampler,
}

/// Floats per 64-byte cache line.
const LINE_FLOATS: usize = 64 / std::mem::size_of::<f32>();

/// A zeroed buffer of `len` floats and the offset at which its first cache line starts.
fn aligned_buffer(len: usize) -> (Vec<f32>, usize) {
    let data = vec![0.0f32; len + LINE_FLOATS];
    let misalignment = (data.as_ptr() as usize % 64) / std::mem::size_of::<f32>();
    (data, (LINE_FLOATS - misalignment) % LINE_FLOATS)
}

impl InputBatch {
    /// An empty batch of up to `capacity` frames of `height x width`.
    pub fn new(capacity: usize, height: usize, width: usize) -> Self {
        let (data, start) = aligned_buffer(capacity * INPUT_CHANNELS * height * width);
        Self { height, width, capacity, len: 0, data, start, resampler: Resampler::new() }
    }

    /// Floats in one frame: `3 * H * W`.
    pub fn frame_len(&self) -> usize {
        INPUT_CHANNELS * self.height * self.width
    }

    /// The frames' `(height, width)`.
    pub fn input_size(&self) -> (usize, usize) {
        (self.height, self.width)
    }

    /// The most frames the batch holds.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Frames pushed since the last [`clear`](Self::clear).
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether no frame has been pushed.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Whether the batch is at capacity.
    pub fn is_full(&self) -> bool {
        self.len == self.capacity
    }

    /// Forgets the frames; keeps the buffers.
    pub fn clear(&mut self) {
        self.len = 0;
    }

    /// Pre-processes one `src_h x src_w` 8-bit RGB (HWC) view into the next slot: a direct
    /// convert at the input size, else centre crop and area resampling (see
    /// [`preprocess`](crate::preprocess)).
    pub fn push_rgb8(&mut self, rgb: &[u8], src_h: usize, src_w: usize) -> Result<(), EncodeError> {
        check_view(rgb, src_h, src_w, self.len)?;
        let (h, w) = (self.height, self.width);
        let slot = self.next_slot()?;
        let resampler = &mut self.resampler;
        let frame_len = INPUT_CHANNELS * h * w;
        let dst = &mut self.data[self.start + slot * frame_len..self.start + (slot + 1) * frame_len];
        write_rgb8(resampler, rgb, src_h, src_w, dst, h, w);
        self.len += 1;
        Ok(())
    }

    /// Hands out the next slot, `3 x H x W` planar float32 that the caller fills with values
    /// in [-1, 1] (for sources that are already floats).
    pub fn push_planar(&mut self) -> Result<&mut [f32], EncodeError> {
        let slot = self.next_slot()?;
        let frame_len = self.frame_len();
        self.len += 1;
        Ok(&mut self.data[self.start + slot * frame_len..self.start + (slot + 1) * frame_len])
    }

    fn next_slot(&self) -> Result<usize, EncodeError> {
        if self.is_full() {
            return Err(EncodeError::BatchFull { capacity: self.capacity });
        }
        Ok(self.len)
    }

    /// The pushed frames, `[len, 3, H, W]` flattened.
    pub fn as_slice(&self) -> &[f32] {
        &self.data[self.start..self.start + self.len * self.frame_len()]
    }

    /// The first `frames` slots with those from `len` on zeroed, for models with a fixed batch.
    pub(crate) fn padded(&mut self, frames: usize) -> &[f32] {
        let frame_len = self.frame_len();
        if self.data.len() < self.start + frames * frame_len {
            // A batch made smaller than the model's fixed batch.
            let (mut data, start) = aligned_buffer(frames * frame_len);
            data[start..start + self.len * frame_len].copy_from_slice(self.as_slice());
            (self.data, self.start) = (data, start);
        }
        let data = &mut self.data[self.start..self.start + frames * frame_len];
        data[self.len * frame_len..].fill(0.0);
        data
    }
}

/// Checks that a view is `src_h x src_w` RGB; `index` names it in the error.
pub(crate) fn check_view(rgb: &[u8], src_h: usize, src_w: usize, index: usize) -> Result<(), EncodeError> {
    if src_h == 0 || src_w == 0 {
        return Err(EncodeError::EmptySource { height: src_h, width: src_w });
    }
    let expected = src_h * src_w * INPUT_CHANNELS;
    if rgb.len() != expected {
        return Err(EncodeError::WrongFrameSize { index, expected, found: rgb.len() });
    }
    Ok(())
}

/// Encoder output: `[B, C, h, w]` float32 latents (C the encoder's channel count), flattened in
/// that order.
///
/// The floats live either in a `Vec` or, straight from a run, in ONNX Runtime's output buffer
/// (no copy); [`as_slice`](Self::as_slice) reads both, [`into_vec`](Self::into_vec) copies only
/// the second.
#[derive(Default)]
pub struct Latents {
    storage: Storage,
    pub(crate) shape: [usize; 4],
}

#[derive(Default)]
enum Storage {
    #[default]
    Empty,
    Owned(Vec<f32>),
    /// An f32 tensor ONNX Runtime produced, its shape checked; it holds at least
    /// `shape.iter().product()` floats (a padded fixed-batch run holds more).
    Runtime(ort::value::DynValue),
}

impl Latents {
    /// An empty set of latents of `channels x height x width` each, to be filled by
    /// [`Encoder::encode_batch`](crate::Encoder::encode_batch).
    pub fn new(channels: usize, height: usize, width: usize) -> Self {
        Self { storage: Storage::Empty, shape: [0, channels, height, width] }
    }

    /// Switches to owned storage of `shape`, reusing an owned buffer; the caller fills it.
    pub(crate) fn set_owned(&mut self, shape: [usize; 4]) -> &mut Vec<f32> {
        self.shape = shape;
        if !matches!(self.storage, Storage::Owned(_)) {
            self.storage = Storage::Owned(Vec::new());
        }
        match &mut self.storage {
            Storage::Owned(v) => v,
            _ => unreachable!("just set"),
        }
    }

    /// Holds an ONNX Runtime output whose f32 type and shape (`shape`, or more frames) the
    /// caller has checked.
    pub(crate) fn set_runtime(&mut self, value: ort::value::DynValue, shape: [usize; 4]) {
        self.shape = shape;
        self.storage = Storage::Runtime(value);
    }

    /// `[B, C, h, w]`.
    pub fn shape(&self) -> [usize; 4] {
        self.shape
    }

    /// Frames `B`.
    pub fn len(&self) -> usize {
        self.shape[0]
    }

    /// Whether there are no frames.
    pub fn is_empty(&self) -> bool {
        self.shape[0] == 0
    }

    /// Floats in one frame's latent: `C * h * w`.
    pub fn frame_len(&self) -> usize {
        self.shape[1] * self.shape[2] * self.shape[3]
    }

    /// All latents, `B * C * h * w` floats.
    pub fn as_slice(&self) -> &[f32] {
        let n = self.len() * self.frame_len();
        match &self.storage {
            Storage::Empty => &[],
            Storage::Owned(v) => &v[..n],
            Storage::Runtime(value) => {
                let (_, data) = value
                    .try_extract_tensor::<f32>()
                    .expect("runtime latents are checked to be an f32 tensor when stored");
                &data[..n]
            }
        }
    }

    /// The latent of frame `index`, `C * h * w` floats.
    ///
    /// # Panics
    /// If `index >= len()`.
    pub fn frame(&self, index: usize) -> &[f32] {
        assert!(index < self.len(), "frame {index} of {}", self.len());
        let n = self.frame_len();
        &self.as_slice()[index * n..(index + 1) * n]
    }

    /// The flat buffer (a copy if the floats are still in ONNX Runtime's buffer).
    pub fn into_vec(self) -> Vec<f32> {
        match self.storage {
            Storage::Owned(mut v) => {
                v.truncate(self.shape.iter().product());
                v
            }
            _ => self.as_slice().to_vec(),
        }
    }
}

impl Clone for Latents {
    /// A copy into owned storage.
    fn clone(&self) -> Self {
        Self { storage: Storage::Owned(self.as_slice().to_vec()), shape: self.shape }
    }
}

impl PartialEq for Latents {
    fn eq(&self, other: &Self) -> bool {
        self.shape == other.shape && self.as_slice() == other.as_slice()
    }
}

impl std::fmt::Debug for Latents {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let storage = match self.storage {
            Storage::Empty => "empty",
            Storage::Owned(_) => "owned",
            Storage::Runtime(_) => "onnxruntime",
        };
        f.debug_struct("Latents").field("shape", &self.shape).field("storage", &storage).finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn push_checks_length_emptiness_and_capacity() {
        let mut batch = InputBatch::new(1, 2, 2);
        let err = batch.push_rgb8(&[0; 11], 2, 2).unwrap_err();
        assert!(matches!(err, EncodeError::WrongFrameSize { index: 0, expected: 12, found: 11 }));
        assert!(matches!(batch.push_rgb8(&[], 0, 2), Err(EncodeError::EmptySource { height: 0, width: 2 })));
        batch.push_rgb8(&[255; 12], 2, 2).unwrap();
        assert!(batch.is_full());
        assert_eq!(batch.as_slice(), &[1.0; 12]);
        assert!(matches!(batch.push_rgb8(&[255; 12], 2, 2), Err(EncodeError::BatchFull { capacity: 1 })));
        batch.clear();
        assert!(batch.is_empty());
        assert_eq!(batch.push_planar().unwrap().len(), 12);
    }

    #[test]
    fn owned_latents_read_back_by_frame() {
        let mut latents = Latents::new(2, 1, 1);
        assert!(latents.is_empty() && latents.as_slice().is_empty());
        latents.set_owned([3, 2, 1, 1]).extend([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        assert_eq!((latents.len(), latents.frame_len()), (3, 2));
        assert_eq!(latents.frame(1), &[3.0, 4.0]);
        assert_eq!(latents.clone(), latents);
        assert_eq!(latents.into_vec(), vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    }

    #[test]
    fn padding_zeroes_unused_slots() {
        let mut batch = InputBatch::new(3, 1, 1);
        batch.push_planar().unwrap().fill(0.5);
        batch.push_planar().unwrap().fill(0.25);
        batch.clear();
        batch.push_planar().unwrap().fill(0.75);
        assert_eq!(batch.padded(3), &[0.75, 0.75, 0.75, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!(batch.padded(4), &[0.75, 0.75, 0.75, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], "grows");
        assert_eq!(batch.as_slice().as_ptr() as usize % 64, 0, "frames start on a cache line");
    }
}
