//! A hook for checking the bundled encoder on frames from elsewhere (the Push-T simulator,
//! recordings) against the independent reference in tests/common.
//!
//! [`frames`] is the hook. Today it returns frames from `WMWATCH_ENCODER_FRAMES`, a folder of
//! 8-bit RGB or RGBA PNG files, when that variable is set, and else a few generated camera-sized
//! scenes; to check simulator frames, point the variable at a folder of rendered frames or make
//! [`frames`] render them. Every frame, at whatever size, goes through the encoder's own
//! pre-processing and each latent element is compared with the reference to 1e-4.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

mod common;

use common::{Frame, assert_latents_close, bundled, reference_latent};
use wmwatch_encoder::{Encoder, EncoderOptions, InputBatch};

/// The frames to check: PNGs from `WMWATCH_ENCODER_FRAMES` if set; else real frames from the
/// Push-T simulator (128 px, encoded as they are, and 96 px, resized up; nominal and
/// recoloured), plus a few generated camera-sized scenes.
fn frames() -> Vec<Frame> {
    match std::env::var_os("WMWATCH_ENCODER_FRAMES") {
        Some(dir) => read_pngs(std::path::Path::new(&dir)),
        None => {
            let mut out = simulator_frames();
            out.extend([(480, 640), (240, 320), (200, 150)].into_iter().flat_map(|(h, w)| common::scenes(h, w, 1)));
            out
        }
    }
}

fn simulator_frames() -> Vec<Frame> {
    use wmwatch_sim::{Episode, FaultMode, FaultSpec, SimConfig};
    let mut out = vec![];
    for (seed, size, fault) in [(0, 128, None), (1, 128, Some(FaultMode::RecolorOrange)), (2, 96, None)] {
        let fault = fault.map(|m| FaultSpec::new(m, 0));
        let mut ep = Episode::new(SimConfig { seed, image_size: size, fault, ..SimConfig::default() }).unwrap();
        let mut rgb = vec![0u8; ep.frame_len()];
        for step in 0..60 {
            ep.step(&mut rgb);
            if step % 20 == 19 {
                out.push(Frame { rgb: rgb.clone(), height: size as usize, width: size as usize });
            }
        }
    }
    out
}

fn read_pngs(dir: &std::path::Path) -> Vec<Frame> {
    let mut paths: Vec<_> = std::fs::read_dir(dir)
        .unwrap_or_else(|e| panic!("WMWATCH_ENCODER_FRAMES={}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x.eq_ignore_ascii_case("png")))
        .collect();
    paths.sort();
    assert!(!paths.is_empty(), "no PNG files in {}", dir.display());
    paths
        .iter()
        .map(|path| {
            let file = std::fs::File::open(path).unwrap();
            let mut decoder = png::Decoder::new(std::io::BufReader::new(file));
            decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
            let mut reader = decoder.read_info().unwrap();
            let mut buf = vec![0; reader.output_buffer_size().unwrap()];
            let info = reader.next_frame(&mut buf).unwrap();
            let (w, h) = (info.width as usize, info.height as usize);
            let rgb = match info.color_type {
                png::ColorType::Rgb => buf[..w * h * 3].to_vec(),
                png::ColorType::Rgba => buf[..w * h * 4].chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect(),
                other => panic!("{}: colour type {other:?}, expected RGB or RGBA", path.display()),
            };
            Frame { rgb, height: h, width: w }
        })
        .collect()
}

#[test]
fn external_frames_match_the_reference() {
    let options = EncoderOptions { threads: 1, ..EncoderOptions::default() };
    let mut encoder = Encoder::load(bundled(128), &options).expect("run scripts/setup");
    for (i, frame) in frames().iter().enumerate() {
        let latents = encoder.encode(&[&frame.rgb], frame.height, frame.width).unwrap();
        let mut input = InputBatch::new(1, 128, 128);
        input.push_rgb8(&frame.rgb, frame.height, frame.width).unwrap();
        let expected = reference_latent(input.as_slice(), 128, 128);
        assert_latents_close(
            latents.frame(0),
            &expected,
            1e-4,
            &format!("frame {i} ({}x{})", frame.height, frame.width),
        );
    }
}
