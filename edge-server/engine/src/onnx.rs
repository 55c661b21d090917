//! ONNX Runtime: loading the shared library once per process and running checksummed models.
//!
//! `ort` is built with `load-dynamic`, so `libonnxruntime.so.1.31.1` is found at run time:
//! `ORT_DYLIB_PATH`, else `${WILDFIX_CACHE}/onnxruntime/`, else `<repo>/.cache/onnxruntime/`
//! (where `scripts/setup-onnxruntime.sh` puts it). Model files live in `<repo>/models`
//! (override with `WILDFIX_MODELS`) next to a `SHA256SUMS` that pins their exact bytes.

use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

use ort::environment::Environment;
use ort::session::{Session, SessionInputs, SessionOutputs};
use sha2::{Digest, Sha256};

use crate::EngineError;

/// File name of the ONNX Runtime library this build expects (the `api-31` feature of `ort`).
pub const RUNTIME_LIBRARY: &str = "libonnxruntime.so.1.31.1";

const SETUP_HINT: &str = "run scripts/setup-onnxruntime.sh or set ORT_DYLIB_PATH";

/// The repository root, fixed at compile time (the crate is `edge-server/engine`).
fn repo_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// Where ONNX Runtime is looked for: `ORT_DYLIB_PATH`, else the cache `WILDFIX_CACHE`, else
/// the repository's `.cache`.
pub fn runtime_library_path() -> PathBuf {
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH").filter(|p| !p.is_empty()) {
        return PathBuf::from(p);
    }
    let cache = std::env::var_os("WILDFIX_CACHE")
        .filter(|p| !p.is_empty())
        .map(PathBuf::from)
        .unwrap_or_else(|| repo_dir().join(".cache"));
    cache.join("onnxruntime").join(RUNTIME_LIBRARY)
}

/// The process-wide environment; the outcome of the first attempt is kept because the
/// library can be loaded only once per process.
fn environment() -> Result<&'static Environment, EngineError> {
    static ENV: OnceLock<Result<Environment, String>> = OnceLock::new();
    ENV.get_or_init(|| {
        let path = runtime_library_path();
        if !path.is_file() {
            return Err(format!(
                "library {} not found; {SETUP_HINT}",
                path.display()
            ));
        }
        let builder = ort::init_from(&path)
            .map_err(|e| format!("cannot load {}: {e}; {SETUP_HINT}", path.display()))?;
        builder
            .with_name("wildfix")
            .build()
            .map_err(|e| format!("cannot start {}: {e}; {SETUP_HINT}", path.display()))
    })
    .as_ref()
    .map_err(|e| EngineError::Runtime(e.clone()))
}

/// Loads ONNX Runtime (once per process). Every model load calls this; calling it early
/// gives a clear error before any work is done.
pub fn init_runtime() -> Result<(), EngineError> {
    environment().map(|_| ())
}

/// Directory holding the model files: `WILDFIX_MODELS`, else `<repo>/models`.
pub fn models_dir() -> PathBuf {
    std::env::var_os("WILDFIX_MODELS")
        .filter(|p| !p.is_empty())
        .map(PathBuf::from)
        .unwrap_or_else(|| repo_dir().join("models"))
}

/// The SHA-256 that `<dir>/SHA256SUMS` (`sha256sum` format) pins for `file_name`.
pub fn expected_sha256(dir: &Path, file_name: &str) -> Result<String, EngineError> {
    let sums = dir.join("SHA256SUMS");
    let text = std::fs::read_to_string(&sums).map_err(|e| EngineError::io(&sums, e))?;
    text.lines()
        .filter_map(|line| {
            let (sum, name) = line.split_once(char::is_whitespace)?;
            // sha256sum marks binary mode with a leading '*'
            Some((sum, name.trim_start().trim_start_matches('*')))
        })
        .find(|(_, name)| *name == file_name)
        .map(|(sum, _)| sum.to_ascii_lowercase())
        .ok_or_else(|| EngineError::Model {
            path: dir.join(file_name),
            reason: format!("no checksum listed in {}", sums.display()),
        })
}

/// Lowercase hex SHA-256 of `bytes`.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// A model file whose checksum was verified, with its ONNX Runtime session.
pub struct OnnxModel {
    // `Session::run` needs `&mut` and its outputs borrow the session, so runs are serialised.
    session: Mutex<Session>,
    path: PathBuf,
    sha256: String,
}

impl std::fmt::Debug for OnnxModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OnnxModel")
            .field("path", &self.path)
            .field("sha256", &self.sha256)
            .finish()
    }
}

