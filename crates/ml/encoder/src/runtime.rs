//! Finding and starting ONNX Runtime.
//!
//! `ort` is built with `load-dynamic`: the ONNX Runtime shared library is opened at run time,
//! not linked. Left to itself `ort` panics with `dlopen failed` when the library is missing, so
//! this module finds the file first and turns every failure into a [`RuntimeError`] whose one
//! line says how to get the library (`scripts/setup` unpacks it from the PyPI `onnxruntime`
//! wheel into `.local/onnxruntime/lib/`).
//!
//! The search order is:
//! 1. an explicit path (e.g. [`EncoderOptions::ort_library`](crate::EncoderOptions::ort_library));
//! 2. the `ORT_DYLIB_PATH` environment variable (a relative path is tried against the
//!    executable's folder first, as `ort` does, then against the current directory);
//! 3. `.local/onnxruntime/lib/libonnxruntime.so` in the folder of the executable or of the
//!    current directory, or in one of their [`SEARCH_PARENTS`] parents (a test binary lives in
//!    `target/debug/deps/`, a test runs in the crate folder).
//!
//! The ONNX Runtime environment is process-global (ONNX Runtime allows one per process), so it
//! is built once, on first use, and kept in a `OnceLock`.

use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

use ort::environment::Environment;

/// The environment variable that names the ONNX Runtime library (the same one `ort` reads).
pub const ORT_DYLIB_ENV: &str = "ORT_DYLIB_PATH";

/// Where `scripts/setup` puts the library, relative to the workspace root.
pub const WORKSPACE_LIBRARY: &str = ".local/onnxruntime/lib/libonnxruntime.so";

/// How many parent folders of the executable and of the current directory are searched.
pub const SEARCH_PARENTS: usize = 6;

/// Why ONNX Runtime could not be started.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RuntimeError {
    /// An explicitly given library path does not exist.
    #[error("ONNX Runtime library {} does not exist; run scripts/setup to fetch it into {WORKSPACE_LIBRARY}", path.display())]
    ExplicitPathMissing {
        /// The path that was given.
        path: PathBuf,
    },
    /// `ORT_DYLIB_PATH` is set but names no file.
    #[error("{ORT_DYLIB_ENV}={} names no file; unset it or run scripts/setup to fetch the library into {WORKSPACE_LIBRARY}", path.display())]
    EnvPathMissing {
        /// The value of the variable.
        path: PathBuf,
    },
    /// No library was found anywhere on the search path.
    #[error("ONNX Runtime library not found (searched {} places, first {}); run scripts/setup, or set {ORT_DYLIB_ENV} to a libonnxruntime.so", searched.len(), searched.first().map(|p| p.display().to_string()).unwrap_or_default())]
    NotFound {
        /// Every path that was tried, in order.
        searched: Vec<PathBuf>,
    },
    /// The file exists but could not be loaded as ONNX Runtime (not a shared library, too old,
    /// wrong architecture).
    #[error("cannot load ONNX Runtime from {}: {source}; run scripts/setup for a matching onnxruntime 1.31", path.display())]
    Load {
        /// The library file.
        path: PathBuf,
        /// What `ort` reported.
        #[source]
        source: ort::LoadDynamicError,
    },
    /// The library loaded but the environment could not be created.
    #[error("cannot create the ONNX Runtime environment (library {}): {source}", path.display())]
    Environment {
        /// The library file.
        path: PathBuf,
        /// What ONNX Runtime reported.
        #[source]
        source: ort::Error,
    },
    /// ONNX Runtime was already started from another library in this process.
    #[error("ONNX Runtime is already loaded from {} in this process; cannot also load {}", loaded.display(), requested.display())]
    AlreadyLoaded {
        /// The library in use.
        loaded: PathBuf,
        /// The other library that was asked for.
        requested: PathBuf,
    },
}

/// The started ONNX Runtime: the library it came from and the process-wide environment.
pub struct Runtime {
    library: PathBuf,
    environment: Environment,
}

impl std::fmt::Debug for Runtime {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Runtime").field("library", &self.library).finish_non_exhaustive()
    }
}

impl Runtime {
    /// The shared library ONNX Runtime was loaded from.
    pub fn library(&self) -> &Path {
        &self.library
    }

    /// The process-wide ONNX Runtime environment sessions are created in.
    pub fn environment(&self) -> &Environment {
        &self.environment
    }
}

static RUNTIME: OnceLock<Runtime> = OnceLock::new();
static INIT: Mutex<()> = Mutex::new(());

/// Starts ONNX Runtime once per process and returns it; later calls return the same runtime.
///
/// `explicit` is a library path that overrides the search (see the module docs). A later call
/// naming a different explicit library than the one loaded is an error.
pub fn runtime(explicit: Option<&Path>) -> Result<&'static Runtime, RuntimeError> {
    if let Some(path) = explicit
        && !path.is_file()
    {
        return Err(RuntimeError::ExplicitPathMissing { path: path.to_path_buf() });
    }
    if let Some(runtime) = RUNTIME.get() {
        return check_same(runtime, explicit);
    }
    // Serialise the first initialisation: ONNX Runtime allows one environment per process.
    let _guard = INIT.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    if let Some(runtime) = RUNTIME.get() {
        return check_same(runtime, explicit);
    }
    let library = locate_library(explicit)?;
    let builder = ort::init_from(&library).map_err(|source| RuntimeError::Load { path: library.clone(), source })?;
    let environment = builder
        .with_name("wmwatch")
        .with_telemetry(false)
        .build()
        .map_err(|source| RuntimeError::Environment { path: library.clone(), source })?;
    Ok(RUNTIME.get_or_init(|| Runtime { library, environment }))
}

