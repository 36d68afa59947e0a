//! Starting ONNX Runtime: a missing or broken library is a one-line error that says how to get
//! the library, never ort's dlopen panic. Its own test binary, because the runtime is
//! process-global and these checks must run before it is started.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

mod common;

use wmwatch_encoder::runtime::{locate_library, runtime};
use wmwatch_encoder::{Encoder, EncoderLoadError, EncoderOptions, RuntimeError};

#[test]
fn missing_and_broken_libraries_are_clear_errors_then_the_real_one_loads() {
    // Removed when the test ends.
    let scratch_dir = tempfile::Builder::new().prefix("wmwatch-encoder-rt-").tempdir().unwrap();
    let dir = scratch_dir.path().to_path_buf();

    // An explicit library that does not exist.
    let missing = dir.join("libonnxruntime.so");
    let options = EncoderOptions { ort_library: Some(missing.clone()), ..EncoderOptions::default() };
    let err = Encoder::load(common::bundled(128), &options).unwrap_err();
    assert!(matches!(err, EncoderLoadError::Runtime(RuntimeError::ExplicitPathMissing { .. })), "{err:?}");
    let message = err.to_string();
    assert!(message.contains("run scripts/setup") && !message.contains('\n'), "{message}");

    // A file that is not a shared library: ort's dlopen fails, we report it.
    let broken = dir.join("libonnxruntime.so.broken");
    std::fs::write(&broken, b"not a shared object").unwrap();
    let err = runtime(Some(&broken)).unwrap_err();
    assert!(matches!(err, RuntimeError::Load { .. }), "{err:?}");
    assert!(err.to_string().contains("run scripts/setup"), "{err}");

    // Then the workspace library (scripts/setup) loads, once; asking again returns the same.
    let real = locate_library(None).expect("run scripts/setup");
    let first = runtime(None).unwrap();
    assert_eq!(first.library().canonicalize().unwrap(), real.canonicalize().unwrap());
    let again = runtime(Some(&real)).unwrap();
    assert!(std::ptr::eq(first, again));
    // A different library after start is refused.
    let err = runtime(Some(&broken)).unwrap_err();
    assert!(matches!(err, RuntimeError::AlreadyLoaded { .. }), "{err:?}");
}