impl OnnxModel {
    /// Reads `path`, checks that its SHA-256 is `expected_sha256` and builds a CPU session
    /// with one intra-op thread per available core.
    pub fn load(path: impl AsRef<Path>, expected_sha256: &str) -> Result<Self, EngineError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|e| EngineError::io(path, e))?;
        let sha256 = sha256_hex(&bytes);
        if !sha256.eq_ignore_ascii_case(expected_sha256.trim()) {
            return Err(EngineError::Model {
                path: path.to_path_buf(),
                reason: format!("SHA-256 is {sha256}, expected {}", expected_sha256.trim()),
            });
        }
        let env = environment()?;
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
        let model_err = |e: ort::Error| EngineError::Model {
            path: path.to_path_buf(),
            reason: e.to_string(),
        };
        // Every photo has its own input shape (its footprint, rotated by its heading), and
        // ORT's memory patterns are planned per shape: of no use here, so off. Spinning is
        // off too: idle pool threads that spin take the cores from the other engine threads
        // and the other workers on the machine (load run p95 0.8-1.3 s -> 0.5-0.65 s, one
        // photo's extraction a few ms slower; docs/BENCHMARKS.md).
        let session = Session::builder(env)
            .and_then(|b| Ok(b.with_intra_threads(threads)?))
            .and_then(|b| Ok(b.with_memory_pattern(false)?))
            .and_then(|b| Ok(b.with_intra_op_spinning(false)?))
            .and_then(|mut b| b.commit_from_memory(&bytes))
            .map_err(model_err)?;
        Ok(Self {
            session: Mutex::new(session),
            path: path.to_path_buf(),
            sha256,
        })
    }

    /// Loads `file_name` from [`models_dir`], checked against the directory's `SHA256SUMS`.
    pub fn load_default(file_name: &str) -> Result<Self, EngineError> {
        let dir = models_dir();
        let expected = expected_sha256(&dir, file_name)?;
        Self::load(dir.join(file_name), &expected)
    }

    /// The model file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Lowercase hex SHA-256 of the model file.
    pub fn sha256(&self) -> &str {
        &self.sha256
    }

    /// Runs the model and hands its outputs to `read`, which must copy out what it needs
    /// (the outputs borrow the locked session).
    pub fn run<'i, 'v: 'i, const N: usize, R>(
        &self,
        inputs: impl Into<SessionInputs<'i, 'v, N>>,
        read: impl FnOnce(&SessionOutputs<'_>) -> Result<R, EngineError>,
    ) -> Result<R, EngineError> {
        // A panic in another run cannot leave the session half-updated, so a poisoned lock is
        // still usable.
        let mut session = self.session.lock().unwrap_or_else(|p| p.into_inner());
        let outputs = session.run(inputs)?;
        read(&outputs)
    }
}

/// Copies output `name` as `f32` values with its shape.
pub fn output_f32(
    outputs: &SessionOutputs<'_>,
    name: &str,
) -> Result<(Vec<i64>, Vec<f32>), EngineError> {
    let value = outputs
        .get(name)
        .ok_or_else(|| EngineError::Runtime(format!("model has no output {name:?}")))?;
    let (shape, data) = value.try_extract_tensor::<f32>()?;
    Ok((shape.to_vec(), data.to_vec()))
}

/// Copies output `name` as `i64` values with its shape.
pub fn output_i64(
    outputs: &SessionOutputs<'_>,
    name: &str,
) -> Result<(Vec<i64>, Vec<i64>), EngineError> {
    let value = outputs
        .get(name)
        .ok_or_else(|| EngineError::Runtime(format!("model has no output {name:?}")))?;
    let (shape, data) = value.try_extract_tensor::<i64>()?;
    Ok((shape.to_vec(), data.to_vec()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checksums_are_listed_for_every_model() {
        let dir = models_dir();
        for name in [
            "xfeat_backbone.onnx",
            "xfeat_lighterglue.onnx",
            "aliked_n16.onnx",
            "aliked_lightglue.onnx",
        ] {
            let sum = expected_sha256(&dir, name).unwrap();
            assert_eq!(sum.len(), 64, "{name}");
        }
        assert!(expected_sha256(&dir, "missing.onnx").is_err());
    }

    #[test]
    fn wrong_checksum_is_rejected_with_both_sums() {
        let path = models_dir().join("xfeat_backbone.onnx");
        let err = OnnxModel::load(&path, &"0".repeat(64)).unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, EngineError::Model { .. }), "{msg}");
        assert!(
            msg.contains(&"0".repeat(64)) && msg.contains("SHA-256 is"),
            "{msg}"
        );
    }

    #[test]
    fn runtime_loads_and_models_build() {
        init_runtime().expect("ONNX Runtime must be installed for the tests");
        let model = OnnxModel::load_default("xfeat_backbone.onnx").unwrap();
        assert_eq!(
            model.sha256(),
            expected_sha256(&models_dir(), "xfeat_backbone.onnx").unwrap()
        );
    }
}