fn check_same(runtime: &'static Runtime, explicit: Option<&Path>) -> Result<&'static Runtime, RuntimeError> {
    match explicit {
        Some(path) if !same_file(path, &runtime.library) => {
            Err(RuntimeError::AlreadyLoaded { loaded: runtime.library.clone(), requested: path.to_path_buf() })
        }
        _ => Ok(runtime),
    }
}

fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => a == b,
    }
}

/// Finds the ONNX Runtime library without loading it (see the module docs for the order).
pub fn locate_library(explicit: Option<&Path>) -> Result<PathBuf, RuntimeError> {
    let exe_dir = std::env::current_exe().ok().and_then(|exe| exe.parent().map(Path::to_path_buf));
    let cwd = std::env::current_dir().ok();
    let env = std::env::var_os(ORT_DYLIB_ENV).filter(|v| !v.is_empty()).map(PathBuf::from);
    locate_in(explicit, env.as_deref(), exe_dir.as_deref(), cwd.as_deref())
}

/// [`locate_library`] with its inputs spelled out, so the order can be tested.
fn locate_in(
    explicit: Option<&Path>,
    env: Option<&Path>,
    exe_dir: Option<&Path>,
    cwd: Option<&Path>,
) -> Result<PathBuf, RuntimeError> {
    if let Some(path) = explicit {
        return if path.is_file() {
            Ok(path.to_path_buf())
        } else {
            Err(RuntimeError::ExplicitPathMissing { path: path.to_path_buf() })
        };
    }
    if let Some(path) = env {
        let candidates: Vec<PathBuf> = if path.is_absolute() {
            vec![path.to_path_buf()]
        } else {
            exe_dir.iter().chain(cwd.iter()).map(|dir| dir.join(path)).collect()
        };
        return candidates
            .into_iter()
            .find(|c| c.is_file())
            .ok_or_else(|| RuntimeError::EnvPathMissing { path: path.to_path_buf() });
    }
    let mut searched = Vec::new();
    for start in exe_dir.iter().chain(cwd.iter()) {
        for dir in start.ancestors().take(SEARCH_PARENTS + 1) {
            let candidate = dir.join(WORKSPACE_LIBRARY);
            if candidate.is_file() {
                return Ok(candidate);
            }
            searched.push(candidate);
        }
    }
    Err(RuntimeError::NotFound { searched })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A fresh scratch folder, removed when the returned guard drops.
    fn scratch(name: &str) -> tempfile::TempDir {
        tempfile::Builder::new().prefix(&format!("wmwatch-encoder-{name}-")).tempdir().unwrap()
    }

    fn touch(path: &Path) {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(path, b"not really a library").unwrap();
    }

    #[test]
    fn explicit_path_wins_and_must_exist() {
        let scratch_dir = scratch("explicit");
        let dir = scratch_dir.path().to_path_buf();
        let lib = dir.join("libonnxruntime.so");
        let env = dir.join("env.so");
        touch(&env);
        assert!(matches!(locate_in(Some(&lib), Some(&env), None, None), Err(RuntimeError::ExplicitPathMissing { .. })));
        touch(&lib);
        assert_eq!(locate_in(Some(&lib), Some(&env), None, None).unwrap(), lib);
    }

    #[test]
    fn env_path_beats_the_workspace_search_and_resolves_relative_paths() {
        let scratch_dir = scratch("env");
        let dir = scratch_dir.path().to_path_buf();
        let workspace_lib = dir.join(WORKSPACE_LIBRARY);
        touch(&workspace_lib);
        let exe_dir = dir.join("target/debug/deps");
        std::fs::create_dir_all(&exe_dir).unwrap();
        touch(&exe_dir.join("rel/lib.so"));
        assert_eq!(
            locate_in(None, Some(Path::new("rel/lib.so")), Some(&exe_dir), Some(&dir)).unwrap(),
            exe_dir.join("rel/lib.so")
        );
        let missing = locate_in(None, Some(Path::new("nope.so")), Some(&exe_dir), Some(&dir));
        assert!(matches!(missing, Err(RuntimeError::EnvPathMissing { .. })));
    }

    #[test]
    fn workspace_library_is_found_from_a_nested_folder() {
        let scratch_dir = scratch("walk");
        let dir = scratch_dir.path().to_path_buf();
        let lib = dir.join(WORKSPACE_LIBRARY);
        touch(&lib);
        let nested = dir.join("target/debug/deps");
        std::fs::create_dir_all(&nested).unwrap();
        assert_eq!(locate_in(None, None, Some(&nested), None).unwrap(), lib);
        assert_eq!(locate_in(None, None, None, Some(&nested)).unwrap(), lib);
    }

    #[test]
    fn not_found_says_how_to_get_the_library() {
        let scratch_dir = scratch("none");
        let dir = scratch_dir.path().to_path_buf();
        let err = locate_in(None, None, Some(&dir), None).unwrap_err();
        let RuntimeError::NotFound { searched } = &err else {
            panic!("expected NotFound, got {err:?}");
        };
        assert!(!searched.is_empty());
        let message = err.to_string();
        assert!(message.contains("run scripts/setup"), "{message}");
        assert!(!message.contains('\n'), "one line: {message}");
    }
}
