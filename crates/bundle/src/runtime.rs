//! ONNX Runtime: finding and loading the shared library (`load-dynamic`),
//! the one process-wide environment, and session options (execution
//! provider, threads).
//!
//! ort allows one environment per process and loads one library per
//! process, so both live in a process-wide slot that every bundle (the
//! encoder's and the policy's, in `cordvip up` or a test) shares. The
//! library is always loaded with `ort::init_from`, which returns an error,
//! never through ort's lazy path, which panics when it finds nothing.

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::sync::{Mutex, PoisonError};

use ort::environment::Environment;
use ort::ep::{self, ExecutionProvider as _};
use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;

use crate::error::BundleError;

/// The environment variable ort itself documents for the library path.
pub const ORT_DYLIB_ENV: &str = "ORT_DYLIB_PATH";
/// File name prefix of the library (the PyPI wheel ships
/// `libonnxruntime.so.1.31.1` only).
const LIBRARY_PREFIX: &str = "libonnxruntime.so";

/// Which ONNX Runtime execution provider runs the graphs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ExecutionProviderKind {
    /// ONNX Runtime's own CPU kernels (every build has them).
    #[default]
    Cpu,
    /// NVIDIA CUDA; needs a CUDA build of the library (`onnxruntime-gpu`).
    Cuda,
    /// NVIDIA TensorRT, with CUDA for the nodes TensorRT does not take and
    /// CPU after that; needs a TensorRT-enabled build.
    TensorRt,
}

impl ExecutionProviderKind {
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Cpu => "cpu",
            Self::Cuda => "cuda",
            Self::TensorRt => "tensorrt",
        }
    }
}

impl fmt::Display for ExecutionProviderKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for ExecutionProviderKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "cpu" => Ok(Self::Cpu),
            "cuda" => Ok(Self::Cuda),
            "tensorrt" | "trt" => Ok(Self::TensorRt),
            other => Err(format!(
                "unknown execution provider {other:?}: expected cpu, cuda or tensorrt"
            )),
        }
    }
}

/// How graphs are run. Each service builds this from its own flags.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct RuntimeConfig {
    /// The library file; `None` searches (see [`locate_library`]).
    pub dylib: Option<PathBuf>,
    pub execution_provider: ExecutionProviderKind,
    /// GPU ordinal for cuda / tensorrt.
    pub device_id: i32,
    /// Threads inside one operator; 0 lets ONNX Runtime choose (one per
    /// core).
    pub intra_op_threads: usize,
    /// Whether a session's idle intra-op threads spin for more work instead
    /// of sleeping. Off by default: every session has its own pool, so a
    /// pool that just finished (condition_film, or another service's on
    /// the same host) spins on cores the running one needs. Measured on
    /// the 2-core CI machine: condition_film + 10 denoiser calls took
    /// 107 ms with spinning and 68 ms without (BENCHMARKS.md).
    pub intra_op_spinning: bool,
}

/// The loaded library and the process's environment.
struct Loaded {
    library: PathBuf,
    environment: Environment,
}

static RUNTIME: Mutex<Option<Loaded>> = Mutex::new(None);

/// Loads the library (once per process) and returns the environment and the
/// library path actually in use.
pub fn environment(config: &RuntimeConfig) -> Result<(Environment, PathBuf), BundleError> {
    // A panic elsewhere while holding the lock leaves the slot consistent
    // (it is written last), so a poisoned lock is still usable.
    let mut slot = RUNTIME.lock().unwrap_or_else(PoisonError::into_inner);
    if let Some(loaded) = slot.as_ref() {
        if let Some(asked) = &config.dylib
            && asked != &loaded.library
        {
            tracing::warn!(
                asked = %asked.display(),
                loaded = %loaded.library.display(),
                "ONNX Runtime is already loaded in this process; the other library path is ignored"
            );
        }
        return Ok((loaded.environment.clone(), loaded.library.clone()));
    }
    let library = locate_library(config.dylib.as_deref())?;
    let builder = ort::init_from(&library)
        .map_err(|e| BundleError::Library(format!("{}: {e}", library.display())))?;
    let environment = builder
        .with_name("cordvip")
        .with_telemetry(false)
        .build()
        .map_err(|e| BundleError::Library(format!("cannot create the environment: {e}")))?;
    tracing::info!(library = %library.display(), "ONNX Runtime loaded");
    *slot = Some(Loaded {
        library: library.clone(),
        environment: environment.clone(),
    });
    Ok((environment, library))
}

