//! The bundled encoder, run through ONNX Runtime, against a direct computation of the same
//! YCbCr + 8x8 block DCT (tests/common), element by element.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

mod common;

use common::{assert_latents_close, bundled, reference_latent, scenes};
use wmwatch_encoder::{Encoder, EncoderOptions, InputBatch};

const TOL: f32 = 1e-4;

fn load(size: usize, batch: Option<usize>) -> Encoder {
    let options = EncoderOptions { threads: 1, batch, ..EncoderOptions::default() };
    Encoder::load(bundled(size), &options).expect("load the bundled encoder (run scripts/setup)")
}

/// The planar [-1, 1] input of each frame, as the encoder saw it.
fn planar(encoder: &Encoder, frames: &[common::Frame]) -> Vec<Vec<f32>> {
    let (h, w) = encoder.input_size();
    frames
        .iter()
        .map(|f| {
            let mut one = InputBatch::new(1, h, w);
            one.push_rgb8(&f.rgb, f.height, f.width).unwrap();
            one.as_slice().to_vec()
        })
        .collect()
}

fn check_against_reference(size: usize, src_h: usize, src_w: usize, count: usize, batch: Option<usize>) {
    let mut encoder = load(size, batch);
    assert_eq!(encoder.input_size(), (size, size));
    assert_eq!(encoder.latent_shape(), (16, size / 8, size / 8));
    assert_eq!(encoder.downsample(), 8);
    let frames = scenes(src_h, src_w, count);
    let views: Vec<&[u8]> = frames.iter().map(|f| f.rgb.as_slice()).collect();
    let latents = encoder.encode(&views, src_h, src_w).unwrap();
    assert_eq!(latents.shape(), [count, 16, size / 8, size / 8]);
    assert_eq!(latents.as_slice().len(), count * 16 * (size / 8) * (size / 8));
    for (i, input) in planar(&encoder, &frames).iter().enumerate() {
        let expected = reference_latent(input, size, size);
        assert_latents_close(latents.frame(i), &expected, TOL, &format!("{src_h}x{src_w} frame {i}"));
    }
    // The scenes carry signal in every channel, so the comparison means something.
    for channel in 0..16 {
        let n = (size / 8) * (size / 8);
        let energy: f32 = latents.frame(0)[channel * n..(channel + 1) * n].iter().map(|v| v * v).sum();
        assert!(energy > 1e-3, "channel {channel} is flat");
    }
}

#[test]
fn bundled_128_matches_the_reference_at_native_size() {
    check_against_reference(128, 128, 128, 4, None);
}

#[test]
fn bundled_96_matches_the_reference_at_native_size() {
    check_against_reference(96, 96, 96, 3, None);
}

#[test]
fn bundled_128_matches_the_reference_on_resized_camera_frames() {
    // 1280x720 camera views: centre crop to 720x720, area resampling to 128x128.
    check_against_reference(128, 720, 1280, 2, None);
}

#[test]
fn batches_larger_than_the_maximum_are_split_and_agree_with_single_frames() {
    // 11 frames with at most 4 per run: runs of 4, 4 and 3.
    let frames = scenes(128, 128, 11);
    let views: Vec<&[u8]> = frames.iter().map(|f| f.rgb.as_slice()).collect();
    let mut batched = load(128, Some(4));
    assert_eq!(batched.max_batch(), 4);
    assert_eq!(batched.fixed_batch(), None);
    let all = batched.encode(&views, 128, 128).unwrap();
    assert_eq!(all.len(), 11);
    let mut single = load(128, Some(1));
    for (i, view) in views.iter().enumerate() {
        let one = single.encode(&[view], 128, 128).unwrap();
        assert_latents_close(all.frame(i), one.as_slice(), 1e-5, &format!("frame {i}"));
    }
}

#[test]
fn encode_batch_reuses_buffers_and_varies_its_batch() {
    let mut encoder = load(128, Some(8));
    let frames = scenes(128, 128, 8);
    let mut inputs = encoder.input_batch();
    let mut latents = encoder.latents();
    for n in [8, 3, 1, 8] {
        inputs.clear();
        for f in &frames[..n] {
            inputs.push_rgb8(&f.rgb, 128, 128).unwrap();
        }
        encoder.encode_batch(&mut inputs, &mut latents).unwrap();
        assert_eq!(latents.shape(), [n, 16, 16, 16]);
        for (i, f) in frames[..n].iter().enumerate() {
            let input = &inputs.as_slice()[i * 3 * 128 * 128..(i + 1) * 3 * 128 * 128];
            let expected = reference_latent(input, 128, 128);
            assert_latents_close(
                latents.frame(i),
                &expected,
                TOL,
                &format!("batch {n}, frame {i} ({}x{})", f.height, f.width),
            );
        }
    }
    inputs.clear();
    encoder.encode_batch(&mut inputs, &mut latents).unwrap();
    assert!(latents.is_empty());
}

#[test]
fn runs_of_fewer_frames_than_the_batch_give_the_same_latents() {
    // A batch of 8 (and of 5) through encode_batch in runs of 3 frames (3 + 3 + 2, 3 + 2), and
    // 11 frames through encode in runs of 3, against one run of the whole batch and the
    // reference.
    let options = EncoderOptions { threads: 1, batch: Some(8), run_frames: Some(3), ..EncoderOptions::default() };
    let mut pieces = Encoder::load(bundled(128), &options).unwrap();
    assert_eq!((pieces.max_batch(), pieces.run_frames()), (8, 3));
    let mut whole = load(128, Some(8));
    assert_eq!(whole.run_frames(), 8);
    let frames = scenes(128, 128, 11);
    for n in [8, 5, 3, 1] {
        let (mut inputs, mut a, mut b) = (pieces.input_batch(), pieces.latents(), whole.latents());
        for f in &frames[..n] {
            inputs.push_rgb8(&f.rgb, 128, 128).unwrap();
        }
        pieces.encode_batch(&mut inputs, &mut a).unwrap();
        whole.encode_batch(&mut inputs, &mut b).unwrap();
        assert_eq!(a.shape(), [n, 16, 16, 16]);
        for i in 0..n {
            assert_latents_close(a.frame(i), b.frame(i), 1e-6, &format!("batch {n}, frame {i}"));
            let input = &inputs.as_slice()[i * 3 * 128 * 128..(i + 1) * 3 * 128 * 128];
            assert_latents_close(a.frame(i), &reference_latent(input, 128, 128), TOL, &format!("frame {i}"));
        }
    }
    let views: Vec<&[u8]> = frames.iter().map(|f| f.rgb.as_slice()).collect();
    let all = pieces.encode(&views, 128, 128).unwrap();
    let mut single = load(128, Some(1));
    for (i, view) in views.iter().enumerate() {
        assert_latents_close(all.frame(i), single.encode(&[view], 128, 128).unwrap().as_slice(), 1e-5, "encode");
    }
    // Runs of 0 frames are refused.
    let zero = EncoderOptions { run_frames: Some(0), ..EncoderOptions::default() };
    let e = Encoder::load(bundled(128), &zero).unwrap_err();
    assert!(e.to_string().contains("run_frames must be at least 1"), "{e}");
}