/// Finds the library: `explicit` (the `--ort-dylib` flag), then
/// `ORT_DYLIB_PATH`, then a project venv's onnxruntime wheel
/// (`.venv/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so*`
/// in the working directory, the executable's folder, or any folder above
/// them), then next to the executable (`libonnxruntime.so*` or
/// `lib/libonnxruntime.so*`). The error lists every place it looked.
pub fn locate_library(explicit: Option<&Path>) -> Result<PathBuf, BundleError> {
    if let Some(path) = explicit {
        return if path.is_file() {
            Ok(path.to_owned())
        } else {
            Err(BundleError::Library(format!(
                "--ort-dylib {} is not a file",
                path.display()
            )))
        };
    }
    if let Some(value) = std::env::var_os(ORT_DYLIB_ENV) {
        let path = PathBuf::from(value);
        // ort resolves a relative value next to the executable first.
        let beside_exe = exe_dir().map(|d| d.join(&path));
        return match beside_exe.filter(|p| p.is_file()) {
            Some(p) => Ok(p),
            None if path.is_file() => Ok(path),
            None => Err(BundleError::Library(format!(
                "{ORT_DYLIB_ENV}={} is not a file",
                path.display()
            ))),
        };
    }
    let mut tried = Vec::new();
    let mut roots: Vec<PathBuf> = Vec::new();
    for start in [std::env::current_dir().ok(), exe_dir()]
        .into_iter()
        .flatten()
    {
        for dir in start.ancestors() {
            if !roots.iter().any(|r| r == dir) {
                roots.push(dir.to_owned());
            }
        }
    }
    for root in &roots {
        let lib = root.join(".venv").join("lib");
        if !lib.is_dir() {
            continue;
        }
        tried.push(format!(
            "{}/python3*/site-packages/onnxruntime/capi/",
            lib.display()
        ));
        for python in sorted_entries(&lib, "python3") {
            let capi = python.join("site-packages/onnxruntime/capi");
            if let Some(found) = sorted_entries(&capi, LIBRARY_PREFIX).pop() {
                return Ok(found);
            }
        }
    }
    if let Some(dir) = exe_dir() {
        for folder in [dir.clone(), dir.join("lib")] {
            tried.push(format!("{}/{LIBRARY_PREFIX}*", folder.display()));
            if let Some(found) = sorted_entries(&folder, LIBRARY_PREFIX).pop() {
                return Ok(found);
            }
        }
    }
    Err(BundleError::Library(format!(
        "not found: pass --ort-dylib PATH or set {ORT_DYLIB_ENV}; also looked in {} \
         (the PyPI onnxruntime==1.31.1 wheel ships onnxruntime/capi/libonnxruntime.so.1.31.1)",
        if tried.is_empty() {
            "no project venv (.venv) above the working directory or the executable".to_owned()
        } else {
            tried.join(", ")
        }
    )))
}

fn exe_dir() -> Option<PathBuf> {
    std::env::current_exe()
        .ok()
        .and_then(|exe| exe.parent().map(Path::to_owned))
}

/// Files (or folders) in `dir` whose names start with `prefix`, sorted by
/// name, so the choice among several is stable.
fn sorted_entries(dir: &Path, prefix: &str) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut found: Vec<PathBuf> = entries
        .filter_map(Result::ok)
        .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
        .map(|e| e.path())
        .filter(|p| p.exists())
        .collect();
    found.sort();
    found
}

/// Opens `path` as a session with `config`'s provider and threads.
pub(crate) fn open_session(
    environment: &Environment,
    config: &RuntimeConfig,
    graph: &str,
    path: &Path,
) -> Result<Session, BundleError> {
    let load_error = |reason: String| BundleError::GraphLoad {
        graph: graph.to_owned(),
        path: path.to_owned(),
        reason,
    };
    let mut builder = Session::builder(environment)
        .map_err(|e| load_error(format!("session options: {e}")))?
        .with_optimization_level(GraphOptimizationLevel::Level3)
        .map_err(|e| load_error(format!("optimization level: {e}")))?;
    if config.intra_op_threads > 0 {
        builder = builder
            .with_intra_threads(config.intra_op_threads)
            .map_err(|e| load_error(format!("intra-op threads: {e}")))?;
    }
    builder = builder
        .with_intra_op_spinning(config.intra_op_spinning)
        .map_err(|e| load_error(format!("intra-op spinning: {e}")))?;
    let providers = execution_providers(config)?;
    if !providers.is_empty() {
        builder = builder.with_execution_providers(providers).map_err(|e| {
            BundleError::ExecutionProvider {
                provider: config.execution_provider.to_string(),
                reason: format!(
                    "registration failed: {e}; check the CUDA/TensorRT installation, \
                     or run with --execution-provider cpu"
                ),
            }
        })?;
    }
    builder
        .commit_from_file(path)
        .map_err(|e| load_error(e.to_string()))
}

/// The providers to register, in order; empty means CPU only. A provider
/// the library was not built with is refused here, with what to do,
/// instead of ONNX Runtime's silent fall-back to CPU.
fn execution_providers(
    config: &RuntimeConfig,
) -> Result<Vec<ep::ExecutionProviderDispatch>, BundleError> {
    let unavailable =
        |provider: ExecutionProviderKind, needs: &str| BundleError::ExecutionProvider {
            provider: provider.to_string(),
            reason: format!(
                "this ONNX Runtime library was not built with it (the PyPI `onnxruntime` wheel \
                 is CPU-only); point --ort-dylib at {needs}, or run with --execution-provider cpu"
            ),
        };
    let check = |available: ort::Result<bool>, provider, needs| match available {
        Ok(true) => Ok(()),
        Ok(false) => Err(unavailable(provider, needs)),
        Err(e) => Err(BundleError::ExecutionProvider {
            provider: provider.to_string(),
            reason: format!("cannot query the library's providers: {e}"),
        }),
    };
    let cuda = || {
        ep::CUDA::default()
            .with_device_id(config.device_id)
            .build()
            .error_on_failure()
    };
    match config.execution_provider {
        ExecutionProviderKind::Cpu => Ok(Vec::new()),
        ExecutionProviderKind::Cuda => {
            check(
                ep::CUDA::is_available(),
                ExecutionProviderKind::Cuda,
                "onnxruntime-gpu's libonnxruntime.so",
            )?;
            Ok(vec![cuda()])
        }
        ExecutionProviderKind::TensorRt => {
            check(
                ep::TensorRT::is_available(),
                ExecutionProviderKind::TensorRt,
                "a TensorRT-enabled onnxruntime-gpu library",
            )?;
            Ok(vec![
                ep::TensorRT::default()
                    .with_device_id(config.device_id)
                    .build()
                    .error_on_failure(),
                cuda(),
            ])
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn providers_parse_by_name() {
        assert_eq!("cpu".parse(), Ok(ExecutionProviderKind::Cpu));
        assert_eq!("CUDA".parse(), Ok(ExecutionProviderKind::Cuda));
        assert_eq!("tensorrt".parse(), Ok(ExecutionProviderKind::TensorRt));
        let err = "rocm".parse::<ExecutionProviderKind>().unwrap_err();
        assert!(err.contains("cpu, cuda or tensorrt"), "{err}");
    }

    #[test]
    fn an_explicit_missing_library_is_refused_with_its_path() {
        let err = locate_library(Some(Path::new("/nonexistent/libonnxruntime.so"))).unwrap_err();
        assert!(
            err.to_string().contains("/nonexistent/libonnxruntime.so"),
            "{err}"
        );
    }
}
